"""The pose EKF on real logs (FACADEBOT_DATA/logs): robot_localization's regression, a real
ArduCopter flight, and faults injected into the real data."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from facadebot.config import EkfSection, load_config
from facadebot.estimation.log_readers import LogData, read_log
from facadebot.estimation.replay import (
    ReplayResult,
    compare_to_reference,
    heading_offset_deg,
    replay,
)
from facadebot.messages import Attitude, FixQuality, GpsFix, YawRate

from .conftest import require_data

REPO = Path(__file__).resolve().parents[1]
RL_FINAL = (-40.0454, -76.9988)
RL_TOLERANCE_M = 1.0452
IMU_MOUNT = (-90.0, 0.0, 90.0)  # SOURCES.md: tf base_link→imu_link ypr −π/2 0 π/2


@pytest.fixture(scope="module")
def bag1() -> LogData:
    return read_log(
        require_data("logs", "ekf", "robot_localization_test1.bag"), imu_mount_ypr_deg=IMU_MOUNT
    )


@pytest.fixture(scope="module")
def log171() -> LogData:
    return read_log(require_data("logs", "ekf", "dronekit_la_log171.bin"))


@pytest.fixture(scope="module")
def bag1_gps_config(bag1: LogData) -> EkfSection:
    """bag 1's IMU yaw is not referenced to north (robot_localization's own notes call the IMU
    "slightly broken"): its offset is calibrated from the GPS course, and the filter's heading
    bias state is given room for an uncalibrated sensor (20°, drifting 1°/√s)."""
    offset = heading_offset_deg(bag1)
    assert offset is not None
    return EkfSection(
        heading_offset_deg=round(offset, 1), heading_bias_sigma_deg=20.0, heading_bias_walk_deg=1.0
    )


@pytest.fixture(scope="module")
def bag1_with_gps(bag1: LogData, bag1_gps_config: EkfSection) -> ReplayResult:
    return replay(bag1, bag1_gps_config)


def final_xy(result: ReplayResult) -> np.ndarray:
    return np.asarray(result.track[-1, 1:3], dtype=float)


@pytest.mark.parametrize("sensors", [{"heading", "wheel"}, {"heading", "wheel", "gyro"}])
def test_robot_localization_bag1_regression(bag1: LogData, sensors: set[str]) -> None:
    result = replay(bag1, EkfSection(), sensors=sensors)
    error = math.dist(final_xy(result), RL_FINAL)
    assert error < RL_TOLERANCE_M
    assert result.counts["wheel"]["accepted"] == 3952


def test_bag1_with_gps_follows_the_fixes(
    bag1: LogData, bag1_with_gps: ReplayResult, bag1_gps_config: EkfSection
) -> None:
    assert 90.0 < bag1_gps_config.heading_offset_deg < 140.0  # the broken IMU's reference
    gps = bag1_with_gps.gps
    tr = bag1_with_gps.track
    ex = np.interp(gps[:, 0], tr[:, 0], tr[:, 1])
    ey = np.interp(gps[:, 0], tr[:, 0], tr[:, 2])
    dist = np.hypot(ex - gps[:, 1], ey - gps[:, 2])
    assert np.median(dist) < 3.0  # GPS σ here is 0.8–1.7 m; the track also trusts wheels and IMU
    assert np.percentile(dist, 95) < 6.0
    assert bag1_with_gps.counts["gps"]["resets"] <= 2  # while the heading bias converges
    assert bag1_with_gps.counts["gps"]["accepted"] > 900


def test_log171_track_against_ardupilot_ekf1(log171: LogData) -> None:
    config = load_config(REPO / "config" / "tools-copter.toml")
    result = replay(log171, config.ekf)  # type: ignore[attr-defined]
    first_good = next(
        m.t_ns * 1e-9
        for m in log171.messages
        if isinstance(m, GpsFix) and m.quality >= FixQuality.AUTONOMOUS
    )
    crash = 239.0  # attitude diverges from 239.8 s (the log's analyser); the flight ends inverted
    score = compare_to_reference(result, first_good, crash)
    assert score["rmse_m"] <= 1.5
    assert abs(score["offset_x_m"]) < 2.0
    assert abs(score["offset_y_m"]) < 2.0


def test_log171_position_never_healthy_while_the_fix_is_bad(log171: LogData) -> None:
    config = load_config(REPO / "config" / "tools-copter.toml")
    result = replay(log171, config.ekf, sample_dt_s=0.0)  # type: ignore[attr-defined]
    status_at = []
    current = None
    changes = iter(result.health_changes)
    nxt = next(changes, None)
    for t in result.track[:, 0]:
        while nxt is not None and nxt["t_s"] <= t:
            current, nxt = nxt["status"], next(changes, None)
        status_at.append((t, current))
    bad_span = [s for t, s in status_at if 13.9 <= t <= 45.2]
    assert bad_span
    assert "healthy" not in bad_span
    assert any(s == "healthy" for t, s in status_at if t > 50.0)


# --------------------------------------------------------------------------- faults


def with_messages(log: LogData, messages: list) -> LogData:
    return replace(log, messages=sorted(messages, key=lambda m: m.t_ns))


def test_fault_gps_dropout_30_s(
    bag1: LogData, bag1_gps_config: EkfSection, bag1_with_gps: ReplayResult
) -> None:
    t0 = bag1.messages[0].t_ns * 1e-9
    lo, hi = t0 + 150.0, t0 + 180.0
    faulty = with_messages(
        bag1, [m for m in bag1.messages if not (isinstance(m, GpsFix) and lo <= m.t_ns * 1e-9 < hi)]
    )
    result = replay(faulty, bag1_gps_config)
    tr, clean = result.track, bag1_with_gps.track
    sigma = np.sqrt(np.maximum(tr[:, 5], tr[:, 7]))
    i_start, i_end = np.searchsorted(tr[:, 0], lo), np.searchsorted(tr[:, 0], hi) - 1
    assert sigma[i_end] > 2 * sigma[i_start]  # the covariance grows while GPS is gone
    cx = np.interp(tr[:, 0], clean[:, 0], clean[:, 1])
    cy = np.interp(tr[:, 0], clean[:, 0], clean[:, 2])
    drift = np.hypot(tr[:, 1] - cx, tr[:, 2] - cy)
    travelled = float(np.hypot(*np.diff(tr[i_start:i_end, 1:3], axis=0).T).sum())
    # Dead reckoning on wheels and this drifting IMU: within 15 % of the distance driven (+1 m)
    # of the run that had GPS throughout, and inside the filter's own 3σ.
    assert drift[i_start:i_end].max() < 0.15 * travelled + 1.0
    assert drift[i_end] < 3.0 * sigma[i_end]
    after = (tr[:, 0] > hi + 10.0) & (tr[:, 0] < hi + 60.0)
    assert drift[after].max() < 1.0  # and within 10 s of the GPS's return it has recovered
    assert any("GPS stale" in c["reason"] for c in result.health_changes)


def test_fault_gps_jump_20_m_is_gated(
    bag1: LogData, bag1_gps_config: EkfSection, bag1_with_gps: ReplayResult
) -> None:
    fixes = [m for m in bag1.messages if isinstance(m, GpsFix)]
    target = fixes[len(fixes) // 2]
    jumped = replace(target, lat_deg=target.lat_deg + 20.0 / 111_132.0)  # 20 m north
    result = replay(
        with_messages(bag1, [jumped if m is target else m for m in bag1.messages]), bag1_gps_config
    )
    assert result.counts["gps"]["rejected"] == bag1_with_gps.counts["gps"]["rejected"] + 1
    assert math.dist(final_xy(result), final_xy(bag1_with_gps)) < 0.3


def test_fault_compass_spike_is_gated(
    bag1: LogData, bag1_gps_config: EkfSection, bag1_with_gps: ReplayResult
) -> None:
    atts = [m for m in bag1.messages if isinstance(m, Attitude)]
    target = atts[len(atts) // 2]
    spiked = replace(target, yaw_rad=target.yaw_rad + math.radians(90.0))
    result = replay(
        with_messages(bag1, [spiked if m is target else m for m in bag1.messages]), bag1_gps_config
    )
    assert result.counts["heading"]["rejected"] >= bag1_with_gps.counts["heading"]["rejected"] + 1
    assert math.dist(final_xy(result), final_xy(bag1_with_gps)) < 0.3


def test_fault_gyro_stops(
    bag1: LogData, bag1_gps_config: EkfSection, bag1_with_gps: ReplayResult
) -> None:
    cut = bag1.messages[0].t_ns + 100 * 1_000_000_000
    result = replay(
        with_messages(
            bag1, [m for m in bag1.messages if not (isinstance(m, YawRate) and m.t_ns > cut)]
        ),
        bag1_gps_config,
    )
    assert result.counts["gyro"]["accepted"] < bag1_with_gps.counts["gyro"]["accepted"] / 2
    assert math.dist(final_xy(result), final_xy(bag1_with_gps)) < 1.0


def test_fault_jittered_timestamps(
    bag1: LogData, bag1_gps_config: EkfSection, bag1_with_gps: ReplayResult
) -> None:
    rng = np.random.default_rng(7)
    jittered = [
        replace(m, t_ns=m.t_ns + int(rng.uniform(-15e6, 15e6)))
        if isinstance(m, Attitude | YawRate)
        else m
        for m in bag1.messages
    ]
    # Delivered in the original order: some arrive up to 30 ms "late" for the filter.
    result = replay(replace(bag1, messages=jittered), bag1_gps_config)
    assert math.dist(final_xy(result), final_xy(bag1_with_gps)) < 0.5
    assert sum(c["late"] for c in result.counts.values()) == 0  # within max_delay_s: all fused


def test_bag1_heading_offset_learnt_while_driving(bag1: LogData) -> None:
    """No offset given: the filter learns the IMU's (drifting) yaw reference from the GPS
    over the first metres and then follows the fixes as with the hand-set 114.7°."""
    result = replay(bag1, EkfSection(heading_bias_sigma_deg=20.0, heading_bias_walk_deg=1.0))
    assert result.calibration["heading_offset_source"] == "calibrated from the GPS course"
    learnt = result.calibration["heading_offset_deg"]
    assert learnt is not None
    assert 105.0 < learnt < 140.0  # the IMU reads ~129° early on, ~100° late (it drifts)
    gps, tr = result.gps, result.track
    ex = np.interp(gps[:, 0], tr[:, 0], tr[:, 1])
    ey = np.interp(gps[:, 0], tr[:, 0], tr[:, 2])
    dist = np.hypot(ex - gps[:, 1], ey - gps[:, 2])
    assert np.median(dist) < 3.0
    assert np.percentile(dist, 95) < 6.0
    assert result.counts["gps"]["resets"] == 0


def test_log171_imu_accelerations_are_read_in_the_body_frame(log171: LogData) -> None:
    """The DataFlash IMU's AccX/Y/Z (FRD, specific force) come out FLU: a hovering copter's
    up axis reads about +1 g, its forward and left about 0."""
    from facadebot.messages import Acceleration

    accels = log171.of_type(Acceleration)
    assert len(accels) > 1000
    assert np.median([a.up_mps2 for a in accels]) == pytest.approx(9.8, abs=1.0)
    assert abs(np.median([a.forward_mps2 for a in accels])) < 1.0
    assert abs(np.median([a.left_mps2 for a in accels])) < 1.0
