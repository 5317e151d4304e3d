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

- GPS position: h = [px, py], H = [I₂ 0]; R from the fix's GST or covariance sigmas, else
  (HDOP · UERE(quality))² on each axis. Fixes without a position (quality NONE) are not fused.
- GPS velocity from speed s and course c (compass degrees) above a minimum speed:
  z = s·[sin c, cos c], h = [vx, vy].
- Heading: h = ψ + b_ψ, H = [0 0 0 0 1 0 0 1], residual wrapped to (−π, π]; compass
  headings get the declination and the configured mounting offset first.
- Gyro: h = ω + b_g, H = [0 0 0 0 0 1 1 0].
- Wheel speed (along the body's x axis, projected to the horizontal with the last pitch):
  h = cos ψ·vx + sin ψ·vy, ∂h/∂vx = cos ψ, ∂h/∂vy = sin ψ, ∂h/∂ψ = −sin ψ·vx + cos ψ·vy.
- Sideways speed 0 (truck only, with every wheel update): h = −sin ψ·vx + cos ψ·vy,
  ∂h/∂vx = −sin ψ, ∂h/∂vy = cos ψ, ∂h/∂ψ = −cos ψ·vx − sin ψ·vy.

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
from facadebot.messages import Attitude, FixQuality, GpsFix, ReferencePose, WheelSpeed, YawRate
from facadebot.world.local_frame import LocalFrame

FloatArray = npt.NDArray[np.float64]
PX, PY, VX, VY, YAW, W, BG, BH = range(8)
N_STATE = 8
MAX_STEP_S = 1.0
SETTLE_FIXES = 5
"""A position is not called healthy until this many GPS fixes were fused after (re)initialising."""
GPS_RESET_AFTER = 10
"""After this many GPS fixes in a row fail the gate, the position is reset to the GPS: the
filter, not every receiver at once, has diverged (a heading error, a long dead-reckoning)."""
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
SENSORS = ("gps", "gps_velocity", "heading", "gyro", "wheel", "lateral")


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (−π, π]."""
    return math.pi - (math.pi - a) % (2.0 * math.pi)


def _wrap_array(a: FloatArray) -> FloatArray:
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi), dtype=float)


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

    def predict_x(self, u: Any = 0) -> None:
        x, dt = self.x, self.dt
        vx, vy, w = float(x[VX, 0]), float(x[VY, 0]), float(x[W, 0])
        x[PX, 0] += vx * dt
        x[PY, 0] += vy * dt
        if self.truck:
            c, s = math.cos(w * dt), math.sin(w * dt)
            x[VX, 0], x[VY, 0] = c * vx - s * vy, s * vx + c * vy
        x[YAW, 0] = wrap_angle(float(x[YAW, 0]) + w * dt)  # b_g and b_ψ stay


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
        self._pitch = 0.0
        self._last_fix: GpsFix | None = None
        self._gates = {d: float(chi2.ppf(self.cfg.gate_probability, d)) for d in (1, 2)}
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
        if not self.position_initialized or self._gps_rejected_run >= GPS_RESET_AFTER:
            if self.position_initialized:
                self.gps_resets += 1
            self._kf.x[PX, 0], self._kf.x[PY, 0] = z
            self._kf.P[PX : PY + 1, :] = 0.0
            self._kf.P[:, PX : PY + 1] = 0.0
            self._kf.P[PX : PY + 1, PX : PY + 1] = r
            self.position_initialized = True
            self._gps_rejected_run = 0
            self._fixes_since_init = 0
            st.accepted += 1
            st.last_t_s = t
            fused = True
        else:
            h = np.zeros((2, N_STATE))
            h[0, PX] = h[1, PY] = 1.0
            fused = self._update("gps", z, h @ self._kf.x[:, 0], h, r, t)
            self._gps_rejected_run = 0 if fused else self._gps_rejected_run + 1
            self._fixes_since_init += int(fused)
        vel = self._gps_velocity(fix)
        if vel is not None:
            hv = np.zeros((2, N_STATE))
            hv[0, VX] = hv[1, VY] = 1.0
            sigma = self.cfg.gps_speed_sigma_mps
            fused |= self._update(
                "gps_velocity", vel, hv @ self._kf.x[:, 0], hv, np.eye(2) * sigma**2, t
            )
        return fused

    def update_attitude(self, att: Attitude) -> bool:
        st = self.stats["heading"]
        t = att.t_ns * 1e-9
        if not self._advance(t, st):
            return False
        self._pitch = att.pitch_rad
        yaw = att.yaw_rad + math.radians(self.cfg.heading_offset_deg)
        if att.source == "compass":
            yaw -= math.radians(self.cfg.declination_deg)  # ENU yaw turns the other way
        yaw = wrap_angle(yaw)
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
            x = self._kf.x[:, 0]
            c, s = math.cos(x[YAW]), math.sin(x[YAW])
            hl = np.zeros((1, N_STATE))
            hl[0, VX], hl[0, VY], hl[0, YAW] = -s, c, -c * x[VX] - s * x[VY]
            fused |= self._update(
                "lateral",
                np.array([0.0]),
                np.array([-s * x[VX] + c * x[VY]]),
                hl,
                np.array([[self.cfg.lateral_sigma_mps**2]]),
                t,
            )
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
        return out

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

    def _predict_step(self, dt: float) -> None:
        kf, cfg = self._kf, self.cfg
        x = kf.x
        vx, vy, w = float(x[VX, 0]), float(x[VY, 0]), float(x[W, 0])
        f = self._i.copy()
        f[PX, VX] = f[PY, VY] = f[YAW, W] = dt
        if kf.truck:
            c, s = math.cos(w * dt), math.sin(w * dt)
            vx1, vy1 = c * vx - s * vy, s * vx + c * vy
            f[VX, VX], f[VX, VY], f[VX, W] = c, -s, -dt * vy1
            f[VY, VX], f[VY, VY], f[VY, W] = s, c, dt * vx1
        sigma_a = cfg.accel_noise_mps2 + cfg.accel_noise_per_mps * math.hypot(vx, vy)
        # Continuous white-noise acceleration: the same growth whatever the step size.
        d3, d2 = dt**3 / 3.0, dt**2 / 2.0
        q = np.zeros((N_STATE, N_STATE))
        for (p, v), spectral in (
            ((PX, VX), sigma_a**2),
            ((PY, VY), sigma_a**2),
            ((YAW, W), cfg.yaw_accel_noise_radps2**2),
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
        nis = float(y[0] * y[0] / s[0, 0]) if len(y) == 1 else float(y @ np.linalg.solve(s, y))
        accept = nis <= self._gates[len(z)]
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
            k = pht / s[0, 0] if len(y) == 1 else pht @ np.linalg.inv(s)
            kf.x = kf.x + k @ y.reshape(-1, 1)
            i_kh = self._i - k @ h
            kf.P = i_kh @ kf.P @ i_kh.T + k @ r @ k.T
        kf.x[YAW, 0] = wrap_angle(float(kf.x[YAW, 0]))
        st.accepted += 1
        st.last_t_s = t
        return True

    def _gps_covariance(self, fix: GpsFix) -> FloatArray:
        if fix.sigma_east_m is not None and fix.sigma_north_m is not None:
            return np.diag([max(fix.sigma_east_m, 0.01) ** 2, max(fix.sigma_north_m, 0.01) ** 2])
        scale = UERE_SCALE.get(fix.quality, 1.0)
        hdop = fix.hdop if fix.hdop is not None and fix.hdop > 0 else 2.0
        sigma = hdop * self.cfg.gps_uere_m * scale
        return np.eye(2) * sigma**2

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
        return "healthy"
