"""The narrow interface between the onboard daemon and the ground-station link.

The daemon implements :class:`GcsVehicle`; the link (:class:`facadebot.runtime.gcs.GcsLink`)
calls it and never reaches into the daemon otherwise. Everything crossing the interface is a
frozen dataclass or an enum, so the link can keep what it was handed. Import these names
from :mod:`facadebot.runtime.gcs`.

Conventions are the project's (DESIGN.md): positions in the local ENU frame (x east, y north,
metres) plus WGS84 degrees, yaw 0 east and counter-clockwise positive, radians inside. The
link converts to MAVLink's NED and centi-degree units at its edge.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol

from facadebot.config.schema import RobotConfig


class Mode(enum.IntEnum):
    """The robot's modes, numbered as ArduPilot Rover's (the HEARTBEAT's custom_mode), so
    MAVProxy and QGroundControl show their names."""

    MANUAL = 0
    """Driven from the ground station (MANUAL_CONTROL), with the no-input timeout."""
    HOLD = 4
    """Stopped: throttle neutral, steering held; the scan paused or not started."""
    AUTO = 10
    """The scan: drive the planned route, capture at every guard."""
    RTL = 11
    """Return to the start (home) and hold there."""
    INITIALISING = 16
    """Starting up (drivers, EKF not ready); not selectable."""


SELECTABLE_MODES = frozenset({Mode.MANUAL, Mode.HOLD, Mode.AUTO, Mode.RTL})
"""Modes a ground station may ask for; others are answered UNSUPPORTED by the link."""


class SystemState(enum.IntEnum):
    """MAV_STATE, the HEARTBEAT's system_status."""

    UNINIT = 0
    BOOT = 1
    CALIBRATING = 2
    STANDBY = 3
    ACTIVE = 4
    CRITICAL = 5
    EMERGENCY = 6
    POWEROFF = 7
    TERMINATION = 8


class GpsFixType(enum.IntEnum):
    """GPS_FIX_TYPE as GPS_RAW_INT carries it."""

    NO_GPS = 0
    NO_FIX = 1
    FIX_2D = 2
    FIX_3D = 3
    DGPS = 4
    RTK_FLOAT = 5
    RTK_FIXED = 6


class SensorState(enum.StrEnum):
    """One sensor's SYS_STATUS bits: present / enabled / healthy."""

    ABSENT = "absent"
    """Not fitted: no bit set."""
    DISABLED = "disabled"
    """Fitted but not in use: present (and healthy, so no ground station flags it)."""
    UNHEALTHY = "unhealthy"
    """Present, enabled, not healthy (lost, failing, stale)."""
    HEALTHY = "healthy"


@dataclass(frozen=True)
class SensorHealth:
    """Per-sensor health from the drivers and the EKF (the daemon maps driver Health)."""

    gps: SensorState = SensorState.ABSENT
    imu: SensorState = SensorState.ABSENT
    """Gyro and accelerometer of the orientation board."""
    compass: SensorState = SensorState.ABSENT
    ekf: SensorState = SensorState.ABSENT
    esc: SensorState = SensorState.ABSENT
    servo: SensorState = SensorState.ABSENT
    ptz: SensorState = SensorState.ABSENT
    camera: SensorState = SensorState.ABSENT


@dataclass(frozen=True)
class GeoPoint:
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    """Above mean sea level (home); relative to home (waypoints, ROI)."""


@dataclass(frozen=True)
class Position:
    """The EKF's pose estimate."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    """Above mean sea level."""
    x_m: float
    """Local ENU frame: east."""
    y_m: float
    """Local ENU frame: north."""
    yaw_rad: float
    """ENU: 0 east, counter-clockwise positive."""
    speed_mps: float
    """Forward speed (negative reversing)."""
    yaw_rate_radps: float = 0.0


@dataclass(frozen=True)
class GpsReport:
    """The GPS receiver's latest fix, as received (not the EKF's estimate)."""

    fix_type: GpsFixType
    satellites: int | None = None
    hdop: float | None = None
    lat_deg: float = 0.0
    lon_deg: float = 0.0
    alt_m: float = 0.0
    ground_speed_mps: float | None = None
    course_deg: float | None = None
    """Course over ground: 0 north, clockwise (as the receiver reports it)."""
    time_usec: int = 0
    """UTC of the fix in µs since the Unix epoch; 0: unknown."""


@dataclass(frozen=True)
class AttitudeReport:
    """Roll and pitch as :class:`facadebot.messages.Attitude` has them (the IMU driver's
    ENU/FLU conversion: pitch = −pitch_ned); yaw comes from :class:`Position`."""

    roll_rad: float = 0.0
    pitch_rad: float = 0.0
    roll_rate_radps: float = 0.0
    pitch_rate_radps: float = 0.0


@dataclass(frozen=True)
class VehicleStatus:
    """Everything the telemetry is made of, sampled by the link up to 20 times a second:
    ``status()`` must be cheap (return a prepared snapshot)."""

    mode: Mode
    armed: bool
    system_state: SystemState
    healthy: bool
    """The supervisor's health. False: no HEARTBEAT is sent (a wedged daemon must not look
    alive to the ground station); the rest of the telemetry still goes out."""
    sensors: SensorHealth = field(default_factory=SensorHealth)
    position: Position | None = None
    gps: GpsReport | None = None
    attitude: AttitudeReport | None = None
    mission_index: int | None = None
    """Index into :attr:`MissionSnapshot.waypoints` of the waypoint being driven to; None
    before the scan starts; ``len(waypoints)`` when it is complete."""
    paused: bool = False
    """The scan is paused (MAV_CMD_DO_PAUSE_CONTINUE)."""
    throttle: float = 0.0
    """Drive command, −1…1 (VFR_HUD shows |throttle| in %)."""


@dataclass(frozen=True)
class Capture:
    """What the robot does at a guard: aim the PTZ, then take pictures."""

    pan_deg: float = 0.0
    """Relative to the robot's forward axis, counter-clockwise positive (ENU)."""
    tilt_deg: float = 0.0
    """Up positive."""
    roi: GeoPoint | None = None
    """A point to look at instead of pan/tilt (the wall's centre), altitude above home."""
    images: int = 1
    interval_s: float = 0.0


