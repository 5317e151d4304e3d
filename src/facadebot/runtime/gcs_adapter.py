"""The daemon as the ground-station link sees it: :class:`GcsVehicle` over :class:`Onboard`.

Modes (ArduPilot Rover numbers, so MAVProxy and QGroundControl name them) from the mission
state — HOLD while idle, armed, paused, held by a failsafe or complete; AUTO while planning,
driving or capturing; MANUAL; RTL while returning to the start — and the commands back:

=============  ==============================================================================
command        in the mission table
=============  ==============================================================================
arm            IDLE → ARMED (refused while a failsafe condition holds, unless forced)
disarm         any → IDLE (neutral at once)
mode AUTO      ARMED → start; HOLD → resume (or back to the scan from MANUAL)
mode HOLD      the scan or RTL → pause; MANUAL → hold
mode MANUAL    ARMED/HOLD → MANUAL (MANUAL_CONTROL drives; the link's timeout → neutral)
mode RTL       → RETURNING (drive back to where the scan started, then hold)
pause/continue the scan → HOLD / HOLD → where it was
=============  ==============================================================================

The route is the guards: the greedy tour in full, or the particle planner's guards so far
and the one being driven to (the generation changes as it adds one). Each guard carries its
capture: the head pointed at the first span's centre (region of interest), and the frames
the daemon takes there.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from facadebot.config.schema import RobotConfig
from facadebot.messages import Attitude, FixQuality, GpsFix, VehiclePose

from .gcs import (
    AttitudeReport,
    Capture,
    CommandKind,
    CommandResult,
    GcsLink,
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
from .mission import ACTIVE, Change, State

if TYPE_CHECKING:
    from .daemon import Onboard

MODE_OF = {
    State.IDLE: Mode.HOLD,
    State.ARMED: Mode.HOLD,
    State.PLANNING: Mode.AUTO,
    State.DRIVING: Mode.AUTO,
    State.CAPTURING: Mode.AUTO,
    State.HOLD: Mode.HOLD,
    State.FAILSAFE: Mode.HOLD,
    State.MANUAL: Mode.MANUAL,
    State.COMPLETE: Mode.HOLD,
    State.RETURNING: Mode.RTL,
}
"""The ground station's mode for every mission state."""

SEVERITY = {"warning": Severity.WARNING, "info": Severity.INFO, "critical": Severity.CRITICAL}


def _fix_type(fix: GpsFix) -> GpsFixType:
    """GPS_RAW_INT's fix type from our fix's quality and dimension."""
    if fix.quality == FixQuality.NONE:
        return GpsFixType.NO_FIX
    better = {
        FixQuality.DGPS: GpsFixType.DGPS,
        FixQuality.RTK_FLOAT: GpsFixType.RTK_FLOAT,
        FixQuality.RTK_FIXED: GpsFixType.RTK_FIXED,
    }
    if fix.quality in better:
        return better[fix.quality]
    return GpsFixType.FIX_2D if fix.mode == 2 else GpsFixType.FIX_3D


def _sensor(health: str, present: bool = True) -> SensorState:
    if not present:
        return SensorState.ABSENT
    return SensorState.HEALTHY if health in ("ok", "degraded") else SensorState.UNHEALTHY


