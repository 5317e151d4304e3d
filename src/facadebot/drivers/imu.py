"""The orientation sensor and compass over MAVLink (pymavlink), on UDP or a serial port.

Decoded at this edge into ENU conventions: ATTITUDE's NED yaw ψ_ned becomes ψ = π/2 − ψ_ned
(``Attitude``, source ``imu``), its yaw speed −r (``YawRate``); SCALED_IMU2 / RAW_IMU z gyro
(mrad/s, FRD) and HIGHRES_IMU z gyro (rad/s) also become ``YawRate``; VFR_HUD's compass heading
h (degrees, 0 north, clockwise) becomes ``Attitude`` with ψ = π/2 − h, source ``compass``
(magnetic: the EKF applies the declination). Stream rates are requested with
MAV_CMD_SET_MESSAGE_INTERVAL when the board's first heartbeat arrives, and again after a
reconnect; the board is *lost* after :data:`MISSED_HEARTBEATS` missed heartbeats.

URLs (:func:`parse_url`, checked when the driver is made): ``udpin:HOST:PORT`` (listen;
replies go to whoever sent; pymavlink's ``udp:`` means the same), ``udpout:HOST:PORT`` (send
first, then listen on the same socket), or a serial device ``/dev/ttyUSB0`` (``baud`` from the
constructor, or pymavlink's ``/dev/ttyUSB0,57600`` form). pymavlink's other forms (``tcp:``,
``tcpin:``, ``udpbcast:``, log files) are refused with an :class:`~facadebot.errors.InputError`.

Datagrams wait in a bounded buffer (``input_queue_size``) until the driver decodes them; when
it is full the oldest is dropped and counted in ``stats.input_dropped``.
"""

from __future__ import annotations

import asyncio
import math
import socket
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Self

from facadebot.errors import InputError
from facadebot.messages import Attitude, YawRate

from .base import Driver, DriverStats, Health, LinkError
from .serial_link import SerialLink

if TYPE_CHECKING:
    from facadebot.config.schema import MavlinkDevice

MISSED_HEARTBEATS = 5
HEARTBEAT_PERIOD_S = 1.0
STREAMS = {30: 20_000, 116: 20_000, 74: 100_000}
"""Message id → requested interval µs: ATTITUDE 50 Hz, SCALED_IMU2 50 Hz, VFR_HUD 10 Hz."""

URL_FORMS = "udpin:HOST:PORT, udpout:HOST:PORT or a serial device such as /dev/ttyACM0[,BAUD]"


@dataclass(frozen=True)
class MavlinkUrl:
    """A parsed connection string: UDP (listen or send) to ``host:port``, or a serial device."""

    kind: Literal["udpin", "udpout", "serial"]
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int | None = None
    """Serial only: the ``,BAUD`` suffix, when given."""


def parse_url(url: str) -> MavlinkUrl:
    """Check a pymavlink-style connection string; :class:`InputError` naming it if it is not
    one this driver opens."""
    kind, sep, rest = url.partition(":")
    if sep and kind in ("udpin", "udp", "udpout"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise InputError(f"{url!r}: expected {kind}:HOST:PORT with a port 0 … 65535")
        if ":" in host or host.startswith("["):
            raise InputError(f"{url!r}: IPv6 addresses are not supported; give an IPv4 address")
        return MavlinkUrl("udpout" if kind == "udpout" else "udpin", host, int(port))
    if sep and kind in ("tcp", "tcpin", "udpbcast", "mcast"):
        raise InputError(
            f"{url!r}: {kind}: links are not supported by the IMU driver ({URL_FORMS})"
        )
    device, comma, baud = url.partition(",")
    if device.startswith("/") and not sep:
        if comma and not (baud.isdigit() and int(baud) > 0):
            raise InputError(f"{url!r}: the serial speed after the comma must be a number")
        return MavlinkUrl("serial", device=device, baud=int(baud) if comma else None)
    raise InputError(f"{url!r}: not a MAVLink connection; give {URL_FORMS}")


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, maxsize: int, stats: DriverStats) -> None:
        self.queue: asyncio.Queue[tuple[bytes, Any]] = asyncio.Queue(maxsize=maxsize)
        self.stats = stats
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.queue.full():
            self.queue.get_nowait()  # keep the newest, as Driver.publish does
            self.stats.input_dropped += 1
        self.queue.put_nowait((data, addr))


