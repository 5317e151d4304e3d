"""A pose EKF fusing GPS, heading, gyro and wheel speed, with a consistency monitor.

A pure class: no asyncio and no clock of its own. Every measurement carries its time and
the filter predicts to it; replaying a log and running live are the same code.

**State** (8, ENU local frame of :class:`~facadebot.world.local_frame.LocalFrame`)::

    x = [ px  py   vx   vy   ψ    ω      b_g    b_ψ ]
          m   m    m/s  m/s  rad  rad/s  rad/s  rad
    position, world velocity, yaw (0 east, CCW), yaw rate, gyro bias, heading-sensor bias

The heading bias earns its place: a compass or IMU yaw is off by a slowly varying few degrees
(soft iron, mounting, an un-referenced IMU), which white measurement noise cannot describe.
Without it, 30–100 heading updates a second make the filter certain of a wrong yaw, the track
walks away from GPS and the gate ends up rejecting every fix. With it, the truck's motion
(GPS course, the sideways constraint) observes the true yaw and the bias takes the rest;
while GPS is away the bias's uncertainty keeps the yaw, and so the position, honest.

A velocity vector rather than a speed keeps vehicles that move sideways (a copter) in the
same filter; the truck's non-holonomic constraint is a pseudo-measurement instead.

**Motion model** over dt (``truck``: coordinated turn, the velocity turns with the body;
``free``: constant velocity):

    px' = px + vx dt            py' = py + vy dt
    [vx' vy'] = R(ω dt)[vx vy]  (truck)      [vx' vy'] = [vx vy]  (free)
    ψ' = ψ + ω dt               ω' = ω       b_g' = b_g      b_ψ' = b_ψ

With c = cos ωdt, s = sin ωdt the non-trivial Jacobian entries (truck) are
∂vx'/∂vx = c, ∂vx'/∂vy = −s, ∂vx'/∂ω = −dt·vy', ∂vy'/∂vx = s, ∂vy'/∂vy = c,
∂vy'/∂ω = dt·vx'; everything else is the identity plus ∂px'/∂vx = ∂py'/∂vy = ∂ψ'/∂ω = dt.
Process noise is continuous white acceleration per axis with spectral density σ_a²,
σ_a = a₀ + k·|v| (it grows with speed): Q = σ_a²·[[dt³/3, dt²/2], [dt²/2, dt]] for (p, v),
likewise for (ψ, ω), so the covariance grows the same whatever the step size (the discrete
σ²·G Gᵀ form does not: it shrinks with more, shorter steps); the biases walk with σ_b²·dt.

**Measurements** (h(x), Jacobian H):

- GPS position, ``gps_latency_s`` = τ old: h = [px − τ·vx, py − τ·vy], ∂h/∂p = I₂,
  ∂h/∂v = −τ·I₂; R from the fix's GST or covariance sigmas, else (HDOP · UERE(quality))² on
  each axis, times the adaptive scale (below). Fixes without a position are not fused.
- GPS velocity from speed s and course c (compass degrees) above a minimum speed:
  z = s·[sin c, cos c], h = [vx, vy] − τ·a (a the IMU's world acceleration; without one, σ
  grows by τ·σ_a instead).
- Heading: h = ψ + b_ψ, H = [0 0 0 0 1 0 0 1], residual wrapped to (−π, π]; compass
  headings get the declination and the configured mounting offset first.
- Gyro: h = ω + b_g, H = [0 0 0 0 0 1 1 0].
- Wheel speed (along the body's x axis, projected to the horizontal with the last pitch):
  h = cos ψ·vx + sin ψ·vy, ∂h/∂vx = cos ψ, ∂h/∂vy = sin ψ, ∂h/∂ψ = −sin ψ·vx + cos ψ·vy.
- Sideways speed 0 (truck only, with every wheel update and every GPS velocity):
  h = −sin ψ·vx + cos ψ·vy, ∂h/∂vx = −sin ψ, ∂h/∂vy = cos ψ, ∂h/∂ψ = −cos ψ·vx − sin ψ·vy;
  σ = ``lateral_sigma_mps`` + |v|·tan(``lateral_slip_deg``).

**IMU accelerations** (levelled with the last roll and pitch: a = (a_fwd, a_left) in the
heading frame) replace the motion model while they come (for at most :data:`ACCEL_HOLD_S`
after the last): v' = v + R(ψ)a·dt, p' = p + v·dt + ½R(ψ)a·dt², ψ' = ψ + ω·dt, with
∂v'/∂ψ = R'(ψ)a·dt, ∂p'/∂ψ = ½R'(ψ)a·dt², R'(ψ)a = [−sin ψ·a₁ − cos ψ·a₂, cos ψ·a₁ − sin ψ·a₂],
and σ_a = ``imu_accel_noise_mps2``.

**Adaptive noise** (:meth:`PoseEkf._adapt`): from the GPS position innovations, the process
noise (a model that lags: innovations that run on one side) or the GPS's R (a receiver
noisier than it says: white innovations) grows while the running mean NIS is above its χ²
bound and shrinks back while it is below 1. A run of :data:`GPS_MISFIT_AFTER` fixes outside
the gate grows the position covariance until the fix fits (an *inflation*), or resets the
position where they are more than :data:`GPS_JUMP_M` away (a *reset*).

**Heading offset**: with ``heading_offset_deg`` unset, a truck learns it from the GPS course
(:class:`HeadingCalibration`) and restarts its yaw from the corrected heading.

Updates are Joseph form (filterpy's ``ExtendedKalmanFilter.update``) after a Mahalanobis
gate: a measurement with yᵀS⁻¹y above the χ² quantile ``gate_probability`` is rejected and
counted per sensor; its NIS still feeds the consistency monitor.

**Time.** A measurement at or after the filter's time is predicted to; one at most
``max_delay_s`` older is fused at the filter's time (the error is bounded by that delay
times the speed; no retrodiction); an older one is dropped and counted as *late*. After
:data:`REBASE_AFTER` consecutive late measurements (the source's clock jumped back) the
filter's time is moved to theirs, keeping the state, with the covariance grown as for a
``REBASE_GROWTH_S`` prediction. Long gaps are predicted in steps of at most
:data:`MAX_STEP_S`, so the covariance grows as it should while a sensor is silent.
"""

