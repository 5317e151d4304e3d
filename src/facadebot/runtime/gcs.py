"""The ground-station link: QGroundControl and MAVProxy see a rover they can watch, command
and stop, over MAVLink 2 on UDP or a telemetry radio (README "Ground station").

:class:`GcsLink` is one task of the onboard daemon: ``await link.run(started)``. It talks to
the daemon only through :class:`GcsVehicle` (implemented by the daemon; the dataclasses it
exchanges are defined in :mod:`.gcs_vehicle` and re-exported here) and through the calls the
daemon makes on it: :meth:`GcsLink.statustext` for every state change and failsafe reason,
:meth:`GcsLink.item_reached` as the robot reaches waypoints, and :meth:`GcsLink.state` for
the failsafe (link lost) and health (counters).

What it does, all on the event loop (transport: :mod:`.gcs_transport`):

- **Telemetry.** HEARTBEAT at ``heartbeat_hz`` as MAV_TYPE_GROUND_ROVER, only while the
  vehicle reports ``healthy``; SYS_STATUS, GPS_RAW_INT, GLOBAL_POSITION_INT,
  LOCAL_POSITION_NED, ATTITUDE, VFR_HUD and MISSION_CURRENT at ArduPilot Rover's default
  1 Hz, changed by MAV_CMD_SET_MESSAGE_INTERVAL or REQUEST_DATA_STREAM (up to
  ``max_rate_hz``); any of them, HOME_POSITION, AUTOPILOT_VERSION or AVAILABLE_MODES on
  MAV_CMD_REQUEST_MESSAGE; MISSION_CURRENT at once when the waypoint or route changes.
- **Commands** (COMMAND_LONG, COMMAND_INT, SET_MODE) → :meth:`GcsVehicle.command` →
  COMMAND_ACK, with the reason of a refusal as a WARNING STATUSTEXT.
- **MANUAL_CONTROL** in MANUAL → :meth:`GcsVehicle.manual_control`; no input for
  ``manual_timeout_s`` → neutral, once, and a STATUSTEXT saying so.
- **Mission download** (MISSION_REQUEST_LIST, MISSION_REQUEST_INT or MISSION_REQUEST), each
  transfer served from the snapshot its MISSION_COUNT described; uploads are refused.
- **Parameters** (:mod:`.gcs_params`), **MAVFTP** answered with a NAK (so MAVProxy falls back
  to PARAM_REQUEST_LIST at once), **signing** (:mod:`.gcs_signing`).

Timing uses the injected monotonic ``clock`` (ns): heartbeat age, the manual timeout, the
telemetry schedule and ``time_boot_ms``. The loop samples the vehicle every ``tick_s``.
"""

from __future__ import annotations

import asyncio
import collections
import logging
from collections.abc import Callable
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from facadebot import timebase
from facadebot.config.schema import GcsSection

from . import gcs_codec as codec
from .gcs_params import BY_NAME, PARAMS, ParamRefusedError, ParamSpec, param_value, with_param
from .gcs_signing import read_key_file
from .gcs_transport import LinkDownError, Transport
from .gcs_vehicle import (
    SELECTABLE_MODES,
    AttitudeReport,
    Capture,
    CommandKind,
    CommandResult,
    CommandStatus,
    GcsCounters,
    GcsLinkState,
    GcsVehicle,
    GeoPoint,
    GpsFixType,
    GpsReport,
    ManualInput,
    MissionSnapshot,
    Mode,
    Position,
    SensorHealth,
    SensorState,
    Severity,
    SystemState,
    VehicleCommand,
    VehicleStatus,
    Waypoint,
)

log = logging.getLogger(__name__)

ARM_FORCE_MAGIC = 2989
DISARM_FORCE_MAGIC = 21196
MISSION_POLL_S = 1.0
PENDING_TEXTS = 32
"""STATUSTEXTs kept while the port is closed (oldest dropped)."""
BACKOFF_INITIAL_S = 0.1
BACKOFF_MAX_S = 5.0
_REPORTED_SENSORS = ("ptz", "camera")
"""Sensors without a SYS_STATUS bit: their health changes are sent as STATUSTEXT."""

Params = tuple[float, float, float, float, float, float, float]
CommandOutcome = tuple[CommandResult, Callable[[], None] | None]