class ImuDriver(Driver):
    name = "imu"

    def __init__(
        self,
        url: str = "udpin:0.0.0.0:14552",
        baud: int = 115200,
        *,
        system_id: int = 255,
        component_id: int = 190,
        input_queue_size: int = 1024,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.url = url
        self.where = parse_url(url)
        self.baud = self.where.baud or baud
        self.input_queue_size = input_queue_size
        self.system_id, self.component_id = system_id, component_id
        self._udp: _Udp | None = None
        self._serial: SerialLink | None = None
        self._peer: Any = None
        self._mav: Any = None
        self.local_port: int | None = None
        self.board: tuple[int, int] | None = None
        self.last_heartbeat_ns: int | None = None
        self.streams_requested = 0

    @classmethod
    def from_config(cls, section: MavlinkDevice, **kw: Any) -> Self:
        """The driver for ``[devices.imu]``; ``kw`` adds or overrides constructor arguments."""
        return cls(section.url, **{"timeout_s": section.timeout_s, **kw})

    async def open(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._mav.robust_parsing = True
        self.board = None
        where = self.where
        if where.kind == "serial":
            self._serial = SerialLink(where.device, self.baud)
            self._serial.open()
            return
        loop = asyncio.get_running_loop()
        address = (where.host, where.port)
        local, remote = (address, None) if where.kind == "udpin" else (None, address)
        try:
            transport, proto = await loop.create_datagram_endpoint(
                lambda: _Udp(self.input_queue_size, self.stats),
                local_addr=local,
                remote_addr=remote,
                family=socket.AF_INET,
            )
        except OSError as err:
            raise LinkError(f"{self.url}: {err}") from err
        if where.kind == "udpout":
            self._peer = address
        self._udp = proto
        self.local_port = transport.get_extra_info("sockname")[1]

    async def read_some(self) -> Any:
        if self._udp is not None:
            data, addr = await self._udp.queue.get()
            self._peer = addr
            return data
        assert self._serial is not None
        return await self._serial.read()

    def close(self) -> None:
        if self._udp is not None and self._udp.transport is not None:
            self._udp.transport.close()
        self._udp = None
        if self._serial is not None:
            self._serial.close()
            self._serial = None

    def _send(self, msg: Any) -> None:
        data = msg.pack(self._mav)
        if self._udp is not None and self._udp.transport is not None and self._peer is not None:
            self._udp.transport.sendto(data, self._peer)
        elif self._serial is not None:
            self._serial.write(data)

    def decode(self, data: Any) -> None:
        try:
            msgs = self._mav.parse_buffer(bytes(data)) or []
        except Exception as err:  # pymavlink raises its own MAVError and struct errors on garbage
            self.rejected(1, f"{type(err).__name__}: {err}")
            return
        now = self.clock()
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                self.rejected(1, "bad MAVLink data")
                continue
            if kind == "HEARTBEAT":
                self.last_heartbeat_ns = now  # before accepted(): it re-judges health
                self.accepted()
                if self.board is None:
                    self.board = (msg.get_srcSystem(), msg.get_srcComponent())
                    self._request_streams()
                continue
            self.accepted()
            if kind == "ATTITUDE":
                self.publish(
                    Attitude(now, math.pi / 2 - float(msg.yaw), -float(msg.pitch), float(msg.roll))
                )
                self.publish(YawRate(now, -float(msg.yawspeed)))
            elif kind in ("SCALED_IMU2", "RAW_IMU", "SCALED_IMU"):
                self.publish(YawRate(now, -float(msg.zgyro) / 1000.0))
            elif kind == "HIGHRES_IMU":
                self.publish(YawRate(now, -float(msg.zgyro)))
            elif kind == "VFR_HUD":
                self.publish(
                    Attitude(now, math.pi / 2 - math.radians(float(msg.heading)), source="compass")
                )

    def _request_streams(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        assert self.board is not None
        for msg_id, interval_us in STREAMS.items():
            self._send(
                mavlink.MAVLink_command_long_message(
                    self.board[0],
                    self.board[1],
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    msg_id,
                    interval_us,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            self.streams_requested += 1

    def _heartbeat_age_s(self, now_ns: int) -> tuple[float, str] | None:
        """Seconds without a heartbeat, and since what (None before the link opened)."""
        if self.last_heartbeat_ns is not None:
            return (now_ns - self.last_heartbeat_ns) * 1e-9, ""
        if self.link_opened_ns is not None:
            return (now_ns - self.link_opened_ns) * 1e-9, " since the link opened"
        return None

    def faults(self, now_ns: int) -> list[tuple[Health, str]]:
        """Lost after MISSED_HEARTBEATS heartbeat periods without one (mavlink.io's rule)."""
        age = self._heartbeat_age_s(now_ns)
        if age is None or age[0] <= MISSED_HEARTBEATS * HEARTBEAT_PERIOD_S:
            return []
        return [
            (Health.LOST, f"no heartbeat for {age[0]:.1f} s{age[1]} ({MISSED_HEARTBEATS} missed)")
        ]

    def next_fault_s(self, now_ns: int) -> float | None:
        age = self._heartbeat_age_s(now_ns)
        if age is None:
            return None
        left = MISSED_HEARTBEATS * HEARTBEAT_PERIOD_S - age[0]
        return left if left >= 0.0 else None

    def check_heartbeat(self) -> float | None:
        """The same as :meth:`check_health` (the heartbeat rule is one of its conditions)."""
        return self.check_health()