from __future__ import annotations

import functools
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from filterpy.kalman import ExtendedKalmanFilter
from scipy.stats import chi2

from facadebot.config import EkfSection
from facadebot.messages import (
    Acceleration,
    Attitude,
    FixQuality,
    GpsFix,
    ReferencePose,
    WheelSpeed,
    YawRate,
)
from facadebot.world.local_frame import LocalFrame

FloatArray = npt.NDArray[np.float64]
PX, PY, VX, VY, YAW, W, BG, BH = range(8)
N_STATE = 8
MAX_STEP_S = 1.0
SETTLE_FIXES = 5
"""A position is not called healthy until this many GPS fixes were fused after (re)initialising."""
GPS_MISFIT_AFTER = 3
"""After this many GPS fixes in a row fail the gate, the filter, not every receiver at once,
is wrong (a model that does not fit, a heading error, a long dead reckoning): its position
uncertainty is grown until the fix fits (counted as an *inflation*), or, where the
fix is further than ``GPS_JUMP_M`` away, the position is reset to it (a *reset*)."""
GPS_JUMP_M = 50.0
"""A GPS disagreement this large that persists is a genuine jump (the vehicle was carried, the
receiver re-acquired elsewhere): reset, not inflate."""
ADAPT_ALPHA = 0.2
"""Weight of the newest GPS NIS in its running mean (≈ the last 2/α − 1 = 9 fixes)."""
ADAPT_BOUND = float(chi2.ppf(0.99, 18) / 18)
"""The running mean of NIS/dof above this (the 99 % χ² bound of a mean of 9 fixes, 2-D) says
the model does not fit: the process noise grows."""
ADAPT_RHO_BOUND = 0.75
"""ρ (see :meth:`PoseEkf._adapt`) of white innovations has σ ≈ 0.24 over 9 fixes: above this
bound (3σ) they run on one side."""
ADAPT_GROWTH_MAX = 3.0
"""Per fix a scale grows by at most this factor: the running mean lags, and compounding on it
would overshoot."""
Q_SCALE_MAX = 1000.0
Q_SCALE_MAX_ODOMETRY = 3.0
R_SCALE_MAX = 25.0
R_SCALE_DEGRADED = 4.0
"""A GPS whose innovations say its σ is over twice what it reports is called degraded."""
"""The GPS's R grows to at most this (its σ to 5×) from the innovations."""
Q_SCALE_DECAY = 0.8
"""Per GPS fix while the innovations are below their expectation (mean NIS/dof < 1), the
scales shrink by this factor, back toward 1."""
ACCEL_HOLD_S = 0.5
"""An IMU acceleration drives the prediction for at most this long after it was measured."""
CAL_MIN_SPEED_MPS = 1.0
CAL_MAX_YAW_RATE_RADPS = 0.15
CAL_MIN_SAMPLES = 8
CAL_MAX_SPREAD_DEG = 20.0
"""The heading-offset calibration waits until its samples agree within this (median absolute
deviation)."""
CAL_COURSE_BASE_M = 3.0
"""Without a GPS course, the course is taken between fixes at least this far apart."""
REBASE_AFTER = 20
REBASE_GROWTH_S = 1.0
UERE_SCALE = {
    FixQuality.DEAD_RECKONING: 4.0,
    FixQuality.AUTONOMOUS: 1.0,
    FixQuality.DGPS: 0.4,
    FixQuality.RTK_FLOAT: 0.2,
    FixQuality.RTK_FIXED: 0.02,
}
"""UERE relative to ``gps_uere_m`` per fix quality, for fixes without GST sigmas."""
SENSORS = ("gps", "gps_velocity", "heading", "gyro", "wheel", "lateral", "accel")


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _wrap_array(a: FloatArray) -> FloatArray:
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi), dtype=float)


def _inv2(s: FloatArray) -> FloatArray:
    """Inverse of a 2 × 2 matrix in closed form."""
    a, b, c, d = s[0, 0], s[0, 1], s[1, 0], s[1, 1]
    det = float(a * d - b * c)
    return np.asarray(np.array([[d, -b], [-c, a]], dtype=float) / det, dtype=float)


def _angle_residual(a: FloatArray, b: FloatArray) -> FloatArray:
    return _wrap_array(np.asarray(a, float) - np.asarray(b, float))


@dataclass
class SensorStats:
    accepted: int = 0
    rejected: int = 0
    late: int = 0
    skipped: int = 0
    """Measurements that carried nothing to fuse (no fix, too slow for a course)."""
    last_t_s: float | None = None
    nis: deque[tuple[float, int, bool]] = field(default_factory=deque)
    """Recent (NIS, degrees of freedom, accepted) for the consistency monitor."""


@dataclass(frozen=True)
class Pose:
    t_s: float
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    vx_mps: float
    vy_mps: float
    yaw_rate_radps: float
    cov_xy: FloatArray
    """2 × 2 position covariance, m²."""
    lat_deg: float | None
    lon_deg: float | None

    @property
    def position_sigma_m(self) -> float:
        """The larger 1-σ axis of the position error ellipse."""
        return _larger_sigma(self.cov_xy)


