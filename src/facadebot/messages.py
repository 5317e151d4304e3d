"""Typed messages that flow between the parts of facadebot.

Every message carries ``t_ns``, the receiving process's monotonic clock
(``time.monotonic_ns()``) when it arrived — or, in a replayed log, the log's own clock in
nanoseconds — and, where the device has one, the device's own time beside it. Units are in
the field names; angles are radians, yaw is ENU (0 east, counter-clockwise), as everywhere
inside facadebot. Drivers and log readers convert compass headings and NED conventions at the
edge.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Any


class FixQuality(enum.IntEnum):
    """GPS fix quality, ordered from worst to best (NMEA GGA quality, NavSatFix status, …)."""

    NONE = 0
    DEAD_RECKONING = 1
    AUTONOMOUS = 2
    """A plain 2-D/3-D GNSS fix."""
    DGPS = 3
    """Differential or SBAS corrected."""
    RTK_FLOAT = 4
    RTK_FIXED = 5


@dataclass(frozen=True, slots=True)
class GpsFix:
    """A position fix, with what is known of its uncertainty and the ground velocity."""

    t_ns: int
    lat_deg: float
    lon_deg: float
    quality: FixQuality
    alt_m: float | None = None
    hdop: float | None = None
    satellites: int | None = None
    sigma_east_m: float | None = None
    """1-σ horizontal errors from GST (or a NavSatFix covariance), when the receiver gives them."""
    sigma_north_m: float | None = None
    speed_mps: float | None = None
    """Speed over ground and course over ground (compass degrees: 0 north, clockwise)."""
    course_deg: float | None = None
    utc_s: float | None = None
    """Device time: seconds since the Unix epoch, UTC."""
    mode: int = 0
    """Fix dimension as gpsd reports it: 1 no fix, 2 two-dimensional, 3 three-dimensional; 0 unknown."""


@dataclass(frozen=True, slots=True)
class Attitude:
    """Orientation of the vehicle body (REP-103: x forward, y left, z up) in ENU."""

    t_ns: int
    yaw_rad: float
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    yaw_sigma_rad: float | None = None
    source: str = "imu"
    """``imu`` (a fused orientation), ``compass`` (magnetic, declination still to apply)."""


@dataclass(frozen=True, slots=True)
class YawRate:
    """The gyro's rate about the vertical (ENU z, counter-clockwise positive)."""

    t_ns: int
    rate_radps: float


@dataclass(frozen=True, slots=True)
class WheelSpeed:
    """Forward speed of the vehicle along its body x axis, from wheel odometry or the ESC."""

    t_ns: int
    speed_mps: float


@dataclass(frozen=True, slots=True)
class Acceleration:
    """The IMU's specific force in the body frame (REP-103: x forward, y left, z up), m/s²:
    level and at rest it reads +g on z."""

    t_ns: int
    forward_mps2: float
    left_mps2: float
    up_mps2: float


@dataclass(frozen=True, slots=True)
class ReferencePose:
    """A log's own estimate or ground truth, for comparison (local frame of the log, metres)."""

    t_ns: int
    lat_deg: float | None = None
    lon_deg: float | None = None
    north_m: float | None = None
    east_m: float | None = None
    source: str = ""
    truth: bool = False
    """The log's ground truth (a simulator's state), not an estimate."""


@dataclass(frozen=True, slots=True)
class NodeStatus:
    """A DroneCAN node's heartbeat (uavcan.protocol.NodeStatus)."""

    t_ns: int
    node_id: int
    uptime_s: int
    health: int
    """0 OK, 1 warning, 2 error, 3 critical."""
    mode: int
    """0 operational, 1 initialization, 2 maintenance, 3 software update, 7 offline."""
    vendor_status: int = 0


@dataclass(frozen=True, slots=True)
class EscStatus:
    """ESC telemetry (uavcan.equipment.esc.Status)."""

    t_ns: int
    node_id: int
    esc_index: int
    rpm: int
    voltage_v: float
    current_a: float
    temperature_k: float
    error_count: int
    power_rating_pct: int


@dataclass(frozen=True, slots=True, eq=False)
class CameraFrame:
    """One captured frame (BGR pixels) with its capture time and sequence number."""

    t_ns: int
    index: int
    image: Any
    """numpy array, height × width × 3, uint8."""
    device_t_ms: float | None = None
    """The source's own timestamp (CAP_PROP_POS_MSEC) where it gives one."""


@dataclass(frozen=True, slots=True)
class VehiclePose:
    """The fused pose the onboard EKF publishes (local ENU metres, yaw 0 east CCW)."""

    t_ns: int
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    yaw_rate_radps: float
    covariance: tuple[tuple[float, float, float], ...]
    """3 × 3 over (x, y, yaw): m², m·rad, rad²."""
    lat_deg: float | None
    lon_deg: float | None
    health: str
    """The EKF's position health: ``healthy``, ``degraded`` or ``failed``."""
    health_reason: str = ""

    @property
    def position_sigma_m(self) -> float:
        """The larger 1-σ axis of the position error ellipse."""
        (a, b, _), (_, d, _), _ = self.covariance
        half_trace, det = (a + d) / 2.0, a * d - b * b
        return float(max(half_trace + max(half_trace**2 - det, 0.0) ** 0.5, 0.0) ** 0.5)


@dataclass(frozen=True, slots=True)
class DriveCommand:
    """What the daemon commands the ESC and steering servo: −1 … 1 each, 0 neutral;
    throttle positive forward, steering positive to the left (counter-clockwise)."""

    t_ns: int
    throttle: float
    steering: float
    reason: str
    """Who decided: ``navigator``, ``neutral: <why>``, ``manual``."""


SensorMessage = GpsFix | Attitude | YawRate | WheelSpeed | Acceleration | ReferencePose
