"""What the ground-station tests and bench/gcs.py share: a vehicle that implements
:class:`~facadebot.runtime.gcs.GcsVehicle` (real rules, every call recorded) and a pymavlink
ground-station client on loopback UDP (MAVLink 2, optionally signing)."""

from __future__ import annotations

import asyncio
import dataclasses
import socket
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from facadebot.config.schema import GcsSection, RobotConfig
from facadebot.runtime.gcs import (
    Capture,
    CommandKind,
    CommandResult,
    GeoPoint,
    GpsFixType,
    GpsReport,
    ManualInput,
    MissionSnapshot,
    Mode,
    Position,
    SensorHealth,
    SensorState,
    SystemState,
    VehicleCommand,
    VehicleStatus,
    Waypoint,
)

HOME = GeoPoint(42.3601, -71.0942, 12.0)
ALL_HEALTHY = SensorHealth(*([SensorState.HEALTHY] * 8))


def robot_config(**gcs: Any) -> RobotConfig:
    return RobotConfig.model_validate(
        {"world": {"footprints": Path("campus.geojson")}, "gcs": GcsSection(**gcs).model_dump()}
    )


def route(n_guards: int) -> tuple[Waypoint, ...]:
    """A path point then a guard, repeated: guards alternate pan/tilt and a point to look at."""
    points = []
    for k in range(n_guards):
        lat, lon = HOME.lat_deg + 1e-4 * (k + 1), HOME.lon_deg + 2e-4 * (k + 1)
        points.append(Waypoint(lat - 5e-5, lon))
        capture = (
            Capture(pan_deg=90.0, tilt_deg=15.0, images=3, interval_s=1.0)
            if k % 2 == 0
            else Capture(roi=GeoPoint(lat + 1e-4, lon, 6.0))
        )
        points.append(Waypoint(lat, lon, hold_s=10.0, capture=capture))
    return tuple(points)