def _larger_sigma(cov_xy: FloatArray) -> float:
    """√ of the larger eigenvalue of a symmetric 2 × 2 covariance (closed form)."""
    a, b, d = float(cov_xy[0, 0]), float(cov_xy[0, 1]), float(cov_xy[1, 1])
    return math.sqrt(max(0.5 * (a + d) + math.hypot(0.5 * (a - d), b), 0.0))


@functools.lru_cache(maxsize=256)
def _chi2_bound(probability: float, dof: int) -> float:
    """χ² quantile, cached: the health check asks for the same few at the control rate."""
    return float(chi2.ppf(probability, dof))


@dataclass
class HeadingCalibration:
    """The compass/IMU heading's offset from the GPS course, learnt while driving straight.

    Each sample is (GPS course − heading before any offset): from the fix's course over
    ground at speed, or, for fixes without one, from the direction between fixes
    :data:`CAL_COURSE_BASE_M` apart against the mean heading between them. Once the samples
    span ``distance_m`` driven and agree (median absolute deviation under
    :data:`CAL_MAX_SPREAD_DEG`), their circular median is the offset.
    """

    distance_m: float
    samples: list[float] = field(default_factory=list)
    driven_m: float = 0.0
    offset_rad: float | None = None
    anchor: tuple[float, float, float, float] | None = None
    """(t, x, y, heading) of the fix the course is measured from."""

    def add(self, course_minus_heading_rad: float, distance_m: float) -> None:
        self.samples.append(wrap_angle(course_minus_heading_rad))
        self.driven_m += distance_m
        if self.driven_m < self.distance_m or len(self.samples) < CAL_MIN_SAMPLES:
            return
        a = np.asarray(self.samples)
        centre = math.atan2(float(np.sin(a).mean()), float(np.cos(a).mean()))
        dev = _wrap_array(a - centre)
        median = wrap_angle(centre + float(np.median(dev)))
        spread = float(np.median(np.abs(_wrap_array(a - median))))
        if math.degrees(spread) <= CAL_MAX_SPREAD_DEG:
            self.offset_rad = median


@dataclass(frozen=True)
class Health:
    """``healthy`` / ``degraded`` / ``failed`` with the reason; per sensor the same words."""

    status: str
    reason: str
    sensors: dict[str, str]