@dataclass(frozen=True)
class Waypoint:
    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0
    """Above home."""
    hold_s: float = 0.0
    capture: Capture | None = None
    """None: a point on the path; set: a guard."""


@dataclass(frozen=True)
class MissionSnapshot:
    """The planned route. ``generation`` changes whenever the route changes (the online
    planner added a guard): the link then serves the new list and tells the ground station."""

    generation: int
    home: GeoPoint | None
    """Where the robot started (mission item 0, HOME_POSITION); None until known."""
    waypoints: tuple[Waypoint, ...] = ()


class CommandKind(enum.StrEnum):
    ARM = "arm"
    DISARM = "disarm"
    SET_MODE = "set_mode"
    """Also what MAV_CMD_NAV_RETURN_TO_LAUNCH (mode RTL) and MAV_CMD_MISSION_START (mode
    AUTO) arrive as."""
    PAUSE = "pause"
    CONTINUE = "continue"


@dataclass(frozen=True)
class VehicleCommand:
    kind: CommandKind
    mode: Mode | None = None
    """SET_MODE only; always one of :data:`SELECTABLE_MODES`."""
    force: bool = False
    """ARM/DISARM with the force magic (2989 / 21196): skip checks."""
    source: tuple[int, int] = (0, 0)
    """The ground station's MAVLink system and component id."""


class CommandStatus(enum.IntEnum):
    """MAV_RESULT, what COMMAND_ACK carries."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


@dataclass(frozen=True)
class CommandResult:
    status: CommandStatus
    reason: str = ""
    """Why not (sent to the ground station as a WARNING STATUSTEXT); empty when accepted."""

    @classmethod
    def accepted(cls) -> CommandResult:
        return cls(CommandStatus.ACCEPTED)

    @classmethod
    def denied(cls, reason: str) -> CommandResult:
        return cls(CommandStatus.DENIED, reason)

    @classmethod
    def temporarily_rejected(cls, reason: str) -> CommandResult:
        return cls(CommandStatus.TEMPORARILY_REJECTED, reason)


@dataclass(frozen=True)
class ManualInput:
    """MANUAL_CONTROL as ArduPilot Rover reads it: steering from y, throttle from z."""

    throttle: float
    """−1 (full reverse) … 1 (full forward)."""
    steering: float
    """−1 (full left) … 1 (full right)."""
    buttons: int = 0
    timeout: bool = False
    """True when the link sends neutral because no input came for ``manual_timeout_s``."""


class Severity(enum.IntEnum):
    """MAV_SEVERITY of a STATUSTEXT."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


class GcsVehicle(Protocol):
    """What the daemon implements for the link. All methods are called on the event loop
    and must return promptly (no I/O); exceptions propagate out of :meth:`GcsLink.run`."""

    def status(self) -> VehicleStatus:
        """The current state (a prepared snapshot; called up to 20 times a second)."""
        ...

    def mission(self) -> MissionSnapshot:
        """The current route (called about once a second and for each download)."""
        ...

    def command(self, command: VehicleCommand) -> CommandResult:
        """Carry out (or refuse) a ground station's command; the result is its COMMAND_ACK."""
        ...

    def manual_control(self, control: ManualInput) -> None:
        """Drive in MANUAL (only called while status().mode is MANUAL)."""
        ...

    def settings(self) -> RobotConfig:
        """The config in force (the parameters are read from it)."""
        ...

    def apply_settings(self, settings: RobotConfig) -> CommandResult:
        """Take a changed config (one parameter changed, already validated by the schema);
        refuse it with a reason, e.g. a value that cannot change while driving."""
        ...


@dataclass(frozen=True)
class GcsCounters:
    """The link's counters, for health and the daemon's logs."""

    messages_in: int = 0
    """Frames accepted (parsed; signed correctly when signing is on)."""
    messages_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    bad_data: int = 0
    """Frames that failed to parse (CRC, framing, length)."""
    bad_signature: int = 0
    """Signed frames whose signature was wrong or replayed; ignored."""
    unsigned_ignored: int = 0
    """Unsigned frames ignored because signing is on."""
    unknown_ignored: int = 0
    """Frames of message ids the dialect does not know (never acted on)."""
    dropped_in: int = 0
    """Messages dropped from the full input queue (oldest first)."""
    acted_on: int = 0
    """Messages that made the link do something (reply, call the vehicle, record a GCS)."""
    commands: int = 0
    manual_timeouts: int = 0
    signing_setup_ignored: int = 0
    """SETUP_SIGNING messages ignored: the key comes only from the key file."""


@dataclass(frozen=True)
class GcsLinkState:
    """The link as the daemon's failsafe sees it (:meth:`GcsLink.state`)."""

    connected: bool
    """The transport is open."""
    signing: bool
    gcs_seen: bool
    """A ground station's HEARTBEAT was received at least once."""
    heartbeat_age_s: float | None
    """Since the last ground-station HEARTBEAT; None if none yet."""
    lost: bool
    """A ground station was seen and none has sent a HEARTBEAT for ``link_timeout_s``."""
    failsafe: bool
    """``lost`` and ``failsafe_enabled``: the daemon should apply ``failsafe_action``."""
    failsafe_action: str
    """``[gcs] failsafe_action``: ``hold`` or ``rtl``."""
    counters: GcsCounters