class GcsAdapter:
    """Implements :class:`~facadebot.runtime.gcs.GcsVehicle` and the daemon's
    :class:`~facadebot.runtime.daemon.MissionListener` (see the module docstring)."""

    def __init__(self, onboard: Onboard) -> None:
        self.onboard = onboard
        self.link: GcsLink | None = None
        self._generation = 0
        self._route_key: tuple[object, ...] = ()

    # ----------------------------------------------------------------- GcsVehicle

    def status(self) -> VehicleStatus:
        ob = self.onboard
        state = ob.mission.state
        healthy, _why = ob.supervisor.healthy()
        pose: VehiclePose | None = ob.topics.latest("pose")
        fix: GpsFix | None = ob.topics.latest("gps/fix")
        att: Attitude | None = ob.topics.latest("imu/attitude")
        drivers = {n: d.health.value for n, d in ob.drivers.named().items()}
        ekf = ob.ekf.health(ob._now_s()).status
        sensors = SensorHealth(
            gps=_sensor(drivers["gps"]),
            imu=_sensor(drivers["imu"]),
            compass=_sensor(drivers["imu"]),
            ekf=SensorState.HEALTHY if ekf != "failed" else SensorState.UNHEALTHY,
            esc=_sensor(drivers["esc"]),
            servo=_sensor(drivers["esc"]),
            ptz=_sensor(drivers["ptz"]),
            camera=_sensor(drivers["camera"]),
        )
        system = (
            SystemState.CRITICAL
            if state == State.FAILSAFE
            else SystemState.ACTIVE
            if state in ACTIVE or state in (State.MANUAL, State.RETURNING)
            else SystemState.STANDBY
        )
        position = None
        if pose is not None and pose.lat_deg is not None and pose.lon_deg is not None:
            position = Position(
                pose.lat_deg,
                pose.lon_deg,
                fix.alt_m if fix is not None and fix.alt_m is not None else 0.0,
                pose.x_m,
                pose.y_m,
                pose.yaw_rad,
                pose.speed_mps,
                pose.yaw_rate_radps,
            )
        gps = None
        if fix is not None:
            gps = GpsReport(
                _fix_type(fix),
                fix.satellites,
                fix.hdop,
                fix.lat_deg if math.isfinite(fix.lat_deg) else 0.0,
                fix.lon_deg if math.isfinite(fix.lon_deg) else 0.0,
                fix.alt_m or 0.0,
                fix.speed_mps,
                fix.course_deg,
                int((fix.utc_s or 0.0) * 1e6),
            )
        command = ob.topics.latest("drive/command")
        return VehicleStatus(
            mode=MODE_OF[state],
            armed=state != State.IDLE,
            system_state=system,
            healthy=healthy,
            sensors=sensors,
            position=position,
            gps=gps,
            attitude=AttitudeReport(att.roll_rad, att.pitch_rad) if att is not None else None,
            mission_index=self._mission_index(),
            paused=state == State.HOLD,
            throttle=command.throttle if command is not None else 0.0,
        )

    def mission(self) -> MissionSnapshot:
        ob = self.onboard
        guards = list(ob.source_guards())
        tour = getattr(ob.source, "tour", None)
        if tour is not None:
            guards = list(tour)
        elif ob.current is not None:
            guards.append(ob.current.guard)
        # Home (item 0) is part of the route: it becomes known at arming, and a ground
        # station that downloaded before must be told the mission changed.
        home_key = None if ob.home is None else (round(ob.home[0], 3), round(ob.home[1], 3))
        key = (home_key, *((round(g.x_m, 3), round(g.y_m, 3)) for g in guards))
        if key != self._route_key:
            self._route_key = key
            self._generation += 1
        home = None
        if ob.home is not None:
            lon, lat = ob.world.frame.to_wgs84(*ob.home)
            home = GeoPoint(float(lat), float(lon))
        waypoints = []
        for g in guards:
            roi = None
            if g.spans:
                span = g.spans[0]
                wall = next(w for w in ob.walls if w.id == span.wall_id)
                centre = wall.point_at((span.s0_m + span.s1_m) / 2.0, wall.height_m / 2.0)
                lon, lat = ob.world.frame.to_wgs84(float(centre[0]), float(centre[1]))
                roi = GeoPoint(float(lat), float(lon), float(centre[2]))
            waypoints.append(
                Waypoint(
                    g.lat_deg,
                    g.lon_deg,
                    hold_s=0.0,
                    capture=Capture(
                        tilt_deg=g.tilt_deg, roi=roi, images=ob.cfg.scan.frames_per_shot
                    ),
                )
            )
        return MissionSnapshot(self._generation, home, tuple(waypoints))

    def command(self, command: VehicleCommand) -> CommandResult:
        ob = self.onboard
        state = ob.mission.state
        if command.kind == CommandKind.ARM:
            if state != State.IDLE:
                return CommandResult.accepted()
            if ob.failsafe.tripped and not command.force:
                return CommandResult.temporarily_rejected(f"not ready: {ob.failsafe.reason()}")
            return self._fire("arm", "ground station")
        if command.kind == CommandKind.DISARM:
            return (
                CommandResult.accepted()
                if state == State.IDLE
                else self._fire("disarm", "ground station")
            )
        if command.kind == CommandKind.PAUSE:
            return self._fire("pause", "ground station")
        if command.kind == CommandKind.CONTINUE:
            return self._fire("resume", "ground station")
        mode = command.mode
        if state == State.IDLE:
            return CommandResult.denied("disarmed: arm first")
        if mode == Mode.HOLD:
            if state in (State.ARMED, State.HOLD, State.FAILSAFE, State.COMPLETE):
                return CommandResult.accepted()
            return self._fire("hold" if state == State.MANUAL else "pause", "ground station: HOLD")
        if mode == Mode.AUTO:
            if state in ACTIVE:
                return CommandResult.accepted()
            if state == State.FAILSAFE:
                return CommandResult.temporarily_rejected(f"failsafe: {ob.failsafe.reason()}")
            if state == State.COMPLETE:
                return CommandResult.denied("the scan is complete")
            event = {State.ARMED: "start", State.MANUAL: "auto"}.get(state, "resume")
            if state == State.HOLD and ob.mission.paused_from in (None, State.MANUAL, State.ARMED):
                event = "auto"
            return self._fire(event, "ground station: AUTO")
        if mode == Mode.MANUAL:
            return self._fire("manual", "ground station: MANUAL")
        if mode == Mode.RTL:
            if ob.home is None:
                return CommandResult.denied("no start position recorded yet")
            return self._fire("rtl", "ground station: RTL")
        return CommandResult.denied(f"mode {mode} is not supported")

    def manual_control(self, control: ManualInput) -> None:
        # MANUAL_CONTROL steers positive to the right; our commands are positive to the left.
        throttle = max(0.0, min(1.0, control.throttle))
        steering = max(-1.0, min(1.0, -control.steering))
        self.onboard.manual = (throttle, steering)

    def settings(self) -> RobotConfig:
        return self.onboard.cfg

    def apply_settings(self, settings: RobotConfig) -> CommandResult:
        ob = self.onboard
        old = ob.cfg
        if settings.planning != old.planning:
            return CommandResult.denied(
                "the free space and buckets are built at start: set planning keys in robot.toml"
            )
        ob.cfg = settings
        ob.navigator.vehicle = settings.vehicle
        ob.ekf.cfg = settings.ekf
        ob.drivers.esc.node_timeout_s = settings.devices.can.node_timeout_s
        ob.drivers.imu.timeout_s = settings.devices.imu.timeout_s
        if self.link is not None:
            self.link.config = settings.gcs
        return CommandResult.accepted()

    # ----------------------------------------------------------------- MissionListener

    def transition(self, change: Change) -> None:
        if self.link is not None:
            self.link.statustext(
                Severity.NOTICE, f"{change.source.value} → {change.target.value}: {change.reason}"
            )

    def text(self, severity: str, text: str) -> None:
        if self.link is not None:
            self.link.statustext(SEVERITY.get(severity, Severity.INFO), text)

    def reached(self, guard_index: int) -> None:
        if self.link is not None:
            self.link.item_reached(guard_index)

    # ----------------------------------------------------------------- helpers

    def _mission_index(self) -> int | None:
        ob = self.onboard
        if ob.mission.state == State.COMPLETE:
            return len(self._route_key)
        if ob.current is None and ob.mission.state in (State.IDLE, State.ARMED):
            return None
        tour = getattr(ob.source, "tour", None)
        if tour is not None and ob.current is not None:
            return next(
                (i for i, g in enumerate(tour) if g.xy.tolist() == ob.current.guard.xy.tolist()),
                None,
            )
        return len(ob.source_guards())

    def _fire(self, event: str, reason: str) -> CommandResult:
        ob = self.onboard
        if ob.mission.allowed(event) is None:
            return CommandResult.denied(f"{event} is not possible while {ob.mission.state.value}")
        ob.fire(event, reason)
        return CommandResult.accepted()