class _Ekf(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy's EKF with our nonlinear prediction (filterpy's default is x = F x)."""

    def __init__(self) -> None:
        super().__init__(dim_x=N_STATE, dim_z=1)
        self.dt = 0.0
        self.truck = True
        self.accel: tuple[float, float] | None = None
        """Levelled IMU acceleration (forward, left) in m/s² driving this step, or None."""

    def predict_x(self, u: Any = 0) -> None:
        x, dt = self.x, self.dt
        vx, vy, w, yaw = float(x[VX, 0]), float(x[VY, 0]), float(x[W, 0]), float(x[YAW, 0])
        if self.accel is not None:
            c, s = math.cos(yaw), math.sin(yaw)
            ax = c * self.accel[0] - s * self.accel[1]
            ay = s * self.accel[0] + c * self.accel[1]
            x[PX, 0] += vx * dt + 0.5 * ax * dt * dt
            x[PY, 0] += vy * dt + 0.5 * ay * dt * dt
            x[VX, 0], x[VY, 0] = vx + ax * dt, vy + ay * dt
        else:
            x[PX, 0] += vx * dt
            x[PY, 0] += vy * dt
            if self.truck:
                c, s = math.cos(w * dt), math.sin(w * dt)
                x[VX, 0], x[VY, 0] = c * vx - s * vy, s * vx + c * vy
        x[YAW, 0] = wrap_angle(yaw + w * dt)  # b_g and b_ψ stay


class PoseEkf:
    """The pose filter (see the module docstring). Feed it messages with :meth:`process`."""

    def __init__(
        self,
        config: EkfSection | None = None,
        frame: LocalFrame | None = None,
        *,
        filterpy_update: bool = False,
    ) -> None:
        """``filterpy_update`` runs filterpy's own ``update`` (slower; for comparison)."""
        self.cfg = config or EkfSection()
        self.filterpy_update = filterpy_update
        self.frame = frame
        self._kf = _Ekf()
        self._kf.truck = self.cfg.motion == "truck"
        self._kf.x = np.zeros((N_STATE, 1))
        self._kf.P = np.diag(
            [
                1e6,
                1e6,
                4.0,
                4.0,
                math.pi**2,
                1.0,
                0.01**2,
                math.radians(self.cfg.heading_bias_sigma_deg) ** 2,
            ]
        )
        self.t_s: float | None = None
        self.position_initialized = False
        self.heading_initialized = False
        self.stats = {name: SensorStats() for name in SENSORS}
        self._late_run = 0
        self._gps_rejected_run = 0
        self._fixes_since_init = 0
        self.gps_resets = 0
        self.gps_inflations = 0
        """Times the position uncertainty was grown to take a run of misfit fixes."""
        self.q_scale = 1.0
        """Process-noise scale from the GPS innovations (1: the model fits)."""
        self.q_scale_max_seen = 1.0
        self.r_scale = 1.0
        """Scale of the GPS's R from the innovations (1: the receiver is as good as it says)."""
        self.r_scale_max_seen = 1.0
        self._nis_mean = 1.0
        self._rho_mean = 0.0
        self._white_prev: FloatArray | None = None
        self._pitch = 0.0
        self._roll = 0.0
        self._raw_heading: tuple[float, float] | None = None
        """(t, heading before the offset) of the last attitude: the calibration's input."""
        self.calibration = (
            HeadingCalibration(self.cfg.heading_calibration_distance_m)
            if self.cfg.heading_offset_deg is None and self.cfg.motion == "truck"
            else None
        )
        """Only a truck's heading follows its course; a ``free`` vehicle (a copter) flies any
        way it faces, so its offset cannot be learnt from the course."""
        self._last_fix: GpsFix | None = None
        self._gates = {d: float(chi2.ppf(self.cfg.gate_probability, d)) for d in (1, 2)}
        self._accel_in: tuple[float, float] | None = None
        self._accel_t = -math.inf
        self._i = np.eye(N_STATE)

    # ----------------------------------------------------------------------- inputs

    def process(self, msg: Any) -> bool:
        """Fuse one message; returns whether it changed the estimate."""
        if isinstance(msg, GpsFix):
            return self.update_gps(msg)
        if isinstance(msg, Attitude):
            return self.update_attitude(msg)
        if isinstance(msg, YawRate):
            return self.update_yaw_rate(msg)
        if isinstance(msg, WheelSpeed):
            return self.update_wheel_speed(msg)
        if isinstance(msg, Acceleration):
            return self.update_acceleration(msg)
        if isinstance(msg, ReferencePose):
            return False
        raise TypeError(f"PoseEkf cannot fuse {type(msg).__name__}")

    def update_gps(self, fix: GpsFix) -> bool:
        st = self.stats["gps"]
        if fix.quality == FixQuality.NONE or not (
            math.isfinite(fix.lat_deg) and math.isfinite(fix.lon_deg)
        ):
            st.skipped += 1
            self._last_fix = fix
            return False
        t = fix.t_ns * 1e-9
        if not self._advance(t, st):
            return False
        self._last_fix = fix
        if self.frame is None:
            self.frame = LocalFrame(fix.lat_deg, fix.lon_deg)
        x, y = self.frame.from_wgs84(fix.lon_deg, fix.lat_deg)
        z = np.array([float(x), float(y)])
        r = self._gps_covariance(fix)
        latency = self.cfg.gps_latency_s or 0.0
        if not self.position_initialized:
            self._reset_position(z, r)
            st.accepted += 1
            st.last_t_s = t
            fused = True
        else:
            # The fix tells where the vehicle was ``latency`` ago: h = p − latency·v.
            h = np.zeros((2, N_STATE))
            h[0, PX] = h[1, PY] = 1.0
            h[0, VX] = h[1, VY] = -latency
            fused = self._update("gps", z, h @ self._kf.x[:, 0], h, r, t)
            self._gps_rejected_run = 0 if fused else self._gps_rejected_run + 1
            if not fused and self._gps_rejected_run >= GPS_MISFIT_AFTER:
                fused = self._gps_misfit(z, h, r, t)
        self._fixes_since_init += int(fused)
        vel = self._gps_velocity(fix)
        if vel is not None:
            hv = np.zeros((2, N_STATE))
            hv[0, VX] = hv[1, VY] = 1.0
            hvx = hv @ self._kf.x[:, 0]
            sigma = self.cfg.gps_speed_sigma_mps
            if self._kf.accel is not None:  # the velocity latency ago: v − latency·a
                hvx = hvx - latency * self._world_accel()
            else:
                sigma += latency * self._sigma_accel(float(np.hypot(*vel)))
            fused |= self._update("gps_velocity", vel, hvx, hv, np.eye(2) * sigma**2, t)
            if self._kf.truck:
                fused |= self._update_lateral(t)
        if self.calibration is not None and self.calibration.offset_rad is None:
            self._calibrate_heading(fix, z, t)
        return fused

    def _reset_position(self, z: FloatArray, r: FloatArray) -> None:
        if self.position_initialized:
            self.gps_resets += 1
        self._kf.x[PX, 0], self._kf.x[PY, 0] = z
        self._kf.P[PX : PY + 1, :] = 0.0
        self._kf.P[:, PX : PY + 1] = 0.0
        self._kf.P[PX : PY + 1, PX : PY + 1] = r
        self.position_initialized = True
        self._gps_rejected_run = 0
        self._fixes_since_init = 0

    def _gps_misfit(self, z: FloatArray, h: FloatArray, r: FloatArray, t: float) -> bool:
        """A run of fixes that fail the gate: reset to a genuine jump, else grow the position
        uncertainty (P ← D P D, D = √λ on px and py: their cross-covariances grow by √λ only,
        so the fix moves the velocity and yaw little) until the fix fits, and fuse it; the
        process-noise scale takes λ, so a model that lags keeps up from then on."""
        kf = self._kf
        y = z - h @ kf.x[:, 0]
        if float(np.hypot(*y)) > GPS_JUMP_M:
            self._reset_position(z, r)
            self.stats["gps"].accepted += 1
            self.stats["gps"].last_t_s = t
            return True
        target = _chi2_bound(0.99, 2)
        d = np.ones(N_STATE)
        lam = 1.0
        for _ in range(40):
            lam *= 2.0
            d[[PX, PY]] = math.sqrt(lam)
            p = kf.P * np.outer(d, d)
            s = h @ p @ h.T + r
            if float(y @ np.linalg.solve(s, y)) <= target:
                break
        kf.P = p
        self.gps_inflations += 1
        self._gps_rejected_run = 0
        if self.cfg.adaptive_process_noise:
            self.q_scale = min(self._q_scale_max(), max(self.q_scale, lam))
            self.q_scale_max_seen = max(self.q_scale_max_seen, self.q_scale)
        return self._update("gps", z, h @ kf.x[:, 0], h, r, t)

    def _update_lateral(self, t: float) -> bool:
        """The truck's sideways speed is ~0, its σ growing with speed (tyre slip)."""
        x = self._kf.x[:, 0]
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        hl = np.zeros((1, N_STATE))
        hl[0, VX], hl[0, VY], hl[0, YAW] = -s, c, -c * x[VX] - s * x[VY]
        sigma = self.cfg.lateral_sigma_mps + math.hypot(x[VX], x[VY]) * math.tan(
            math.radians(self.cfg.lateral_slip_deg)
        )
        return self._update(
            "lateral",
            np.array([0.0]),
            np.array([-s * x[VX] + c * x[VY]]),
            hl,
            np.array([[sigma**2]]),
            t,
        )

    def _calibrate_heading(self, fix: GpsFix, z: FloatArray, t: float) -> None:
        """Feed the heading-offset calibration one fix (see :class:`HeadingCalibration`)."""
        cal = self.calibration
        assert cal is not None
        raw = self._raw_heading
        if raw is None or t - raw[0] > 0.3 or abs(float(self._kf.x[W, 0])) > CAL_MAX_YAW_RATE_RADPS:
            cal.anchor = None
            return
        speed_min = max(CAL_MIN_SPEED_MPS, self.cfg.gps_velocity_min_speed_mps)
        if fix.course_deg is not None and fix.speed_mps is not None:
            if fix.speed_mps >= speed_min and cal.anchor is not None:
                course = math.pi / 2 - math.radians(fix.course_deg)
                cal.add(course - raw[1], fix.speed_mps * (t - cal.anchor[0]))
            cal.anchor = (t, float(z[0]), float(z[1]), raw[1])
        elif cal.anchor is None or t - cal.anchor[0] > 5.0:
            cal.anchor = (t, float(z[0]), float(z[1]), raw[1])
        else:
            _t0, x0, y0, h0 = cal.anchor
            dist = math.hypot(z[0] - x0, z[1] - y0)
            if dist >= CAL_COURSE_BASE_M:
                heading = h0 + 0.5 * wrap_angle(raw[1] - h0)
                cal.add(math.atan2(z[1] - y0, z[0] - x0) - heading, dist)
                cal.anchor = (t, float(z[0]), float(z[1]), raw[1])
        if cal.offset_rad is not None:  # found: restart the yaw from the corrected heading
            self.heading_initialized = False
            self._kf.x[BH, 0] = 0.0
            self._kf.P[BH, :] = 0.0
            self._kf.P[:, BH] = 0.0
            self._kf.P[BH, BH] = math.radians(self.cfg.heading_bias_sigma_deg) ** 2

    @property
    def heading_offset_rad(self) -> float:
        """The offset added to every heading: configured, else calibrated, else 0."""
        if self.cfg.heading_offset_deg is not None:
            return math.radians(self.cfg.heading_offset_deg)
        if self.calibration is not None and self.calibration.offset_rad is not None:
            return self.calibration.offset_rad
        return 0.0

    def update_acceleration(self, msg: Acceleration) -> bool:
        """Hold the IMU's levelled acceleration as the prediction's input from now on."""
        st = self.stats["accel"]
        t = msg.t_ns * 1e-9
        if not self._advance(t, st):
            return False
        # Level with the last roll and pitch: f_h = (R_y(θ) R_x(φ) f)_xy in the heading frame.
        cp, sp = math.cos(self._pitch), math.sin(self._pitch)
        cr, sr = math.cos(self._roll), math.sin(self._roll)
        fy = cr * msg.left_mps2 - sr * msg.up_mps2
        fz = sr * msg.left_mps2 + cr * msg.up_mps2
        fx = cp * msg.forward_mps2 + sp * fz
        self._accel_in = (fx, fy)
        self._accel_t = t
        self._kf.accel = self._accel_in
        st.accepted += 1
        st.last_t_s = t
        return True

    def update_attitude(self, att: Attitude) -> bool:
        st = self.stats["heading"]
        t = att.t_ns * 1e-9
        if not self._advance(t, st):
            return False
        self._pitch, self._roll = att.pitch_rad, att.roll_rad
        yaw = att.yaw_rad
        if att.source == "compass":
            yaw -= math.radians(self.cfg.declination_deg)  # ENU yaw turns the other way
        self._raw_heading = (t, wrap_angle(yaw))
        yaw = wrap_angle(yaw + self.heading_offset_rad)
        sigma = att.yaw_sigma_rad or math.radians(self.cfg.heading_sigma_deg)
        if not self.heading_initialized:
            # ψ = z − b_ψ: its variance is R + P_bb and it is anti-correlated with the bias.
            p_bb = float(self._kf.P[BH, BH])
            self._kf.x[YAW, 0] = wrap_angle(yaw - float(self._kf.x[BH, 0]))
            self._kf.P[YAW, :] = 0.0
            self._kf.P[:, YAW] = 0.0
            self._kf.P[YAW, YAW] = sigma**2 + p_bb
            self._kf.P[YAW, BH] = self._kf.P[BH, YAW] = -p_bb
            self.heading_initialized = True
            st.accepted += 1
            st.last_t_s = t
            return True
        h = np.zeros((1, N_STATE))
        h[0, YAW] = h[0, BH] = 1.0
        return self._update(
            "heading",
            np.array([yaw]),
            np.array([self._kf.x[YAW, 0] + self._kf.x[BH, 0]]),
            h,
            np.array([[sigma**2]]),
            t,
            angle=True,
        )

    def update_yaw_rate(self, msg: YawRate) -> bool:
        t = msg.t_ns * 1e-9
        if not self._advance(t, self.stats["gyro"]):
            return False
        h = np.zeros((1, N_STATE))
        h[0, W] = h[0, BG] = 1.0
        return self._update(
            "gyro",
            np.array([msg.rate_radps]),
            h @ self._kf.x[:, 0],
            h,
            np.array([[self.cfg.gyro_sigma_radps**2]]),
            t,
        )

    def update_wheel_speed(self, msg: WheelSpeed) -> bool:
        t = msg.t_ns * 1e-9
        if not self._advance(t, self.stats["wheel"]):
            return False
        x = self._kf.x[:, 0]
        c, s = math.cos(x[YAW]), math.sin(x[YAW])
        h = np.zeros((1, N_STATE))
        h[0, VX], h[0, VY], h[0, YAW] = c, s, -s * x[VX] + c * x[VY]
        forward = msg.speed_mps * math.cos(self._pitch)
        fused = self._update(
            "wheel",
            np.array([forward]),
            np.array([c * x[VX] + s * x[VY]]),
            h,
            np.array([[self.cfg.wheel_sigma_mps**2]]),
            t,
        )
        if self._kf.truck:
            fused |= self._update_lateral(t)
        return fused

    def predict_to(self, t_s: float) -> None:
        """Predict the state to ``t_s`` without a measurement (a pose published between
        sparse measurements); earlier times are ignored."""
        if self.t_s is not None and t_s > self.t_s:
            self._predict(t_s - self.t_s)
            self.t_s = t_s

    # ----------------------------------------------------------------------- outputs

    def pose(self) -> Pose:
        x = self._kf.x[:, 0]
        lat = lon = None
        if self.frame is not None:
            lo, la = self.frame.to_wgs84(x[PX], x[PY])
            lat, lon = float(la), float(lo)
        return Pose(
            self.t_s if self.t_s is not None else 0.0,
            float(x[PX]),
            float(x[PY]),
            float(x[YAW]),
            float(math.hypot(x[VX], x[VY])),
            float(x[VX]),
            float(x[VY]),
            float(x[W]),
            self._kf.P[PX : PY + 1, PX : PY + 1].copy(),
            lat,
            lon,
        )

    @property
    def covariance(self) -> FloatArray:
        return np.asarray(self._kf.P.copy(), dtype=float)

    def health(self, now_s: float | None = None) -> Health:
        """Position health for the failsafe: healthy, degraded or failed, with the reason."""
        now = now_s if now_s is not None else (self.t_s or 0.0)
        sensors = {name: self._sensor_health(name, now) for name in SENSORS}
        if not self.position_initialized:
            return Health("failed", "no GPS position fix yet", sensors)
        sigma = _larger_sigma(self._kf.P[PX : PY + 1, PX : PY + 1])
        fix = self._last_fix
        if sigma > self.cfg.position_sigma_failed_m:
            return Health(
                "failed",
                f"position uncertainty {sigma:.1f} m exceeds "
                f"{self.cfg.position_sigma_failed_m:g} m",
                sensors,
            )
        if sensors["gps"].startswith("failed"):
            return Health("failed", f"GPS {sensors['gps']}", sensors)
        reasons = []
        if fix is not None and fix.quality == FixQuality.NONE:
            reasons.append("GPS reports no fix")
        elif fix is not None and fix.hdop is not None and fix.hdop > self.cfg.hdop_max:
            reasons.append(f"GPS HDOP {fix.hdop:.1f} above {self.cfg.hdop_max:g}")
        elif (
            fix is not None
            and fix.satellites is not None
            and fix.satellites < self.cfg.min_satellites
        ):
            reasons.append(
                f"GPS uses {fix.satellites} satellites, fewer than {self.cfg.min_satellites}"
            )
        if sensors["gps"] != "healthy":
            reasons.append(f"GPS {sensors['gps']}")
        if sigma > self.cfg.position_sigma_degraded_m:
            reasons.append(
                f"position uncertainty {sigma:.1f} m above {self.cfg.position_sigma_degraded_m:g} m"
            )
        if self.stats["gps"].accepted and self._fixes_since_init < SETTLE_FIXES:
            reasons.append(
                f"position settling ({self._fixes_since_init} of {SETTLE_FIXES} fixes fused)"
            )
        if reasons:
            return Health("degraded", "; ".join(reasons), sensors)
        return Health("healthy", f"position σ {sigma:.2f} m", sensors)

    def counts(self) -> dict[str, dict[str, int]]:
        out = {
            name: {
                "accepted": s.accepted,
                "rejected": s.rejected,
                "late": s.late,
                "skipped": s.skipped,
            }
            for name, s in self.stats.items()
        }
        out["gps"]["resets"] = self.gps_resets
        out["gps"]["inflations"] = self.gps_inflations
        return out

    def calibration_report(self) -> dict[str, float | str | int | None]:
        """What the filter learnt from the data: the heading offset (configured or
        calibrated), the GPS latency it compensates, and how far the process noise grew."""
        cal = self.calibration
        return {
            "heading_offset_deg": None
            if self.cfg.heading_offset_deg is None and (cal is None or cal.offset_rad is None)
            else round(math.degrees(self.heading_offset_rad), 2),
            "heading_offset_source": "config"
            if self.cfg.heading_offset_deg is not None
            else "calibrated from the GPS course"
            if cal is not None and cal.offset_rad is not None
            else "not learnt: free motion, the heading need not follow the course"
            if cal is None
            else "not learnt yet: no straight drive at speed with a heading",
            "heading_calibration_samples": None if cal is None else len(cal.samples),
            "gps_latency_s": self.cfg.gps_latency_s,
            "process_noise_scale_max": round(self.q_scale_max_seen, 2),
            "process_noise_scale_final": round(self.q_scale, 2),
            "gps_noise_scale_max": round(math.sqrt(self.r_scale_max_seen), 2),
            "gps_noise_scale_final": round(math.sqrt(self.r_scale), 2),
        }

    # ----------------------------------------------------------------------- internals

    def _advance(self, t: float, st: SensorStats) -> bool:
        """Predict to ``t``; False (and counted) when the measurement is too late to fuse."""
        if self.t_s is None:
            self.t_s = t
            return True
        if t >= self.t_s:
            self._late_run = 0
            self._predict(t - self.t_s)
            self.t_s = t
            return True
        if self.t_s - t <= self.cfg.max_delay_s:
            self._late_run = 0
            return True  # fused at the filter's time
        st.late += 1
        self._late_run += 1
        if self._late_run >= REBASE_AFTER:  # the clock jumped back: follow it
            self._predict(REBASE_GROWTH_S)
            self.t_s = t
            self._late_run = 0
        return False

    def _predict(self, dt: float) -> None:
        while dt > 0.0:
            step = min(dt, MAX_STEP_S)
            self._predict_step(step)
            dt -= step

    def _q_scale_max(self) -> float:
        """While wheel odometry measures the speed, a slow truck's GPS misfit is far more
        likely the GPS's own slowly varying error (multipath) than a motion the wheels did not
        see: the scale stops at :data:`Q_SCALE_MAX_ODOMETRY`."""
        last = self.stats["wheel"].last_t_s
        if last is not None and (self.t_s or 0.0) - last < 1.0:
            return Q_SCALE_MAX_ODOMETRY
        return Q_SCALE_MAX

    def _yaw_q_scale(self) -> float:
        """The GPS-driven scale applies to the yaw model only while no heading or gyro
        measures the yaw: where one does, a yaw misfit shows in its own innovations, and the
        GPS's point at the translation."""
        now = self.t_s or 0.0
        for name in ("heading", "gyro"):
            last = self.stats[name].last_t_s
            if last is not None and now - last < 1.0:
                return 1.0
        return self.q_scale

    def _sigma_accel(self, speed_mps: float) -> float:
        """σ of the unmodelled acceleration: the IMU's error when it drives the prediction,
        else a₀ + k·|v| (faster vehicles accelerate and turn harder)."""
        if self._kf.accel is not None:
            return self.cfg.imu_accel_noise_mps2
        return self.cfg.accel_noise_mps2 + self.cfg.accel_noise_per_mps * speed_mps

    def _world_accel(self) -> FloatArray:
        acc = self._kf.accel or (0.0, 0.0)
        yaw = float(self._kf.x[YAW, 0])
        c, s = math.cos(yaw), math.sin(yaw)
        return np.array([c * acc[0] - s * acc[1], s * acc[0] + c * acc[1]])

    def _predict_step(self, dt: float) -> None:
        kf, cfg = self._kf, self.cfg
        x = kf.x
        vx, vy, w = float(x[VX, 0]), float(x[VY, 0]), float(x[W, 0])
        if kf.accel is not None and (self.t_s or 0.0) - self._accel_t > ACCEL_HOLD_S:
            kf.accel = None  # the IMU went quiet: back to the motion model alone
        f = self._i.copy()
        f[PX, VX] = f[PY, VY] = f[YAW, W] = dt
        if kf.accel is not None:
            # v' = v + R(ψ) a dt, p' = p + v dt + ½ R(ψ) a dt²: ∂/∂ψ through R'(ψ) a.
            yaw = float(x[YAW, 0])
            c, s = math.cos(yaw), math.sin(yaw)
            dax = -s * kf.accel[0] - c * kf.accel[1]
            day = c * kf.accel[0] - s * kf.accel[1]
            f[VX, YAW], f[VY, YAW] = dax * dt, day * dt
            f[PX, YAW], f[PY, YAW] = 0.5 * dax * dt * dt, 0.5 * day * dt * dt
        elif kf.truck:
            c, s = math.cos(w * dt), math.sin(w * dt)
            vx1, vy1 = c * vx - s * vy, s * vx + c * vy
            f[VX, VX], f[VX, VY], f[VX, W] = c, -s, -dt * vy1
            f[VY, VX], f[VY, VY], f[VY, W] = s, c, dt * vx1
        scale = self.q_scale
        sigma_a2 = self._sigma_accel(math.hypot(vx, vy)) ** 2 * scale
        # Continuous white-noise acceleration: the same growth whatever the step size.
        d3, d2 = dt**3 / 3.0, dt**2 / 2.0
        q = np.zeros((N_STATE, N_STATE))
        for (p, v), spectral in (
            ((PX, VX), sigma_a2),
            ((PY, VY), sigma_a2),
            ((YAW, W), cfg.yaw_accel_noise_radps2**2 * self._yaw_q_scale()),
        ):
            q[p, p] = spectral * d3
            q[p, v] = q[v, p] = spectral * d2
            q[v, v] = spectral * dt
        q[BG, BG] = cfg.gyro_bias_walk_radps**2 * dt
        q[BH, BH] = math.radians(cfg.heading_bias_walk_deg) ** 2 * dt
        kf.F, kf.Q, kf.dt = f, q, dt
        kf.predict()

    def _update(
        self,
        sensor: str,
        z: FloatArray,
        hx: FloatArray,
        h: FloatArray,
        r: FloatArray,
        t: float,
        angle: bool = False,
    ) -> bool:
        kf, st = self._kf, self.stats[sensor]
        y = z - hx
        if angle:
            y = _wrap_array(y)
        s = h @ kf.P @ h.T + r
        if len(y) == 1:
            s_inv = None
            nis = float(y[0] * y[0] / s[0, 0])
        else:
            s_inv = _inv2(s) if len(y) == 2 else np.linalg.inv(s)
            nis = float(y @ s_inv @ y)
        gate = self._gates[len(z)]
        accept = nis <= gate
        if sensor == "gps" and self.cfg.adaptive_process_noise:
            self._adapt(y, s, nis, gate)
        st.nis.append((nis, len(z), accept))
        if len(st.nis) > self.cfg.nis_window:
            st.nis.popleft()
        if not accept:
            st.rejected += 1
            return False
        if self.filterpy_update:
            kf.update(
                z.reshape(-1, 1),
                lambda _x: h,
                lambda _x: hx.reshape(-1, 1),
                R=r,
                residual=_angle_residual if angle else np.subtract,
            )
        else:
            # The same Joseph-form update as filterpy's, reusing the S of the gate instead of
            # inverting it again with scipy (half the cost; equal results, see the tests).
            pht = kf.P @ h.T
            k = pht / s[0, 0] if s_inv is None else pht @ s_inv
            kf.x = kf.x + k @ y.reshape(-1, 1)
            i_kh = self._i - k @ h
            kf.P = i_kh @ kf.P @ i_kh.T + k @ r @ k.T
        kf.x[YAW, 0] = wrap_angle(float(kf.x[YAW, 0]))
        st.accepted += 1
        st.last_t_s = t
        return True

    def _adapt(self, y: FloatArray, s: FloatArray, nis: float, gate: float) -> None:
        """Noise from the GPS innovations (covariance matching on running means).

        Two statistics of the whitened innovation ỹ = L⁻¹y (S = L Lᵀ), each capped at the gate
        so one outlier moves them little: m, the mean of |ỹ|²/2 (1 when S is right), and ρ,
        the mean of ỹₖ·ỹₖ₋₁/2 (0 when the innovations are white). m above
        :data:`ADAPT_BOUND` says S is too small; which part is wrong, the innovations say:
        correlated ones (ρ > :data:`ADAPT_RHO_BOUND`, a run on one side: the model lags the
        vehicle) grow the process noise, white ones grow the GPS's R (a receiver noisier than
        its HDOP says). Each grows by m / bound per fix and shrinks back toward its configured
        value while m < 1.
        """
        # ỹ = L⁻¹y with S = L Lᵀ, L = [[a, 0], [b, c]] (2 × 2, in closed form: numpy's
        # general routines cost more than the whole update here).
        a = math.sqrt(s[0, 0])
        b = s[1, 0] / a
        c2 = s[1, 1] - b * b
        if c2 <= 0.0:
            return
        w0 = y[0] / a
        w = np.array([w0, (y[1] - b * w0) / math.sqrt(c2)])
        cap = math.sqrt(gate / max(nis, 1e-12)) if nis > gate else 1.0
        w = w * cap
        prev, self._white_prev = self._white_prev, w
        m = (1.0 - ADAPT_ALPHA) * self._nis_mean + ADAPT_ALPHA * float(w @ w) / len(w)
        self._nis_mean = m
        if prev is not None and len(prev) == len(w):
            rho = float(w @ prev) / len(w)
            self._rho_mean = (1.0 - ADAPT_ALPHA) * self._rho_mean + ADAPT_ALPHA * rho
        if m > ADAPT_BOUND:
            growth = min(m / ADAPT_BOUND, ADAPT_GROWTH_MAX)
            if self._rho_mean > ADAPT_RHO_BOUND:
                self.q_scale = min(self._q_scale_max(), self.q_scale * growth)
                self.q_scale_max_seen = max(self.q_scale_max_seen, self.q_scale)
            else:
                self.r_scale = min(R_SCALE_MAX, self.r_scale * growth)
                self.r_scale_max_seen = max(self.r_scale_max_seen, self.r_scale)
        elif m < 1.0:
            self.q_scale = max(1.0, self.q_scale * Q_SCALE_DECAY)
            self.r_scale = max(1.0, self.r_scale * Q_SCALE_DECAY)

    def _gps_covariance(self, fix: GpsFix) -> FloatArray:
        if fix.sigma_east_m is not None and fix.sigma_north_m is not None:
            return self.r_scale * np.diag(
                [max(fix.sigma_east_m, 0.01) ** 2, max(fix.sigma_north_m, 0.01) ** 2]
            )
        scale = UERE_SCALE.get(fix.quality, 1.0)
        hdop = fix.hdop if fix.hdop is not None and fix.hdop > 0 else 2.0
        sigma = hdop * self.cfg.gps_uere_m * scale
        return np.eye(2) * (self.r_scale * sigma**2)

    def _gps_velocity(self, fix: GpsFix) -> FloatArray | None:
        if fix.speed_mps is None or fix.course_deg is None:
            return None
        if fix.speed_mps < self.cfg.gps_velocity_min_speed_mps:
            self.stats["gps_velocity"].skipped += 1
            return None
        c = math.radians(fix.course_deg)
        return np.array([fix.speed_mps * math.sin(c), fix.speed_mps * math.cos(c)])

    def _sensor_health(self, name: str, now: float) -> str:
        st = self.stats[name]
        if st.last_t_s is None and not st.nis:
            return "unused"
        timeout = {"gps": self.cfg.gps_timeout_s, "heading": self.cfg.heading_timeout_s}.get(name)
        if timeout is not None and (st.last_t_s is None or now - st.last_t_s > timeout):
            age = "never" if st.last_t_s is None else f"{now - st.last_t_s:.1f} s ago"
            return f"stale (last fused {age})"
        window = list(st.nis)
        if len(window) >= 5:
            rejected = sum(1 for _n, _d, ok in window if not ok) / len(window)
            if rejected >= 0.5:
                return f"failed ({100 * rejected:.0f} % of the last {len(window)} rejected)"
            total = sum(n for n, _d, _ok in window)
            dof = sum(d for _n, d, _ok in window)
            limit = _chi2_bound(0.999, dof)
            if total > limit:
                return f"degraded (NIS {total:.0f} over {len(window)} updates, limit {limit:.0f})"
            if rejected >= 0.2:
                return f"degraded ({100 * rejected:.0f} % of the last {len(window)} rejected)"
        if name == "gps" and self.r_scale > R_SCALE_DEGRADED:
            return (
                f"degraded (noisier than it reports: its σ ×{math.sqrt(self.r_scale):.1f} "
                "from the innovations)"
            )
        return "healthy"