class GcsLink:
    """The ground-station link task (see the module docstring)."""

    def __init__(
        self,
        config: GcsSection,
        vehicle: GcsVehicle,
        *,
        clock: Callable[[], int] = timebase.monotonic_ns,
        tick_s: float = 0.05,
    ) -> None:
        self.config = config
        self.vehicle = vehicle
        self.clock = clock
        self.tick_s = tick_s
        self._start_ns = clock()
        self._transport: Transport | None = None
        self._signing = False
        self._counts = collections.Counter[str]()
        default_ns = round(1e9 / codec.DEFAULT_RATE_HZ)
        self._intervals_ns: dict[int, int | None] = dict.fromkeys(codec.TELEMETRY, default_ns)
        self._next_due: dict[int, int] = {}
        self._next_heartbeat_ns = 0
        self._status: VehicleStatus | None = None
        self._mission: MissionSnapshot | None = None
        self._items: list[codec.MissionItem] = []
        self._seqs: list[int] = []
        self._next_mission_poll_ns = 0
        self._downloads: dict[tuple[int, int], list[codec.MissionItem]] = {}
        self._gcs_heartbeat_ns: int | None = None
        self._pending: collections.deque[tuple[int, str]] = collections.deque(maxlen=PENDING_TEXTS)
        self._text_id = 0
        self._mode: Mode | None = None
        self._manual_since_ns = 0
        self._neutral_sent = False
        self._mission_index: int | None = None
        self._sensors: SensorHealth | None = None
        self._handlers: dict[str, Callable[[Any], bool]] = {
            "HEARTBEAT": self._on_heartbeat,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "MANUAL_CONTROL": self._on_manual_control,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_ACK": self._on_mission_ack,
            "MISSION_COUNT": self._on_mission_write,
            "MISSION_CLEAR_ALL": self._on_mission_write,
            "MISSION_WRITE_PARTIAL_LIST": self._on_mission_write,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "SETUP_SIGNING": self._on_setup_signing,
        }
        self._commands: dict[int, Callable[[Any, Params], CommandOutcome]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_DO_PAUSE_CONTINUE: self._cmd_pause,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda m, p: self._set_mode(m, int(Mode.RTL)),
            mavlink.MAV_CMD_MISSION_START: lambda m, p: self._set_mode(m, int(Mode.AUTO)),
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda m, p: self._request(m, 242.0, 0.0),
            mavlink.MAV_CMD_REQUEST_MESSAGE: lambda m, p: self._request(m, p[0], p[1]),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: lambda m, p: self._request(
                m, 148.0, 0.0
            ),
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_interval,
        }

    # ----------------------------------------------------------------------- the task

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Serve the link until cancelled: read the key, open the port (reopening it with
        backoff when it fails), signal ``started`` once it is open.

        Raises :class:`~facadebot.errors.InputError` for a bad key file or URL; an exception
        from the vehicle propagates.
        """
        key: bytes | None = None
        if self.config.signing_key is not None:
            key = read_key_file(self.config.signing_key)
        else:
            log.warning(
                "GCS link without MAVLink signing: anyone on %s can command the robot "
                "(set [gcs] signing_key)",
                self.config.url,
            )
        self._signing = key is not None
        backoff = BACKOFF_INITIAL_S
        while True:
            transport = Transport(
                self.config.url,
                baud=self.config.baud,
                system_id=self.config.system_id,
                component_id=self.config.component_id,
                signing_key=key,
                counts=self._counts,
            )
            try:
                await transport.open()
            except LinkDownError as err:
                log.warning("GCS link: %s; retrying in %.1f s", err, backoff)
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, BACKOFF_MAX_S)
                continue
            backoff = BACKOFF_INITIAL_S
            self._transport = transport
            self._next_heartbeat_ns = 0
            self._next_due.clear()
            log.info("GCS link open on %s (signing %s)", self.config.url, self._signing)
            try:
                while self._pending:
                    self._send_text(*self._pending.popleft())
                if started is not None:
                    started.set()
                async with asyncio.TaskGroup() as tg:
                    consumer = tg.create_task(self._consume(transport))
                    ticker = tg.create_task(self._tick_loop())
                    await transport.broken.wait()
                    consumer.cancel()
                    ticker.cancel()
            finally:
                self._transport = None
                transport.close()
            await asyncio.sleep(backoff)

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound UDP (host, port) while open (for tests on ``udpin:127.0.0.1:0``)."""
        return None if self._transport is None else self._transport.local_address

    def statustext(self, severity: Severity | int, text: str) -> None:
        """Send ``text`` to the ground station (in 50-character chunks if longer); kept, up
        to :data:`PENDING_TEXTS`, while the port is closed."""
        if self._transport is None:
            self._pending.append((int(severity), text))
        else:
            self._send_text(int(severity), text)

    def item_reached(self, index: int) -> None:
        """The robot reached waypoint ``index`` of the current mission: MISSION_ITEM_REACHED
        with that waypoint's item seq."""
        if 0 <= index < len(self._seqs):
            self._send(mavlink.MAVLink_mission_item_reached_message(self._seqs[index]))

    def state(self) -> GcsLinkState:
        """Link state and counters for the daemon's failsafe and health."""
        now = self.clock()
        age = None
        if self._gcs_heartbeat_ns is not None:
            age = (now - self._gcs_heartbeat_ns) * 1e-9
        lost = age is not None and age > self.config.link_timeout_s
        counters = GcsCounters(**{f: self._counts[f] for f in GcsCounters.__dataclass_fields__})
        return GcsLinkState(
            connected=self._transport is not None,
            signing=self._signing,
            gcs_seen=age is not None,
            heartbeat_age_s=age,
            lost=lost,
            failsafe=lost and self.config.failsafe_enabled,
            failsafe_action=self.config.failsafe_action,
            counters=counters,
        )

    # ----------------------------------------------------------------------- loops

    async def _consume(self, transport: Transport) -> None:
        while True:
            msg, _addr = await transport.queue.get()
            handler = self._handlers.get(msg.get_type())
            if handler is not None and handler(msg):
                self._counts["acted_on"] += 1

    async def _tick_loop(self) -> None:
        while True:
            self._service(self.clock())
            await asyncio.sleep(self.tick_s)

    def _boot_ms(self, now: int) -> int:
        return (now - self._start_ns) // 1_000_000

    def _service(self, now: int) -> None:
        """One tick: sample the vehicle, enforce the manual timeout, send what is due."""
        status = self.vehicle.status()
        self._status = status
        self._check_manual(status, now)
        self._report_sensors(status.sensors)
        if now >= self._next_mission_poll_ns:
            self._next_mission_poll_ns = now + round(MISSION_POLL_S * 1e9)
            self._refresh_mission()
        if status.mission_index != self._mission_index:
            self._mission_index = status.mission_index
            self._send(codec.mission_current(status, self._seqs, len(self._items)))
        if now >= self._next_heartbeat_ns:
            period = round(1e9 / self.config.heartbeat_hz)
            self._next_heartbeat_ns = max(self._next_heartbeat_ns + period, now)
            if status.healthy:
                self._send(codec.heartbeat(status, self.config.autopilot))
        for msg_id, interval in self._intervals_ns.items():
            if interval is None:
                continue
            due = self._next_due.get(msg_id, now)
            if now >= due:
                # keep the cadence; after a stall, restart from now rather than burst
                self._next_due[msg_id] = due + interval if now - due < interval else now + interval
                self._send_telemetry(msg_id, status, now)

    def _send_telemetry(self, msg_id: int, status: VehicleStatus, now: int) -> bool:
        boot_ms = self._boot_ms(now)
        home = self._mission.home if self._mission else None
        msg: Any
        if msg_id == mavlink.MAVLINK_MSG_ID_SYS_STATUS:
            msg = codec.sys_status(status, self._counts["bad_data"], self._counts["messages_in"])
        elif msg_id == mavlink.MAVLINK_MSG_ID_GPS_RAW_INT:
            msg = codec.gps_raw_int(status, boot_ms * 1000)
        elif msg_id == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
            msg = codec.global_position_int(status, boot_ms, home)
        elif msg_id == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            msg = codec.local_position_ned(status, boot_ms)
        elif msg_id == mavlink.MAVLINK_MSG_ID_ATTITUDE:
            msg = codec.attitude(status, boot_ms)
        elif msg_id == mavlink.MAVLINK_MSG_ID_VFR_HUD:
            msg = codec.vfr_hud(status)
        else:
            msg = codec.mission_current(status, self._seqs, len(self._items))
        if msg is None:
            return False  # no position estimate yet
        self._send(msg)
        return True

    def _send(self, msg: Any) -> None:
        if self._transport is not None:
            self._transport.send(msg)

    def _send_text(self, severity: int, text: str) -> None:
        self._text_id = self._text_id % 0xFFFF + 1
        for chunk in codec.statustext(severity, text, self._text_id):
            self._send(chunk)

    def _heartbeat_now(self) -> None:
        """After an accepted mode or arming change: the ground station shows it at once."""
        status = self.vehicle.status()
        self._status = status
        if status.healthy:
            self._send(codec.heartbeat(status, self.config.autopilot))

    def _check_manual(self, status: VehicleStatus, now: int) -> None:
        if status.mode != self._mode:
            self._mode = status.mode
            self._manual_since_ns = now
            self._neutral_sent = False
        if status.mode != Mode.MANUAL or self._neutral_sent:
            return
        timeout = self.config.manual_timeout_s
        if now - self._manual_since_ns > timeout * 1e9:
            self._neutral_sent = True
            self._counts["manual_timeouts"] += 1
            self.vehicle.manual_control(ManualInput(0.0, 0.0, timeout=True))
            self.statustext(
                Severity.WARNING,
                f"MANUAL: no input for {timeout:g} s, throttle and steering neutral",
            )

    def _report_sensors(self, sensors: SensorHealth) -> None:
        previous, self._sensors = self._sensors, sensors
        if previous is None:
            return
        for name in _REPORTED_SENSORS:
            state = getattr(sensors, name)
            if state != getattr(previous, name):
                severity = Severity.WARNING if state == SensorState.UNHEALTHY else Severity.INFO
                self.statustext(severity, f"{name.upper()}: {state}")

    def _refresh_mission(self) -> MissionSnapshot:
        snapshot = self.vehicle.mission()
        if self._mission is None or snapshot.generation != self._mission.generation:
            changed = self._mission is not None
            self._mission = snapshot
            self._items, self._seqs = codec.mission_items(snapshot)
            if changed:
                n = len(snapshot.waypoints)
                self.statustext(
                    Severity.INFO,
                    f"Mission changed: {n} waypoints, {len(self._items)} items",
                )
                if self._status is not None:
                    self._send(codec.mission_current(self._status, self._seqs, len(self._items)))
        return snapshot

    # ----------------------------------------------------------------------- addressing

    def _for_us(self, msg: Any, *, component: bool = True) -> bool:
        system = getattr(msg, "target_system", 0)
        if system not in (0, self.config.system_id):
            return False
        if not component:
            return True
        return getattr(msg, "target_component", 0) in (0, self.config.component_id)

    @staticmethod
    def _source(msg: Any) -> tuple[int, int]:
        return int(msg.get_srcSystem()), int(msg.get_srcComponent())

    # ----------------------------------------------------------------------- handlers

    def _on_heartbeat(self, msg: Any) -> bool:
        if msg.type != mavlink.MAV_TYPE_GCS:
            return False
        if self._gcs_heartbeat_ns is None:
            log.info("ground station %d:%d heard", *self._source(msg))
        self._gcs_heartbeat_ns = self.clock()
        return True

    def _on_command_long(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        params: Params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            msg.param5,
            msg.param6,
            msg.param7,
        )
        self._command(msg, int(msg.command), params)
        return True

    def _on_command_int(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        params: Params = (
            msg.param1,
            msg.param2,
            msg.param3,
            msg.param4,
            float(msg.x),
            float(msg.y),
            msg.z,
        )
        self._command(msg, int(msg.command), params)
        return True

    def _command(self, msg: Any, command: int, params: Params) -> None:
        self._counts["commands"] += 1
        handler = self._commands.get(command)
        after: Callable[[], None] | None = None
        if handler is None:
            result = CommandResult(CommandStatus.UNSUPPORTED)
        else:
            result, after = handler(msg, params)
        self._ack(msg, command, result)
        if after is not None:
            after()

    def _ack(self, msg: Any, command: int, result: CommandResult) -> None:
        system, component = self._source(msg)
        self._send(
            mavlink.MAVLink_command_ack_message(
                command, int(result.status), 0, 0, system, component
            )
        )
        if result.reason and result.status != CommandStatus.ACCEPTED:
            self.statustext(Severity.WARNING, result.reason)

    def _vehicle(self, command: VehicleCommand) -> CommandOutcome:
        result = self.vehicle.command(command)
        after = self._heartbeat_now if result.status == CommandStatus.ACCEPTED else None
        return result, after

    def _cmd_arm(self, msg: Any, p: Params) -> CommandOutcome:
        source = self._source(msg)
        if p[0] == 1.0:
            force = round(p[1]) == ARM_FORCE_MAGIC
            return self._vehicle(VehicleCommand(CommandKind.ARM, force=force, source=source))
        if p[0] == 0.0:
            force = round(p[1]) == DISARM_FORCE_MAGIC
            return self._vehicle(VehicleCommand(CommandKind.DISARM, force=force, source=source))
        return CommandResult.denied(
            f"ARM: param1 must be 1 (arm) or 0 (disarm), not {p[0]:g}"
        ), None

    def _cmd_set_mode(self, msg: Any, p: Params) -> CommandOutcome:
        if not int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            reason = "set mode: only custom modes (base mode flag 1) are supported"
            return CommandResult(CommandStatus.UNSUPPORTED, reason), None
        return self._set_mode(msg, int(p[1]))

    def _set_mode(self, msg: Any, number: int) -> CommandOutcome:
        try:
            mode = Mode(number)
        except ValueError:
            reason = f"mode {number} is not one of facadebot's ({', '.join(m.name for m in Mode)})"
            return CommandResult(CommandStatus.UNSUPPORTED, reason), None
        if mode not in SELECTABLE_MODES:
            return CommandResult.denied(f"mode {mode.name} cannot be selected"), None
        return self._vehicle(
            VehicleCommand(CommandKind.SET_MODE, mode=mode, source=self._source(msg))
        )

    def _cmd_pause(self, msg: Any, p: Params) -> CommandOutcome:
        if p[0] not in (0.0, 1.0):
            return CommandResult.denied("pause/continue: param1 must be 0 or 1"), None
        kind = CommandKind.CONTINUE if p[0] == 1.0 else CommandKind.PAUSE
        return self._vehicle(VehicleCommand(kind, source=self._source(msg)))

    def _request(self, msg: Any, msg_id_f: float, index_f: float) -> CommandOutcome:
        """MAV_CMD_REQUEST_MESSAGE (and 410, 520): ACK, then the message."""
        msg_id, index = int(msg_id_f), int(index_f)
        if msg_id == mavlink.MAVLINK_MSG_ID_HOME_POSITION:
            home = self._refresh_mission().home
            if home is None:
                return CommandResult.temporarily_rejected("home position not known yet"), None
            return CommandResult.accepted(), lambda: self._send(codec.home_position(home))
        if msg_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            reply = codec.autopilot_version(self.config.system_id)
            return CommandResult.accepted(), lambda: self._send(reply)
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            return CommandResult.accepted(), self._heartbeat_now
        if msg_id == mavlink.MAVLINK_MSG_ID_AVAILABLE_MODES:
            n = len(Mode)
            if not 0 <= index <= n:
                return CommandResult.denied(f"AVAILABLE_MODES: index 1…{n} or 0 (all)"), None
            indices = range(1, n + 1) if index == 0 else (index,)

            def send_modes() -> None:
                for i in indices:
                    self._send(codec.available_modes(i))

            return CommandResult.accepted(), send_modes
        if msg_id in codec.TELEMETRY:
            status = self.vehicle.status()
            now = self.clock()
            if msg_id in (
                mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                mavlink.MAVLINK_MSG_ID_ATTITUDE,
                mavlink.MAVLINK_MSG_ID_VFR_HUD,
            ) and (status.position is None):
                return CommandResult.temporarily_rejected("no position estimate yet"), None

            def send_one() -> None:
                self._send_telemetry(msg_id, status, now)

            return CommandResult.accepted(), send_one
        return CommandResult.denied(f"REQUEST_MESSAGE: message {msg_id} is not available"), None

    def _cmd_set_interval(self, msg: Any, p: Params) -> CommandOutcome:
        msg_id, interval_us = int(p[0]), p[1]
        if msg_id not in codec.TELEMETRY:
            name = "HEARTBEAT" if msg_id == 0 else f"message {msg_id}"
            return CommandResult.denied(f"SET_MESSAGE_INTERVAL: {name} is not streamed"), None
        if interval_us == -1:
            self._intervals_ns[msg_id] = None
        elif interval_us == 0:
            self._intervals_ns[msg_id] = round(1e9 / codec.DEFAULT_RATE_HZ)
        elif interval_us > 0:
            fastest_us = 1e6 / self.config.max_rate_hz
            if interval_us < fastest_us:
                reason = (
                    f"SET_MESSAGE_INTERVAL: at most {self.config.max_rate_hz:g} Hz "
                    f"(interval ≥ {fastest_us:.0f} µs)"
                )
                return CommandResult.denied(reason), None
            self._intervals_ns[msg_id] = round(interval_us * 1000)
        else:
            return CommandResult.denied("SET_MESSAGE_INTERVAL: interval -1, 0 or > 0 µs"), None
        self._next_due.pop(msg_id, None)
        return CommandResult.accepted(), None

    def _cmd_get_interval(self, msg: Any, p: Params) -> CommandOutcome:
        msg_id = int(p[0])
        if msg_id == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
            interval_us = round(1e6 / self.config.heartbeat_hz)
        elif msg_id in codec.TELEMETRY:
            interval = self._intervals_ns[msg_id]
            interval_us = -1 if interval is None else interval // 1000
        else:
            interval_us = 0  # MESSAGE_INTERVAL: 0 = not available
        reply = mavlink.MAVLink_message_interval_message(msg_id, interval_us)
        return CommandResult.accepted(), lambda: self._send(reply)

    def _on_set_mode(self, msg: Any) -> bool:
        if not self._for_us(msg, component=False):
            return False
        self._counts["commands"] += 1
        # ArduPilot answers the SET_MODE message with a COMMAND_ACK for command id 11.
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            reason = "SET_MODE: only custom modes (base mode flag 1) are supported"
            result: CommandResult = CommandResult(CommandStatus.UNSUPPORTED, reason)
            after = None
        else:
            result, after = self._set_mode(msg, int(msg.custom_mode))
        self._ack(msg, mavlink.MAVLINK_MSG_ID_SET_MODE, result)
        if after is not None:
            after()
        return True

    def _on_manual_control(self, msg: Any) -> bool:
        if msg.target not in (0, self.config.system_id):
            return False
        status = self._status or self.vehicle.status()
        if status.mode != Mode.MANUAL:
            return False

        def axis(value: int) -> float:
            return max(-1.0, min(1.0, value / 1000.0))

        self.vehicle.manual_control(ManualInput(axis(msg.z), axis(msg.y), int(msg.buttons)))
        self._manual_since_ns = self.clock()
        self._neutral_sent = False
        return True

    # ----------------------------------------------------------------------- parameters

    def _param_value(self, spec: ParamSpec, value: float) -> Any:
        index = PARAMS.index(spec)
        return mavlink.MAVLink_param_value_message(
            spec.name.encode("ascii"), value, spec.param_type, len(PARAMS), index
        )

    def _on_param_request_list(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        settings = self.vehicle.settings()
        for spec in PARAMS:
            self._send(self._param_value(spec, param_value(settings, spec)))
        return True

    def _on_param_request_read(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        if msg.param_index >= 0:
            spec = PARAMS[msg.param_index] if msg.param_index < len(PARAMS) else None
        else:
            spec = BY_NAME.get(_name(msg.param_id))
        if spec is None:
            return False
        self._send(self._param_value(spec, param_value(self.vehicle.settings(), spec)))
        return True

    def _on_param_set(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        name = _name(msg.param_id)
        spec = BY_NAME.get(name)
        if spec is None:
            self.statustext(Severity.WARNING, f"PARAM_SET: no parameter {name!r}")
            return True
        current = self.vehicle.settings()
        try:
            changed = with_param(current, spec, float(msg.param_value))
        except ParamRefusedError as err:
            self.statustext(Severity.WARNING, str(err))
        else:
            result = self.vehicle.apply_settings(changed)
            if result.status == CommandStatus.ACCEPTED:
                current = self.vehicle.settings()
                self.config = current.gcs
                log.info("parameter %s set to %s by the GCS", name, param_value(current, spec))
            else:
                self.statustext(Severity.WARNING, f"{name}: {result.reason or 'refused'}")
        # The echo is the value now in force: unchanged after a refusal.
        self._send(self._param_value(spec, param_value(current, spec)))
        return True

    # ----------------------------------------------------------------------- mission

    def _on_mission_request_list(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        mission_type = int(getattr(msg, "mission_type", 0))
        source = self._source(msg)
        count = 0
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            self._refresh_mission()
            self._downloads[source] = self._items
            count = len(self._items)
        self._send(mavlink.MAVLink_mission_count_message(*source, count, mission_type))
        return True

    def _on_mission_request(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        mission_type = int(getattr(msg, "mission_type", 0))
        source = self._source(msg)
        items: list[codec.MissionItem] = []
        if mission_type == mavlink.MAV_MISSION_TYPE_MISSION:
            items = self._downloads.get(source, self._items)
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._send(
                mavlink.MAVLink_mission_ack_message(
                    *source, mavlink.MAV_MISSION_INVALID_SEQUENCE, mission_type
                )
            )
            return True
        current_seq = self._current_seq()
        build = codec.mission_item_int if msg.get_type() == "MISSION_REQUEST_INT" else None
        build = build or codec.mission_item_float
        self._send(build(items[seq], seq, source, seq == current_seq, mission_type))
        return True

    def _current_seq(self) -> int:
        index = self._status.mission_index if self._status else None
        if index is None or not 0 <= index < len(self._seqs):
            return 0
        return self._seqs[index]

    def _on_mission_ack(self, msg: Any) -> bool:
        if self._for_us(msg):
            self._downloads.pop(self._source(msg), None)
        return False

    def _on_mission_write(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        mission_type = int(getattr(msg, "mission_type", 0))
        # Addressed to exactly the sender: MAVProxy's upload stalls otherwise.
        self._send(
            mavlink.MAVLink_mission_ack_message(
                *self._source(msg), mavlink.MAV_MISSION_DENIED, mission_type
            )
        )
        self.statustext(Severity.WARNING, "Mission upload refused: the route is planned on board")
        return True

    def _on_mission_set_current(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        self.statustext(Severity.WARNING, "Set current waypoint refused: the planner orders it")
        if self._status is not None:
            self._send(codec.mission_current(self._status, self._seqs, len(self._items)))
        return True

    # ----------------------------------------------------------------------- the rest

    def _on_request_data_stream(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        stream = int(msg.req_stream_id)
        if stream == mavlink.MAV_DATA_STREAM_ALL:
            ids: tuple[int, ...] = tuple(codec.TELEMETRY)
        else:
            ids = codec.DATA_STREAMS.get(stream, ())
        rate = min(float(msg.req_message_rate), self.config.max_rate_hz)
        for msg_id in ids:
            on = msg.start_stop and rate > 0
            self._intervals_ns[msg_id] = round(1e9 / rate) if on else None
            self._next_due.pop(msg_id, None)
        return bool(ids)

    def _on_ftp(self, msg: Any) -> bool:
        if not self._for_us(msg):
            return False
        self._send(codec.ftp_nak(msg))
        return True

    def _on_setup_signing(self, msg: Any) -> bool:
        self._counts["signing_setup_ignored"] += 1
        log.warning(
            "SETUP_SIGNING from %d:%d ignored: the key comes from [gcs] signing_key only",
            *self._source(msg),
        )
        return False


def _name(param_id: Any) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", "replace")
    return str(param_id).rstrip("\x00")


__all__ = [
    "SELECTABLE_MODES",
    "AttitudeReport",
    "Capture",
    "CommandKind",
    "CommandResult",
    "CommandStatus",
    "GcsCounters",
    "GcsLink",
    "GcsLinkState",
    "GcsVehicle",
    "GeoPoint",
    "GpsFixType",
    "GpsReport",
    "ManualInput",
    "MissionSnapshot",
    "Mode",
    "Position",
    "SensorHealth",
    "SensorState",
    "Severity",
    "SystemState",
    "VehicleCommand",
    "VehicleStatus",
    "Waypoint",
]
