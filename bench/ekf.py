"""Benchmark: the pose EKF's cost per measurement and its accuracy on the real logs.

- predict + update time per measurement kind, median over many, for our update (the gate's S
  reused, Joseph form) and, as the baseline in the same run, filterpy's own ``update``;
- robot_localization bag 1 (395 s, Husky): final position error against their regression
  target without GPS, and with GPS the distance to the fixes and to the GPS-free run;
- ArduCopter log171: horizontal RMSE against ArduPilot's EKF1 from the first good fix to the
  crash, and whether the position was ever called healthy while the fix was bad;
- replay throughput;
- simulated drives with truth (:mod:`facadebot.sim.telemetry_logs`) at 1, 5, 15 and 30 m/s,
  as MAVLink tlogs (GPS 0.2 s late, ATTITUDE, SCALED_IMU, GLOBAL_POSITION_INT, SIMSTATE) and as
  NMEA streams: RMSE of our track, the raw GPS and the (simulated) autopilot against the truth,
  with the latency the replay estimated; and a fast drive with a motion model whose process
  noise is far too small, with and without the adaptive noise.

Run: ``make bench`` (or ``python bench/ekf.py``); the logs need FACADEBOT_DATA.
"""

from __future__ import annotations

import math
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from benchutil import markdown_table
from facadebot.config import EkfSection, load_config
from facadebot.estimation.ekf import PoseEkf
from facadebot.estimation.log_readers import read_log
from facadebot.estimation.replay import (
    compare_to_reference,
    comparison,
    heading_offset_deg,
    replay,
    set_truth,
    tuned_config,
)
from facadebot.messages import Acceleration, Attitude, FixQuality, GpsFix, WheelSpeed, YawRate
from facadebot.sim.telemetry_logs import DriveParams, simulate_drive
from facadebot.world.local_frame import LocalFrame

REPO = Path(__file__).resolve().parents[1]
S = 1_000_000_000
BAG1_FINAL_XY = (-40.0454, -76.9988)
"""robot_localization's regression target for bag 1 without GPS: the final (x, y) in metres."""


def per_update_us(filterpy_update: bool) -> dict[str, float]:
    frame = LocalFrame(47.0, 8.0)
    ekf = PoseEkf(EkfSection(gps_latency_s=0.2), frame, filterpy_update=filterpy_update)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {
        "gyro (1-D)": [],
        "heading (1-D, wrapped)": [],
        "GPS (2-D)": [],
        "wheel + sideways (2 × 1-D)": [],
        "IMU acceleration (prediction input)": [],
        "GPS + velocity + sideways, latency (2-D + 2-D + 1-D)": [],
    }
    for k in range(6000):
        t = k * 0.01
        x, y = t * math.cos(0.3), t * math.sin(0.3)
        lon, lat = frame.to_wgs84(x + rng.normal(0, 0.5), y + rng.normal(0, 0.5))
        msgs = [
            ("gyro (1-D)", YawRate(int(t * S), rng.normal(0, 0.01))),
            ("heading (1-D, wrapped)", Attitude(int((t + 0.002) * S), 0.3 + rng.normal(0, 0.02))),
            (
                "wheel + sideways (2 × 1-D)",
                WheelSpeed(int((t + 0.004) * S), 1.0 + rng.normal(0, 0.02)),
            ),
        ]
        msgs.append(
            (
                "IMU acceleration (prediction input)",
                Acceleration(int((t + 0.005) * S), rng.normal(0, 0.1), rng.normal(0, 0.1), 9.81),
            )
        )
        if k % 20 in (0, 10):  # GPS at 5 Hz: alternately a plain fix and one with velocity
            with_velocity = k % 20 == 10
            fix = GpsFix(
                int((t + 0.006) * S),
                float(lat),
                float(lon),
                FixQuality.AUTONOMOUS,
                hdop=0.5,
                speed_mps=1.0 + rng.normal(0, 0.05) if with_velocity else None,
                course_deg=90.0 - math.degrees(0.3) if with_velocity else None,
            )
            name = (
                "GPS + velocity + sideways, latency (2-D + 2-D + 1-D)"
                if with_velocity
                else "GPS (2-D)"
            )
            msgs.append((name, fix))
        for name, m in msgs:
            t0 = time.perf_counter()
            ekf.process(m)
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(v[100:]) * 1e6 for name, v in times.items()}


def update_cost_table() -> str:
    ours, baseline = per_update_us(False), per_update_us(True)
    rows = [
        [name, f"{ours[name]:.0f}", f"{baseline[name]:.0f}", f"{baseline[name] / ours[name]:.1f}×"]
        for name in ours
    ]
    header = ["measurement", "ours (gate S reused, Joseph)", "filterpy update (baseline)", "ratio"]
    return markdown_table(header, rows)


