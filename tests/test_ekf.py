"""The pose EKF on synthetic data: Jacobians, updates, gating, time rules, health."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from facadebot.config import EkfSection
from facadebot.estimation.ekf import (
    BG,
    BH,
    N_STATE,
    PX,
    PY,
    VX,
    VY,
    YAW,
    PoseEkf,
    W,
    _Ekf,
    wrap_angle,
)
from facadebot.messages import Attitude, FixQuality, GpsFix, WheelSpeed, YawRate
from facadebot.world.local_frame import LocalFrame

FRAME = LocalFrame(47.0, 8.0)
S = 1_000_000_000


def fix_at(
    t_s: float,
    x: float,
    y: float,
    hdop: float = 1.0,
    quality: FixQuality = FixQuality.AUTONOMOUS,
    **kw: float,
) -> GpsFix:
    lon, lat = FRAME.to_wgs84(x, y)
    return GpsFix(int(t_s * S), float(lat), float(lon), quality, hdop=hdop, satellites=10, **kw)


def drive(
    ekf: PoseEkf,
    seconds: float,
    speed: float = 1.0,
    yaw: float = 0.3,
    gps_every: int = 10,
    skip: tuple[float, float] | None = None,
    rng: np.random.Generator | None = None,
    t0: float = 0.0,
) -> None:
    """A truck driving straight at ``yaw``: wheel and heading at 50 Hz, GPS at 5 Hz."""
    rng = rng or np.random.default_rng(0)
    for k in range(int(seconds * 50)):
        t = t0 + k / 50.0
        x, y = speed * t * math.cos(yaw), speed * t * math.sin(yaw)
        ekf.process(WheelSpeed(int(t * S), speed + rng.normal(0, 0.02)))
        ekf.process(Attitude(int(t * S), yaw + rng.normal(0, 0.01)))
        ekf.process(YawRate(int(t * S), rng.normal(0, 0.005)))
        if k % gps_every == 0 and not (skip and skip[0] <= t < skip[1]):
            ekf.process(fix_at(t, x + rng.normal(0, 0.8), y + rng.normal(0, 0.8), hdop=0.6))


def numeric_motion_jacobian(
    x0: np.ndarray, dt: float, accel: tuple[float, float] | None = None
) -> np.ndarray:
    """∂f/∂x of the nonlinear prediction (truck), by central differences: the reference the
    analytic Jacobian is checked against."""
    kf = _Ekf()
    kf.truck = True
    kf.accel = accel

    def f(x: np.ndarray) -> np.ndarray:
        kf.x, kf.dt = x.copy(), dt
        kf.predict_x()
        return kf.x[:, 0].copy()

    num = np.zeros((N_STATE, N_STATE))
    for j in range(N_STATE):
        e = np.zeros((N_STATE, 1))
        e[j] = 1e-6
        num[:, j] = (f(x0 + e) - f(x0 - e)) / 2e-6
    return num


def test_motion_jacobian_matches_finite_differences() -> None:
    dt = 0.1
    x0 = np.array([[1.0], [2.0], [0.7], [-0.4], [0.3], [0.25], [0.01], [0.02]])
    num = numeric_motion_jacobian(x0, dt)
    ekf = PoseEkf(EkfSection(motion="truck"))
    ekf._kf.x = x0.copy()
    ekf._predict_step(dt)
    np.testing.assert_allclose(ekf._kf.F, num, atol=1e-6)


@pytest.mark.parametrize("motion", ["truck", "free"])
def test_joseph_update_equals_filterpy(motion: str) -> None:
    cfg = EkfSection(motion=motion)
    a, b = PoseEkf(cfg, FRAME), PoseEkf(cfg, FRAME, filterpy_update=True)
    for ekf in (a, b):
        drive(ekf, 4.0)
    np.testing.assert_allclose(a._kf.x, b._kf.x, atol=1e-9)
    np.testing.assert_allclose(a.covariance, b.covariance, atol=1e-9)


def test_straight_drive_tracks_the_truth() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    drive(ekf, 20.0)
    p = ekf.pose()
    assert math.hypot(p.x_m - 19.98 * math.cos(0.3), p.y_m - 19.98 * math.sin(0.3)) < 1.0
    assert p.speed_mps == pytest.approx(1.0, abs=0.05)
    assert p.yaw_rad == pytest.approx(0.3, abs=0.02)
    assert ekf.health().status == "healthy"
    assert p.position_sigma_m < 1.0


def test_gps_dropout_grows_covariance_and_recovers() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    drive(ekf, 10.0)
    sigmas = [ekf.pose().position_sigma_m]
    for k in range(3):  # no GPS at all for 30 s: dead reckoning on wheel speed and heading
        drive(ekf, 10.0, t0=10.0 + 10 * k, gps_every=10**9)
        sigmas.append(ekf.pose().position_sigma_m)
    assert all(b > a for a, b in itertools.pairwise(sigmas))
    p = ekf.pose()
    truth = 39.98 * np.array([math.cos(0.3), math.sin(0.3)])
    assert math.hypot(p.x_m - truth[0], p.y_m - truth[1]) < 1.0
    health = ekf.health(p.t_s)
    assert health.status == "degraded"
    assert "GPS stale" in health.reason
    drive(ekf, 5.0, t0=40.0)
    assert ekf.pose().position_sigma_m < sigmas[1]
    assert ekf.health().status == "healthy"


def test_a_gps_jump_is_gated_out() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    drive(ekf, 10.0)
    p = ekf.pose()
    assert not ekf.process(fix_at(10.0, p.x_m + 20.0, p.y_m, hdop=0.6))
    assert ekf.stats["gps"].rejected == 1
    assert ekf.pose().x_m == pytest.approx(p.x_m, abs=0.1)


def test_persistent_rejection_resets_to_gps() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    drive(ekf, 5.0)
    for k in range(12):  # the truck was carried 50 m away: every fix disagrees
        ekf.process(fix_at(5.0 + 0.2 * k, 100.0, 50.0, hdop=0.6))
    assert ekf.gps_resets == 1
    assert ekf.pose().x_m == pytest.approx(100.0, abs=2.0)


def test_heading_residual_wraps_at_pi() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    ekf.process(Attitude(0, math.pi - 0.01))
    assert ekf.process(Attitude(int(0.02 * S), -math.pi + 0.01))  # 0.02 rad away, not 2π
    assert abs(wrap_angle(ekf.pose().yaw_rad - math.pi)) < 0.02


def test_compass_declination_and_offset() -> None:
    cfg = EkfSection(declination_deg=10.0, heading_offset_deg=5.0)
    ekf = PoseEkf(cfg, FRAME)
    ekf.process(Attitude(0, math.radians(30.0), source="compass"))
    assert math.degrees(ekf.pose().yaw_rad) == pytest.approx(30.0 + 5.0 - 10.0)


def test_late_and_out_of_order_measurements() -> None:
    ekf = PoseEkf(EkfSection(max_delay_s=0.25), FRAME)
    drive(ekf, 2.0)
    t = ekf.t_s
    assert t is not None
    assert ekf.process(WheelSpeed(int((t - 0.1) * S), 1.0))  # a little late: fused now
    assert ekf.t_s == t
    assert not ekf.process(WheelSpeed(int((t - 1.0) * S), 1.0))  # too late: dropped
    assert ekf.stats["wheel"].late == 1


def test_clock_jumping_back_is_followed() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    drive(ekf, 5.0)
    for k in range(25):  # the source restarted its clock at 0
        ekf.process(WheelSpeed(int(k * 0.02 * S), 1.0))
    assert ekf.t_s is not None
    assert ekf.t_s < 1.0
    assert ekf.stats["wheel"].late == 20


def test_health_states() -> None:
    ekf = PoseEkf(EkfSection(), FRAME)
    assert ekf.health().status == "failed"
    assert "no GPS position" in ekf.health().reason
    ekf.process(GpsFix(0, math.nan, math.nan, FixQuality.NONE))
    assert ekf.health().status == "failed"
    ekf.process(fix_at(0.0, 0.0, 0.0))
    assert ekf.health().status == "degraded"
    assert "settling" in ekf.health().reason
    drive(ekf, 5.0, yaw=0.0)
    assert ekf.health().status == "healthy"
    ekf.process(fix_at(5.0, 5.0, 0.0, hdop=9.0))
    assert ekf.health().status == "degraded"
    assert "HDOP 9.0" in ekf.health().reason


def test_inconsistent_gps_noise_degrades_health() -> None:
    """GPS far noisier than its HDOP claims: the NIS window test flags it."""
    ekf = PoseEkf(EkfSection(), FRAME)
    rng = np.random.default_rng(1)
    for k in range(300):
        t = k / 5.0
        ekf.process(WheelSpeed(int(t * S), 0.0))
        ekf.process(Attitude(int(t * S), 0.0))
        ekf.process(fix_at(t, rng.normal(0, 1.2), rng.normal(0, 1.2), hdop=0.4))
    assert ekf.health().sensors["gps"].startswith(("degraded", "failed"))


def test_state_layout() -> None:
    assert tuple(range(8)) == (PX, PY, VX, VY, YAW, W, BG, BH)