class RecordingVehicle:
    """A GcsVehicle with the daemon's rules in small: AUTO needs arming, pause only in AUTO,
    arming needs a healthy GPS unless forced. Every call is appended to ``calls``."""

    def __init__(self, **gcs: Any) -> None:
        self.calls: list[Any] = []
        self.changed = asyncio.Event()
        self.config = robot_config(**gcs)
        self.status_value = VehicleStatus(
            mode=Mode.HOLD,
            armed=False,
            system_state=SystemState.STANDBY,
            healthy=True,
            sensors=ALL_HEALTHY,
            position=Position(HOME.lat_deg, HOME.lon_deg, HOME.alt_m, 0.0, 0.0, 0.0, 0.0),
            gps=GpsReport(GpsFixType.FIX_3D, 9, 0.9, HOME.lat_deg, HOME.lon_deg, HOME.alt_m),
        )
        self.mission_value = MissionSnapshot(1, HOME, route(2))
        self.refuse_settings = ""

    # the Protocol -----------------------------------------------------------------

    def status(self) -> VehicleStatus:
        return self.status_value

    def mission(self) -> MissionSnapshot:
        return self.mission_value

    def command(self, command: VehicleCommand) -> CommandResult:
        self._record(command)
        s = self.status_value
        if command.kind == CommandKind.ARM:
            if s.sensors.gps != SensorState.HEALTHY and not command.force:
                return CommandResult.denied("Arm: GPS unhealthy")
            self.update(armed=True)
        elif command.kind == CommandKind.DISARM:
            self.update(armed=False, mode=Mode.HOLD)
        elif command.kind == CommandKind.SET_MODE:
            assert command.mode is not None
            if command.mode == Mode.AUTO and not s.armed:
                return CommandResult.denied("AUTO: arm first")
            self.update(mode=command.mode, paused=False)
        elif command.kind in (CommandKind.PAUSE, CommandKind.CONTINUE):
            if s.mode != Mode.AUTO:
                return CommandResult.temporarily_rejected("pause: not in AUTO")
            self.update(paused=command.kind == CommandKind.PAUSE)
        return CommandResult.accepted()

    def manual_control(self, control: ManualInput) -> None:
        self._record(control)

    def settings(self) -> RobotConfig:
        return self.config

    def apply_settings(self, settings: RobotConfig) -> CommandResult:
        self._record(settings)
        if self.refuse_settings:
            return CommandResult.denied(self.refuse_settings)
        self.config = settings
        return CommandResult.accepted()

    # test helpers -----------------------------------------------------------------

    def _record(self, call: Any) -> None:
        self.calls.append(call)
        self.changed.set()

    def update(self, **changes: Any) -> None:
        self.status_value = dataclasses.replace(self.status_value, **changes)

    def add_guard(self) -> None:
        """The online planner added a guard: a new route, a new generation."""
        m = self.mission_value
        self.mission_value = MissionSnapshot(
            m.generation + 1, m.home, route(len(m.waypoints) // 2 + 1)
        )

    async def next_call(self, kind: type, within_s: float = 5.0) -> Any:
        """The first recorded call of type ``kind`` (waits for it)."""
        async with asyncio.timeout(within_s):
            while True:
                for call in self.calls:
                    if isinstance(call, kind):
                        self.calls.remove(call)
                        return call
                self.changed.clear()
                await self.changed.wait()


def expected_items(vehicle: RecordingVehicle) -> list[tuple[int, int, int]]:
    """(command, lat·1e7 or 0, lon·1e7 or 0) of the route, written out independently."""
    m = vehicle.mission_value
    out = [(16, round(HOME.lat_deg * 1e7), round(HOME.lon_deg * 1e7))]
    for wp in m.waypoints:
        out.append((16, round(wp.lat_deg * 1e7), round(wp.lon_deg * 1e7)))
        if wp.capture is not None:
            if wp.capture.roi is not None:
                roi = wp.capture.roi
                out.append((195, round(roi.lat_deg * 1e7), round(roi.lon_deg * 1e7)))
            else:
                out.append((1000, 0, 0))
            out.append((2000, 0, 0))
    return out


class _Udp(asyncio.DatagramProtocol):
    def __init__(self, on_data: Callable[[bytes], None]) -> None:
        self.on_data = on_data

    def datagram_received(self, data: bytes, addr: Any) -> None:
        self.on_data(data)


class GcsClient:
    """A ground station: pymavlink MAVLink 2 (dialect ``all``) over UDP on 127.0.0.1,
    system 255 component 190, signing with ``key`` when given."""

    def __init__(self, key: bytes | None = None, *, system: int = 255, component: int = 190):
        self.mav = mavlink.MAVLink(self, srcSystem=system, srcComponent=component)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 1
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
        self.inbox: asyncio.Queue[Any] = asyncio.Queue()
        self.seen: list[Any] = []
        self.transport: Any = None
        self.peer: tuple[str, int] | None = None
        self.bytes_in = 0

    async def open(self, peer: tuple[str, int]) -> None:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: _Udp(self._data), local_addr=("127.0.0.1", 0), family=socket.AF_INET
        )
        self.peer = peer

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()

    def _data(self, data: bytes) -> None:
        self.bytes_in += len(data)
        for msg in self.mav.parse_buffer(data) or []:
            self.seen.append(msg)
            self.inbox.put_nowait(msg)

    def write(self, buf: bytes) -> None:
        assert self.peer is not None
        self.transport.sendto(buf, self.peer)

    def send(self, msg: Any) -> None:
        self.mav.send(msg)

    def send_raw(self, data: bytes) -> None:
        self.write(data)

    def heartbeat(self) -> None:
        self.send(
            mavlink.MAVLink_heartbeat_message(
                mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3
            )
        )

    async def recv(
        self, kind: str, predicate: Callable[[Any], bool] | None = None, within_s: float = 3.0
    ) -> Any:
        """The next message of type ``kind`` (matching ``predicate``); others are skipped."""
        async with asyncio.timeout(within_s):
            while True:
                msg = await self.inbox.get()
                if msg.get_type() == kind and (predicate is None or predicate(msg)):
                    return msg

    async def recv_text(self, within_s: float = 3.0) -> Any:
        """The next STATUSTEXT, its 50-character chunks joined (as MAVProxy does): the last
        chunk's message with ``text`` the whole text."""
        parts: list[str] = []
        while True:
            msg = await self.recv("STATUSTEXT", within_s=within_s)
            parts.append(msg.text)
            if msg.id == 0 or len(msg.text) < 50:
                msg.text = "".join(parts)
                return msg

    async def command(
        self, command: int, *params: float, component: int = 1, within_s: float = 3.0
    ) -> Any:
        """COMMAND_LONG to 1:``component``; returns its COMMAND_ACK."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(mavlink.MAVLink_command_long_message(1, component, command, 0, *p))
        return await self.recv("COMMAND_ACK", lambda m: m.command == command, within_s)

    def drain(self) -> None:
        while not self.inbox.empty():
            self.inbox.get_nowait()