def bag_rows(logs: Path) -> list[list[str]]:
    """robot_localization bag 1: without GPS against their regression target; with GPS against
    the fixes and against the GPS-free run; and the replay's throughput."""
    bag = read_log(logs / "robot_localization_test1.bag", imu_mount_ypr_deg=(-90.0, 0.0, 90.0))
    t0 = time.perf_counter()
    free = replay(bag, EkfSection(), sensors={"heading", "wheel"})
    rate = free.messages / (time.perf_counter() - t0)
    err = math.dist(free.track[-1, 1:3], BAG1_FINAL_XY)
    with_gyro = replay(bag, EkfSection(), sensors={"heading", "wheel", "gyro"})
    err_g = math.dist(with_gyro.track[-1, 1:3], BAG1_FINAL_XY)
    offset = heading_offset_deg(bag) or 0.0
    gps_cfg = EkfSection(
        heading_offset_deg=round(offset, 1), heading_bias_sigma_deg=20.0, heading_bias_walk_deg=1.0
    )
    gps = replay(bag, gps_cfg)
    tr = gps.track
    ex, ey = (np.interp(gps.gps[:, 0], tr[:, 0], tr[:, i]) for i in (1, 2))
    to_fix = np.hypot(ex - gps.gps[:, 1], ey - gps.gps[:, 2])
    # The GPS-free run lives in the IMU's yaw frame: rotate it by the calibrated offset to compare shapes.
    c, s = math.cos(math.radians(offset)), math.sin(math.radians(offset))
    fx = np.interp(tr[:, 0], free.track[:, 0], free.track[:, 1])
    fy = np.interp(tr[:, 0], free.track[:, 0], free.track[:, 2])
    rx, ry = c * fx - s * fy + tr[0, 1], s * fx + c * fy + tr[0, 2]
    to_free = np.hypot(tr[:, 1] - rx, tr[:, 2] - ry)
    return [
        [
            "robot_localization bag 1, odometry + IMU yaw",
            f"final error {err:.2f} m (tolerance 1.045 m)",
        ],
        ["robot_localization bag 1, odometry + IMU yaw + gyro", f"final error {err_g:.2f} m"],
        ["bag 1 + GPS (/fix), IMU yaw offset calibrated", f"{offset:.1f}° from the GPS course"],
        [
            "bag 1 + GPS: distance to the GPS fixes",
            f"median {np.median(to_fix):.2f} m, p95 "
            f"{np.percentile(to_fix, 95):.2f} m; {gps.counts['gps']['rejected']} fixes gated, "
            f"{gps.counts['gps']['resets']} resets",
        ],
        [
            "bag 1 + GPS: distance to the GPS-free run (rotated by the offset)",
            f"median {np.median(to_free):.2f} m, final {to_free[-1]:.2f} m",
        ],
        ["replay throughput (bag 1, odometry + IMU)", f"{rate:,.0f} measurements/s"],
        *bag_calibration_rows(bag, to_fix),
    ]


def bag_calibration_rows(bag: object, hand_set_to_fix: np.ndarray) -> list[list[str]]:
    """Bag 1 with GPS and no heading offset given: the filter learns it while driving."""
    res = replay(bag, EkfSection(heading_bias_sigma_deg=20.0, heading_bias_walk_deg=1.0))  # type: ignore[arg-type]
    tr = res.track
    ex, ey = (np.interp(res.gps[:, 0], tr[:, 0], tr[:, i]) for i in (1, 2))
    to_fix = np.hypot(ex - res.gps[:, 1], ey - res.gps[:, 2])
    return [
        [
            "bag 1 + GPS, heading offset not given: calibrated while driving",
            f"{res.calibration['heading_offset_deg']:+.1f}° "
            f"({res.calibration['heading_calibration_samples']} samples; hand-set 114.7°)",
        ],
        [
            "bag 1 + GPS, calibrated: distance to the GPS fixes",
            f"median {np.median(to_fix):.2f} m, p95 {np.percentile(to_fix, 95):.2f} m "
            f"(hand-set offset: {np.median(hand_set_to_fix):.2f}, "
            f"{np.percentile(hand_set_to_fix, 95):.2f} m); "
            f"{res.counts['gps']['inflations']} inflations, {res.counts['gps']['resets']} resets",
        ],
    ]


def log171_rows(logs: Path) -> list[list[str]]:
    """ArduCopter log171 against ArduPilot's EKF1, first good fix to the crash (239 s)."""
    flight = read_log(logs / "dronekit_la_log171.bin")
    copter = load_config(REPO / "config" / "tools-copter.toml").ekf  # type: ignore[attr-defined]
    res = replay(flight, copter, sample_dt_s=0.0)
    first_good = next(
        m.t_ns * 1e-9
        for m in flight.messages
        if isinstance(m, GpsFix) and m.quality >= FixQuality.AUTONOMOUS
    )
    score = compare_to_reference(res, first_good, 239.0)
    healthy_bad = [
        c for c in res.health_changes if c["status"] == "healthy" and 13.9 <= c["t_s"] <= 45.2
    ]
    return [
        [
            "log171 vs ArduPilot EKF1, first good fix → crash",
            f"RMSE {score['rmse_m']:.2f} m (target ≤ 1.5), max {score['max_m']:.2f} m",
        ],
        [
            "log171: healthy while the fix was bad (13.9–45.2 s)",
            "never" if not healthy_bad else f"at {healthy_bad[0]['t_s']} s",
        ],
    ]


