"""The orientation sensor and compass over MAVLink (pymavlink), on UDP or a serial port.

Decoded at this edge into ENU conventions: ATTITUDE's NED yaw ψ_ned becomes ψ = π/2 − ψ_ned
(``Attitude``, source ``imu``), its yaw speed −r (``YawRate``); SCALED_IMU2 / RAW_IMU z gyro
(mrad/s, FRD) and HIGHRES_IMU z gyro (rad/s) also become ``YawRate``; VFR_HUD's compass heading
h (degrees, 0 north, clockwise) becomes ``Attitude`` with ψ = π/2 − h, source ``compass``
(magnetic: the EKF applies the declination). Stream rates are requested with
MAV_CMD_SET_MESSAGE_INTERVAL when the board's first heartbeat arrives, and again after a
reconnect; the board is *lost* after :data:`MISSED_HEARTBEATS` missed heartbeats.

URLs: ``udpin:HOST:PORT`` (listen; replies go to whoever sent), ``udpout:HOST:PORT`` (send
first, then listen on the same socket), or a serial device ``/dev/ttyUSB0`` (``baud`` from
config).
"""

from __future__ import annotations

import asyncio
import math
import socket
from typing import Any

from facadebot.errors import InputError
from facadebot.messages import Attitude, YawRate

from .base import Driver, Health, LinkError
from .serial_link import SerialLink

MISSED_HEARTBEATS = 5
HEARTBEAT_PERIOD_S = 1.0
STREAMS = {30: 20_000, 116: 20_000, 74: 100_000}
"""Message id → requested interval µs: ATTITUDE 50 Hz, SCALED_IMU2 50 Hz, VFR_HUD 10 Hz."""


class _Udp(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queue: asyncio.Queue[tuple[bytes, Any]] = asyncio.Queue(maxsize=1024)
        self.transport: Any = None

    def connection_made(self, transport: Any) -> None:
        self.transport = transport

    def datagram_received(self, data: bytes, addr: Any) -> None:
        if self.queue.full():
            self.queue.get_nowait()  # keep the newest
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
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.url, self.baud = url, baud
        self.system_id, self.component_id = system_id, component_id
        self._udp: _Udp | None = None
        self._serial: SerialLink | None = None
        self._peer: Any = None
        self._mav: Any = None
        self.local_port: int | None = None
        self.board: tuple[int, int] | None = None
        self.last_heartbeat_ns: int | None = None
        self.streams_requested = 0

    async def open(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        self._mav = mavlink.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._mav.robust_parsing = True
        self.board = None
        kind, _, rest = self.url.partition(":")
        if kind in ("udpin", "udpout"):
            host, _, port = rest.rpartition(":")
            try:
                port_n = int(port)
            except ValueError as err:
                raise InputError(
                    f"{self.url}: expected udpin:HOST:PORT or udpout:HOST:PORT"
                ) from err
            loop = asyncio.get_running_loop()
            try:
                if kind == "udpin":
                    transport, proto = await loop.create_datagram_endpoint(
                        _Udp, local_addr=(host, port_n), family=socket.AF_INET
                    )
                else:
                    transport, proto = await loop.create_datagram_endpoint(
                        _Udp, remote_addr=(host, port_n), family=socket.AF_INET
                    )
                    self._peer = (host, port_n)
            except OSError as err:
                raise LinkError(f"{self.url}: {err}") from err
            self._udp = proto
            self.local_port = transport.get_extra_info("sockname")[1]
        else:
            self._serial = SerialLink(self.url, self.baud)
            self._serial.open()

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
            self.accepted()
            if kind == "HEARTBEAT":
                self.last_heartbeat_ns = now
                if self.board is None:
                    self.board = (msg.get_srcSystem(), msg.get_srcComponent())
                    self._request_streams()
            elif kind == "ATTITUDE":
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

    def check_heartbeat(self) -> None:
        """Lost after MISSED_HEARTBEATS heartbeat periods without one (injectable clock)."""
        if self.last_heartbeat_ns is None:
            return
        age = (self.clock() - self.last_heartbeat_ns) * 1e-9
        if age > MISSED_HEARTBEATS * HEARTBEAT_PERIOD_S and self.health != Health.LOST:
            self._set_health(
                Health.LOST, f"no heartbeat for {age:.1f} s ({MISSED_HEARTBEATS} missed)"
            )
