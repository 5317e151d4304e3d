"""The pose EKF on simulated drives with truth (:mod:`facadebot.sim.telemetry_logs`): MAVLink
tlogs and NMEA streams at 0.1–40 m/s, a motion model that does not fit, GPS latency, an
unknown heading mounting, repeated fixes, and the comparison with the autopilot."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from facadebot.config import EkfSection
from facadebot.estimation.ekf import PoseEkf
from facadebot.estimation.log_readers import LogData, read_log
from facadebot.estimation.replay import (
    ReplayResult,
    comparison,
    estimate_gps_latency,
    replay,
    set_truth,
    tuned_config,
)
from facadebot.messages import Acceleration, GpsFix, ReferencePose
from facadebot.sim.telemetry_logs import DriveParams, SimulatedDrive, simulate_drive

FAST_MPS = 15.0


def run(
    tmp_path: Path, params: DriveParams, suffix: str, config: EkfSection | None = None, **kw: object
) -> tuple[SimulatedDrive, LogData, ReplayResult, dict]:
    """Simulate, write, read back and replay as ``facadebot ekf replay`` does."""
    drive = simulate_drive(params)
    log = read_log(drive.write(tmp_path / f"drive{suffix}"))
    tuned, _found = tuned_config(log, config or EkfSection())
    result = replay(log, tuned, **kw)  # type: ignore[arg-type]
    if result.truth is None:
        set_truth(result, drive.truth_lonlat())
    return drive, log, result, comparison(result, log)


@pytest.mark.parametrize("suffix", [".tlog", ".nmea"])
@pytest.mark.parametrize("speed", [1.0, 5.0, 15.0, 30.0])
def test_never_worse_than_its_gps(tmp_path: Path, speed: float, suffix: str) -> None:
    _drive, _log, result, comp = run(tmp_path, DriveParams(speed_mps=speed), suffix)
    ratio = comp["ekf_over_gps"]
    assert ratio <= (0.8 if speed >= FAST_MPS else 1.0)
    assert result.counts["gps"]["resets"] == 0
    gps = result.counts["gps"]
    assert gps["rejected"] <= 0.02 * (gps["accepted"] + gps["rejected"])
    if suffix == ".tlog":  # the truth and the autopilot's estimate come from the log itself
        assert comp["truth"] == "SIMSTATE"
        assert comp["autopilot"] == "autopilot GLOBAL_POSITION_INT"
        assert "ekf_over_autopilot" in comp
        assert comp["between"]["ekf_vs_autopilot"]["samples"] > 100


@pytest.mark.parametrize("speed", [0.1, 40.0])
def test_the_speed_range_ends(tmp_path: Path, speed: float) -> None:
    _drive, _log, _result, comp = run(tmp_path, DriveParams(speed_mps=speed), ".tlog")
    assert comp["ekf_over_gps"] <= (0.8 if speed >= FAST_MPS else 1.0)


def test_a_model_that_does_not_fit_grows_its_noise_instead_of_gating_out_gps(
    tmp_path: Path,
) -> None:
    """The issue's failure: a confident model (σ_a 0.05 m/s², a slow robot's tuning) on a
    30 m/s vehicle. Without adaptation it gates GPS out; with it, it stays with the GPS."""
    drive = simulate_drive(DriveParams(speed_mps=30.0, gps_latency_s=0.0))
    log = read_log(drive.write(tmp_path / "fast.tlog"))
    tight = {"accel_noise_mps2": 0.05, "accel_noise_per_mps": 0.0, "yaw_accel_noise_radps2": 0.05}
    on = replay(log, EkfSection(**tight), sensors={"gps"})
    off = replay(log, EkfSection(**tight, adaptive_process_noise=False), sensors={"gps"})
    comp_on, comp_off = comparison(on, log), comparison(off, log)
    assert comp_on["ekf_over_gps"] <= 1.0
    assert comp_off["ekf_over_gps"] > comp_on["ekf_over_gps"] * 1.3
    assert on.calibration["process_noise_scale_max"] > 10.0  # it noticed
    gps = on.counts["gps"]
    assert gps["rejected"] < 0.05 * (gps["accepted"] + gps["rejected"])
    assert gps["resets"] == 0
    assert off.counts["gps"]["rejected"] > 3 * gps["rejected"]


def test_gps_latency_is_estimated_and_compensated(tmp_path: Path) -> None:
    drive = simulate_drive(DriveParams(speed_mps=15.0, gps_latency_s=0.35))
    log = read_log(drive.write(tmp_path / "late.tlog"))
    est = estimate_gps_latency(log)
    assert est is not None
    assert est.latency_s == pytest.approx(0.35, abs=0.03)
    assert est.residual_deg < est.residual_at_zero_deg
    tuned, found = tuned_config(log, EkfSection())
    assert found["gps_latency_s"] == est.latency_s
    assert "estimated" in found["gps_latency_source"]
    with_latency = comparison(replay(log, tuned), log)["vs_truth"]["ekf"]["rmse_m"]
    without = comparison(replay(log, EkfSection(gps_latency_s=0.0)), log)["vs_truth"]["ekf"]
    assert with_latency < 0.7 * without["rmse_m"]


def test_an_nmea_stream_has_no_latency_to_estimate(tmp_path: Path) -> None:
    drive = simulate_drive(DriveParams(speed_mps=15.0))
    log = read_log(drive.write(tmp_path / "drive.nmea"))
    assert estimate_gps_latency(log) is None
    config, found = tuned_config(log, EkfSection())
    assert config.gps_latency_s is None
    assert "not observable" in found["gps_latency_source"]


def test_heading_offset_is_calibrated_from_the_first_metres(tmp_path: Path) -> None:
    """The attitude reads 40° left of the truth (a mis-mounted sensor); nothing configured."""
    params = DriveParams(speed_mps=5.0, heading_offset_deg=40.0)
    _drive, _log, result, comp = run(tmp_path, params, ".tlog")
    assert result.calibration["heading_offset_source"] == "calibrated from the GPS course"
    assert result.calibration["heading_offset_deg"] == pytest.approx(-40.0, abs=3.0)
    assert comp["ekf_over_gps"] <= 1.0
    configured = run(tmp_path, params, ".tlog", EkfSection(heading_offset_deg=-40.0))[2]
    assert configured.calibration["heading_offset_source"] == "config"


def test_the_heading_offset_is_not_learnt_for_free_motion() -> None:
    ekf = PoseEkf(EkfSection(motion="free"))
    assert ekf.calibration is None
    assert "free motion" in str(ekf.calibration_report()["heading_offset_source"])


def test_a_genuine_jump_resets_and_a_moderate_misfit_inflates() -> None:
    from .test_ekf import FRAME, drive, fix_at

    jump, misfit = PoseEkf(EkfSection(), FRAME), PoseEkf(EkfSection(), FRAME)
    for ekf in (jump, misfit):
        drive(ekf, 5.0)
    p = misfit.pose()
    for k in range(6):  # 15 m off, and staying there: the filter is wrong, not the GPS
        misfit.process(fix_at(5.0 + 0.2 * k, p.x_m + 15.0, p.y_m, hdop=0.6))
        jump.process(fix_at(5.0 + 0.2 * k, 300.0, 50.0, hdop=0.6))
    assert misfit.gps_resets == 0
    assert misfit.gps_inflations == 1
    assert misfit.pose().x_m == pytest.approx(p.x_m + 15.0, abs=2.0)
    assert jump.gps_resets == 1
    assert jump.gps_inflations == 0
    assert jump.counts()["gps"]["resets"] == 1


def test_imu_accelerations_are_read_and_drive_the_prediction(tmp_path: Path) -> None:
    drive = simulate_drive(DriveParams(speed_mps=15.0, duration_s=40.0))
    log = read_log(drive.write(tmp_path / "imu.tlog"))
    accels = log.of_type(Acceleration)
    assert len(accels) == 40 * drive.params.imu_rate_hz
    assert np.median([a.up_mps2 for a in accels]) == pytest.approx(9.81, abs=0.05)  # FRD → FLU
    starting = [a.forward_mps2 for a in accels if a.t_ns * 1e-9 - accels[0].t_ns * 1e-9 < 3.0]
    assert np.mean(starting) == pytest.approx(drive.params.accel_mps2, abs=0.1)
    with_imu = comparison(replay(log, EkfSection(gps_latency_s=0.2)), log)
    without = comparison(
        replay(log, EkfSection(gps_latency_s=0.2), sensors={"gps", "heading", "gyro"}), log
    )
    assert with_imu["vs_truth"]["ekf"]["rmse_m"] < without["vs_truth"]["ekf"]["rmse_m"]


def test_acceleration_jacobian_matches_finite_differences() -> None:
    from .test_ekf import numeric_motion_jacobian

    dt = 0.05
    x0 = np.array([[1.0], [2.0], [7.0], [-3.0], [0.6], [0.2], [0.01], [0.02]])
    num = numeric_motion_jacobian(x0, dt, accel=(1.5, -0.7))
    ekf = PoseEkf(EkfSection())
    ekf._kf.x = x0.copy()
    ekf._kf.accel = (1.5, -0.7)
    ekf._accel_t = 0.0
    ekf.t_s = 0.0
    ekf._predict_step(dt)
    np.testing.assert_allclose(ekf._kf.F, num, atol=1e-6)


def test_repeated_gps_messages_are_left_out(tmp_path: Path) -> None:
    """An autopilot streaming GPS_RAW_INT at 10 Hz from a 5 Hz receiver repeats each fix."""
    drive = simulate_drive(DriveParams(speed_mps=5.0, duration_s=30.0, gps_stream_hz=10.0))
    log = read_log(drive.write(tmp_path / "stream.tlog"))
    fixes = log.of_type(GpsFix)
    assert len(fixes) == len(drive.gps)
    assert log.repeated_fixes >= len(drive.gps) - 2
    assert len({(f.lat_deg, f.lon_deg) for f in fixes}) == len(fixes)


def test_truth_and_autopilot_are_told_apart(tmp_path: Path) -> None:
    drive = simulate_drive(DriveParams(speed_mps=5.0, duration_s=20.0))
    log = read_log(drive.write(tmp_path / "d.tlog"))
    refs = log.of_type(ReferencePose)
    assert {r.truth for r in refs} == {True, False}
    assert log.reference_name == "autopilot GLOBAL_POSITION_INT"
    result = replay(log, EkfSection())
    assert result.truth is not None
    assert result.reference is not None
    assert result.frame is not None
    # The truth read from SIMSTATE is the simulator's own, to the centimetre.
    x, y = result.frame.from_wgs84(*drive.frame.to_wgs84(drive.truth[:, 1], drive.truth[:, 2]))
    tx = np.interp(result.truth[:, 0], drive.truth_lonlat()[:, 0], x)
    ty = np.interp(result.truth[:, 0], drive.truth_lonlat()[:, 0], y)
    assert float(np.max(np.hypot(tx - result.truth[:, 1], ty - result.truth[:, 2]))) < 0.05


def test_cli_replay_reports_the_comparison_and_calibration(cli, tmp_path: Path) -> None:
    drive = simulate_drive(DriveParams(speed_mps=15.0, duration_s=60.0))
    path = drive.write(tmp_path / "fast.tlog")
    out = tmp_path / "out"
    result = cli("ekf", "replay", path, "-o", out)
    assert result.code == 0, result.err
    assert "RMSE against the truth (SIMSTATE)" in result.out
    assert "GPS latency 0.1" in result.out or "GPS latency 0.2" in result.out
    summary = json.loads((out / "summary.json").read_text())
    comp = summary["comparison"]
    assert comp["vs_truth"]["ekf"]["rmse_m"] <= comp["vs_truth"]["gps"]["rmse_m"]
    assert set(comp["between"]) == {"ekf_vs_gps", "ekf_vs_autopilot", "gps_vs_autopilot"}
    assert summary["calibration"]["gps_latency_s"] == pytest.approx(0.2, abs=0.03)
    assert summary["calibration"]["heading_offset_source"] == "calibrated from the GPS course"
    assert (out / "track.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--gps-latency-s", "-1"], "gps_latency_s"),
        (["--gps-latency-s", "soon"], "--gps-latency-s"),
    ],
)
def test_cli_bad_latency_exits_2(cli, tmp_path: Path, argv: list[str], needle: str) -> None:
    path = simulate_drive(DriveParams(speed_mps=5.0, duration_s=5.0)).write(tmp_path / "d.tlog")
    result = cli("ekf", "replay", path, "-o", tmp_path / "out", *argv)
    assert result.code == 2
    assert needle in result.err


def test_a_gps_noisier_than_it_says_grows_its_r_not_the_model() -> None:
    from .test_ekf import FRAME, drive

    ekf = PoseEkf(EkfSection(), FRAME)
    rng = np.random.default_rng(3)
    drive(ekf, 60.0, rng=rng)  # GPS σ 0.8 m, reporting HDOP 0.6 × UERE 1.5 = 0.9 m: honest
    honest = ekf.r_scale
    noisy = PoseEkf(EkfSection(gps_uere_m=0.3), FRAME)  # now it claims 0.18 m
    drive(noisy, 60.0, rng=np.random.default_rng(3))
    assert honest < 2.0
    assert noisy.r_scale > 4.0
    assert noisy.q_scale < 3.0
    assert math.isfinite(noisy.pose().x_m)
    assert noisy.health().sensors["gps"].startswith("degraded")