SIM_SPEEDS_MPS = (1.0, 5.0, 15.0, 30.0)
FAST_MPS = 15.0
"""Drives at or above this are the issue's "fast" logs: the target is ≤ 0.8 × the raw GPS."""


def simulated(suffix: str, params: DriveParams, config: EkfSection, folder: Path) -> dict:
    """Write one simulated drive, replay it as ``facadebot ekf replay`` does (latency
    estimated where unset) and compare with its truth."""
    drive = simulate_drive(params)
    path = drive.write(folder / f"drive_{params.speed_mps:g}{suffix}")
    log = read_log(path)
    tuned, found = tuned_config(log, config)
    res = replay(log, tuned)
    if res.truth is None:
        set_truth(res, drive.truth_lonlat())
    comp = comparison(res, log)
    return {"comp": comp, "found": found, "counts": res.counts["gps"], "cal": res.calibration}


def simulated_rows(folder: Path) -> list[list[str]]:
    rows = []
    for speed in SIM_SPEEDS_MPS:
        for suffix in (".tlog", ".nmea"):
            r = simulated(suffix, DriveParams(speed_mps=speed), EkfSection(), folder)
            vt, comp = r["comp"]["vs_truth"], r["comp"]
            target = 0.8 if speed >= FAST_MPS else 1.0
            ratio = comp["ekf_over_gps"]
            auto = (
                f"{vt['autopilot']['rmse_m']:.2f} ({comp['ekf_over_autopilot']:.2f})"
                if "autopilot" in vt
                else "—"
            )
            lat = r["found"]["gps_latency_s"]
            rows.append(
                [
                    f"{speed:g} m/s {suffix[1:]}",
                    f"{vt['ekf']['rmse_m']:.2f}",
                    f"{vt['gps']['rmse_m']:.2f}",
                    f"{ratio:.2f} ({'≤' if ratio <= target else 'MISSES'} {target:g})",
                    auto,
                    "—" if lat is None else f"{lat:.3f} (true 0.2)",
                    f"{r['counts']['rejected']} / {r['counts']['inflations']} / {r['counts']['resets']}",
                ]
            )
    return rows


def misfit_rows(folder: Path) -> list[list[str]]:
    """30 m/s, GPS only, a motion model that expects 0.05 m/s² (a slow robot's tuning): the
    issue's failure (confident, wrong, gating the GPS out) with and without adaptation."""
    rows = []
    params = DriveParams(speed_mps=30.0, gps_latency_s=0.0)
    drive = simulate_drive(params)
    path = drive.write(folder / "misfit.tlog")
    log = read_log(path)
    for adaptive in (False, True):
        cfg = EkfSection(
            accel_noise_mps2=0.05,
            accel_noise_per_mps=0.0,
            yaw_accel_noise_radps2=0.05,
            adaptive_process_noise=adaptive,
        )
        res = replay(log, cfg, sensors={"gps"})
        comp = comparison(res, log)
        c = res.counts["gps"]
        rows.append(
            [
                f"30 m/s tlog, GPS only, σ_a 0.05 m/s², adaptive {'on' if adaptive else 'off'}",
                f"{comp['vs_truth']['ekf']['rmse_m']:.2f}",
                f"{comp['vs_truth']['gps']['rmse_m']:.2f}",
                f"{comp['ekf_over_gps']:.2f}",
                f"{c['rejected']} of {c['accepted'] + c['rejected']} / {c['inflations']} / "
                f"{c['resets']}",
                f"×{res.calibration['process_noise_scale_max']:g}",
            ]
        )
    return rows


def main() -> None:
    print("## Pose EKF: one predict + update (median µs; 8-state, this machine)\n")
    print(update_cost_table())
    with tempfile.TemporaryDirectory(prefix="facadebot-bench-ekf-") as tmp:
        print("\n## Pose EKF on simulated drives with truth (RMSE in m)\n")
        header = [
            "drive",
            "ours",
            "raw GPS",
            "ours / GPS (target)",
            "autopilot (ours / autopilot)",
            "GPS latency estimated [s]",
            "GPS rejected / inflations / resets",
        ]
        print(markdown_table(header, simulated_rows(Path(tmp))))
        print("\n## A motion model that does not fit (RMSE in m)\n")
        header = [
            "run",
            "ours",
            "raw GPS",
            "ours / GPS",
            "GPS rejected / inflations / resets",
            "Q scale max",
        ]
        print(markdown_table(header, misfit_rows(Path(tmp))))
    root = os.environ.get("FACADEBOT_DATA")
    logs = Path(root, "logs", "ekf") if root else None
    if logs is None or not logs.is_dir():
        print("\n(real logs skipped: FACADEBOT_DATA/logs/ekf not found)")
        return
    print("\n## Pose EKF on real logs\n")
    print(markdown_table(["run", "result"], bag_rows(logs) + log171_rows(logs)))


if __name__ == "__main__":
    main()
