"""``facadebot ekf replay``: run the pose EKF over a recorded log."""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.config import EkfSection, load_config, validate_config
from facadebot.errors import InputError

from .common import EXIT_OK, HelpFormatter, StageProgress, output_dir, print_json, shows_progress

EPILOG = """\
examples:
  facadebot ekf replay robot_localization_test1.bag --imu-mount-ypr-deg=-90,0,90 --sensors heading,wheel -o out/bag1
  facadebot ekf replay log171.bin --motion free -o out/log171
  facadebot ekf replay drive.nmea --config config/tools.toml -o out/drive --json

outputs in OUT/: track.csv, track.geojson, track.png, summary.json (a re-run removes these
from OUT/ first, and nothing else)
"""
OWNED = ("track.csv", "track.geojson", "track.png", "summary.json")
"""The files ``facadebot ekf replay`` writes into its output folder."""


def register(commands: Any) -> None:
    ekf = commands.add_parser(
        "ekf",
        help="state estimation on recorded logs",
        formatter_class=HelpFormatter,
        description="The pose EKF (GPS, heading, gyro, wheel speed) on recorded logs.",
        epilog=EPILOG,
    )
    sub = ekf.add_subparsers(dest="ekf_command", metavar="SUBCOMMAND", required=True)
    rep = sub.add_parser(
        "replay",
        help="filter a recorded log and write the track",
        formatter_class=HelpFormatter,
        description="Read a ROS 1/2 bag, ArduPilot .bin, MAVLink .tlog, PX4 .ulg or NMEA log, run the "
        "EKF over it, and write the track (CSV, GeoJSON, PNG) with a summary of rejected "
        "measurements and health changes.",
        epilog=EPILOG,
    )
    rep.add_argument("log", type=Path, help="the log file (or ROS 2 bag folder)")
    rep.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    rep.add_argument(
        "--config", type=Path, help="a tools, sim or robot config; its [ekf] section is used"
    )
    rep.add_argument(
        "--sensors", help="comma-separated subset of gps,heading,gyro,wheel,accel (default: all)"
    )
    rep.add_argument(
        "--motion", choices=["truck", "free"], help="motion model (default: the config's, truck)"
    )
    rep.add_argument(
        "--imu-mount-ypr-deg", metavar="Y,P,R", help="IMU mounting yaw,pitch,roll in the body frame"
    )
    rep.add_argument(
        "--heading-offset-deg",
        type=float,
        help="added to every heading (default: the config's, else calibrated from the GPS "
        "course over the first metres driven)",
    )
    rep.add_argument(
        "--gps-latency-s",
        type=float,
        help="age of each GPS fix when logged (default: the config's, else estimated from the log)",
    )
    rep.add_argument("--json", action="store_true", help="print the summary as JSON")
    rep.set_defaults(run=_replay)


def _ekf_config(args: argparse.Namespace) -> EkfSection:
    ekf = EkfSection()
    if args.config is not None:
        ekf = getattr(load_config(args.config), "ekf", ekf)
    data = ekf.model_dump()
    if args.motion is not None:
        data["motion"] = args.motion
    if args.heading_offset_deg is not None:
        data["heading_offset_deg"] = args.heading_offset_deg
    if args.gps_latency_s is not None:
        data["gps_latency_s"] = args.gps_latency_s
    if args.imu_mount_ypr_deg is not None:
        try:
            data["imu_mount_ypr_deg"] = [float(v) for v in args.imu_mount_ypr_deg.split(",")]
        except ValueError as err:
            raise InputError(
                f"--imu-mount-ypr-deg: expected Y,P,R in degrees (got {args.imu_mount_ypr_deg!r})"
            ) from err
    return validate_config(EkfSection, data, source="command line")


def _replay(args: argparse.Namespace) -> int:
    from facadebot.estimation.log_readers import read_log
    from facadebot.estimation.replay import (
        compare_to_reference,
        comparison,
        heading_offset_deg,
        reference_is_geodetic,
        replay,
        tuned_config,
    )

    config = _ekf_config(args)
    sensors = (
        None if args.sensors is None else {s.strip() for s in args.sensors.split(",") if s.strip()}
    )
    with StageProgress("ekf", enabled=shows_progress(args)) as progress:
        progress("reading the log", 0, 1)
        log = read_log(args.log, imu_mount_ypr_deg=config.imu_mount_ypr_deg)
        out = output_dir(args.output)  # a folder that cannot be made fails before the work
        progress("calibrating from the log", 0, 1)
        config, tuning = tuned_config(log, config)
        result = replay(
            log, config, sensors=sensors, progress=lambda d, n: progress("filtering", d, n)
        )
    output_dir(out, OWNED)
    _write_csv(out / "track.csv", result)
    (out / "track.geojson").write_text(json.dumps(_geojson(result)) + "\n")
    summary: dict[str, Any] = {
        "log": str(args.log),
        "format": log.format,
        "messages": dict(log.counts),
        "fused_messages": result.messages,
        "motion": config.motion,
        "frame": result.frame.describe() if result.frame else None,
        "duration_s": round(float(result.track[-1, 0] - result.track[0, 0]), 3)
        if len(result.track)
        else 0.0,
        "final": {
            "x_m": round(float(result.track[-1, 1]), 3),
            "y_m": round(float(result.track[-1, 2]), 3),
            "lat": None
            if np.isnan(result.lonlat[-1, 1])
            else round(float(result.lonlat[-1, 1]), 9),
            "lon": None
            if np.isnan(result.lonlat[-1, 0])
            else round(float(result.lonlat[-1, 0]), 9),
        },
        "measurements": result.counts,
        "health_changes": result.health_changes,
        "heading_vs_gps_course_deg": heading_offset_deg(log),
        "calibration": {**result.calibration, **tuning},
        "repeated_gps_fixes_dropped": log.repeated_fixes,
        "comparison": comparison(result, log),
    }
    if result.reference is not None and len(result.track):
        summary["reference"] = {
            "source": log.reference_name,
            **compare_to_reference(
                result,
                float(result.gps[0, 0]) if len(result.gps) else result.t0_s,
                float(result.track[-1, 0]),
                align=not reference_is_geodetic(log),
            ),
        }
    summary["health"] = health_shares(result.health_changes, result.track)
    summary["notes"] = replay_notes(summary, config, sensors, result)
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    _draw(out / "track.png", result, summary)
    if args.json:
        print_json(summary)
        return EXIT_OK
    rejected = {k: v["rejected"] for k, v in result.counts.items() if v["rejected"]}
    print(
        f"{args.log}: {result.messages} measurements fused over {summary['duration_s']:.1f} s; "
        f"final ({summary['final']['x_m']:.2f}, {summary['final']['y_m']:.2f}) m; "
        f"rejected {rejected or 'none'}"
    )
    print(
        "health: "
        + "; ".join(
            f"{h['status']} {100 * h['share']:.0f} % of the run ({', '.join(h['reasons'])})"
            if h["reasons"]
            else f"{h['status']} {100 * h['share']:.0f} % of the run"
            for h in summary["health"]
        )
    )
    if "reference" in summary:
        r = summary["reference"]
        frames = (
            "the same frame (geodetic)"
            if reference_is_geodetic(log)
            else f"frames aligned by {r['offset_x_m']:.2f}, {r['offset_y_m']:.2f} m"
        )
        print(f"against {r['source']}: RMSE {r['rmse_m']:.2f} m ({frames})")
    for line in comparison_lines(summary["comparison"]):
        print(line)
    print(calibration_line(summary["calibration"], result.counts))
    for note in summary["notes"]:
        print(f"note: {note}")
    print(
        f"wrote {out / 'track.csv'}, {out / 'track.geojson'}, {out / 'track.png'}, {out / 'summary.json'}"
    )
    return EXIT_OK


def comparison_lines(comp: dict[str, Any]) -> list[str]:
    """The comparison of our track, the raw GPS and the autopilot, in words."""
    lines = []
    if comp.get("vs_truth"):
        vt = comp["vs_truth"]
        parts = [f"ours {vt['ekf']['rmse_m']:.2f} m", f"raw GPS {vt['gps']['rmse_m']:.2f} m"]
        if "autopilot" in vt:
            parts.append(f"autopilot ({comp['autopilot']}) {vt['autopilot']['rmse_m']:.2f} m")
        ratio = f"; ours/GPS {comp['ekf_over_gps']:.2f}" if comp.get("ekf_over_gps") else ""
        if comp.get("ekf_over_autopilot"):
            ratio += f", ours/autopilot {comp['ekf_over_autopilot']:.2f}"
        lines.append(f"RMSE against the truth ({comp['truth']}): " + ", ".join(parts) + ratio)
    between = comp.get("between", {})
    if between:
        lines.append(
            "distances (RMS): "
            + ", ".join(
                f"{k.replace('_vs_', '–')} {v['rmse_m']:.2f} m"
                for k, v in between.items()
                if v.get("samples")
            )
        )
    return lines


def calibration_line(cal: dict[str, Any], counts: dict[str, dict[str, int]]) -> str:
    """What the filter learnt from the data, and how often it had to grow or reset."""
    heading = (
        f"heading offset {cal['heading_offset_deg']:+.1f}° ({cal['heading_offset_source']})"
        if cal.get("heading_offset_deg") is not None
        else f"heading offset {cal['heading_offset_source']}"
    )
    latency = (
        f"GPS latency {cal['gps_latency_s']:.3f} s ({cal['gps_latency_source']})"
        if cal.get("gps_latency_s") is not None
        else f"GPS latency {cal['gps_latency_source']}"
    )
    gps = counts.get("gps", {})
    return (
        f"calibration: {heading}; {latency}; process noise up to ×{cal['process_noise_scale_max']:g}, "
        f"GPS σ up to ×{cal['gps_noise_scale_max']:g} from the innovations; "
        f"{gps.get('inflations', 0)} inflations, {gps.get('resets', 0)} resets"
    )


HEADING_OFF_DEG = 10.0
"""A heading source further than this from the GPS course is worth a note."""


def health_shares(changes: list[dict[str, Any]], track: Any) -> list[dict[str, Any]]:
    """Per health status, the share of the run spent in it and the reasons given, worst first."""
    if not changes or len(track) < 2:
        return []
    end = float(track[-1, 0])
    start = float(track[0, 0])
    spent: dict[str, float] = {}
    reasons: dict[str, list[str]] = {}
    for k, ch in enumerate(changes):
        until = changes[k + 1]["t_s"] if k + 1 < len(changes) else end
        spent[ch["status"]] = spent.get(ch["status"], 0.0) + max(0.0, until - ch["t_s"])
        if ch["reason"] and ch["reason"] not in reasons.setdefault(ch["status"], []):
            reasons[ch["status"]].append(ch["reason"])
    total = max(end - start, 1e-9)
    order = {"failed": 0, "degraded": 1, "healthy": 2}
    return [
        {"status": st, "share": round(min(1.0, t / total), 4), "reasons": reasons.get(st, [])[:3]}
        for st, t in sorted(spent.items(), key=lambda kv: order.get(kv[0], 3))
    ]


def replay_notes(
    summary: dict[str, Any], config: EkfSection, sensors: set[str] | None, result: Any
) -> list[str]:
    """What a person should know to read the track: whether it is geo-referenced, and whether
    the heading source agrees with the GPS course."""
    notes = []
    if result.frame is None:
        sigma0 = float(np.sqrt(max(result.track[0, 5], result.track[0, 7])))
        why = (
            "--sensors leaves GPS out"
            if sensors is not None and "gps" not in sensors
            else "no GPS fix in the log"
        )
        notes.append(
            f"no GPS fused ({why}): the track is dead reckoning from (0, 0) in the heading "
            f"source's frame, not geo-referenced; its position σ is the unknown start "
            f"(σ₀ = {sigma0:.0f} m) plus the drift, and the health is 'failed' for want of a "
            "fix — track.png plots the drift alone"
        )
    offset = summary.get("heading_vs_gps_course_deg")
    uses_heading = sensors is None or "heading" in sensors
    applied = config.heading_offset_deg
    if applied is None:  # calibrated while driving, or 0 until then
        applied = result.calibration.get("heading_offset_deg") or 0.0
    if offset is not None and uses_heading:
        left = math.degrees(math.remainder(math.radians(offset - applied), 2 * math.pi))
        calibrated = config.heading_offset_deg is None and (
            result.calibration.get("heading_offset_deg") is not None
        )
        if abs(left) > HEADING_OFF_DEG and calibrated:
            notes.append(
                f"the heading offset calibrated over the first metres driven "
                f"({applied:+.1f}°) is {-left:+.1f}° from the median over the whole run "
                f"({offset:+.1f}°): the heading source drifts; the filter's heading-bias "
                "state follows it as fast as [ekf] heading_bias_walk_deg allows"
            )
        elif abs(left) > HEADING_OFF_DEG:
            suggested = round(applied + left, 1)
            notes.append(
                f"the heading source is {left:+.1f}° off the GPS course (median while "
                "moving): its mounting or declination is wrong, so the track is turned by "
                f"that much against the GPS; --heading-offset-deg={suggested} (or [ekf] "
                "heading_offset_deg) turns it onto the GPS"
            )
    return notes


def _write_csv(path: Path, result: Any) -> None:
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "t_s",
                "x_m",
                "y_m",
                "yaw_rad",
                "speed_mps",
                "lat",
                "lon",
                "cov_xx_m2",
                "cov_xy_m2",
                "cov_yy_m2",
            ]
        )
        for row, (lon, lat) in zip(result.track, result.lonlat, strict=True):
            w.writerow(
                [
                    f"{row[0]:.6f}",
                    f"{row[1]:.4f}",
                    f"{row[2]:.4f}",
                    f"{row[3]:.6f}",
                    f"{row[4]:.4f}",
                    "" if np.isnan(lat) else f"{lat:.9f}",
                    "" if np.isnan(lon) else f"{lon:.9f}",
                    f"{row[5]:.6g}",
                    f"{row[6]:.6g}",
                    f"{row[7]:.6g}",
                ]
            )


def _geojson(result: Any) -> dict[str, Any]:
    features: list[dict[str, Any]] = []
    if result.frame is not None:
        coords = [[round(float(a), 9), round(float(b), 9)] for a, b in result.lonlat]
        features.append(
            {
                "type": "Feature",
                "properties": {"role": "estimate", "stroke": "#1f5fbf"},
                "geometry": {"type": "LineString", "coordinates": coords},
            }
        )
        if len(result.gps):
            lon, lat = result.frame.to_wgs84(result.gps[:, 1], result.gps[:, 2])
            features.append(
                {
                    "type": "Feature",
                    "properties": {"role": "gps"},
                    "geometry": {
                        "type": "MultiPoint",
                        "coordinates": [
                            [round(float(a), 9), round(float(b), 9)]
                            for a, b in zip(lon, lat, strict=True)
                        ],
                    },
                }
            )
    return {
        "type": "FeatureCollection",
        "features": features,
        "facadebot": {
            "frame": result.frame.describe() if result.frame else None,
            "note": None if result.frame else "no GPS: the track is in the log's local frame only",
        },
    }


def sigma_series(result: Any) -> tuple[str, Any, bool]:
    """(axis label, values, log scale?) of the σ panel. With GPS: the position σ (larger axis)
    on a log scale, from the unknown start down to metres. Without: the start is unknown for
    the whole run (σ₀ ≈ 1000 m, flat on any scale), so the panel shows what dead reckoning
    adds to it, √(σ² − σ₀²), on a linear scale."""
    tr = result.track
    if result.frame is not None:
        return "position σ [m] (larger axis)", np.sqrt(np.maximum(tr[:, 5], tr[:, 7])), True
    growth = np.sqrt(np.maximum(np.maximum(tr[:, 5] - tr[0, 5], tr[:, 7] - tr[0, 7]), 0.0))
    sigma0 = float(np.sqrt(max(tr[0, 5], tr[0, 7])))
    return (
        f"dead-reckoning drift σ [m] (on top of the unknown start, σ₀ = {sigma0:.0f} m)",
        growth,
        False,
    )


def _draw(path: Path, result: Any, summary: dict[str, Any]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    compare_to = result.truth if result.truth is not None else result.reference
    if compare_to is not None:
        fig, (ax, ax3, ax2) = plt.subplots(
            1, 3, figsize=(19, 6.5), dpi=110, gridspec_kw={"width_ratios": [1.3, 1, 1]}
        )
    else:
        fig, (ax, ax2) = plt.subplots(
            1, 2, figsize=(14, 6.5), dpi=110, gridspec_kw={"width_ratios": [1.3, 1]}
        )
    tr = result.track
    if len(result.gps):
        ax.scatter(
            result.gps[:, 1], result.gps[:, 2], s=4, color="#e08030", label="GPS fixes", zorder=1
        )
    if result.reference is not None:
        ref = summary.get("reference", {})
        ox, oy = ref.get("offset_x_m", 0.0), ref.get("offset_y_m", 0.0)
        ax.plot(
            result.reference[:, 1] + ox,
            result.reference[:, 2] + oy,
            color="#30a030",
            linewidth=1.0,
            label=f"{ref.get('source') or 'reference'}" + (" (aligned)" if ox or oy else ""),
            zorder=2,
        )
    if result.truth is not None:
        ax.plot(
            result.truth[:, 1],
            result.truth[:, 2],
            color="black",
            linewidth=0.8,
            linestyle="--",
            label=f"truth ({summary['comparison'].get('truth')})",
            zorder=4,
        )
    comp = summary.get("comparison", {})
    ours_label = "EKF estimate"
    if comp.get("vs_truth"):
        ours_label += f" (RMSE {comp['vs_truth']['ekf']['rmse_m']:.2f} m)"
    ax.plot(tr[:, 1], tr[:, 2], color="#1f5fbf", linewidth=1.2, label=ours_label, zorder=3)
    text = "\n".join(comparison_lines(comp))
    if text:
        fig.suptitle(text, fontsize=8)
    if compare_to is not None:
        _draw_distances(ax3, result, compare_to, summary)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.grid(True, linewidth=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{Path(summary['log']).name}: track", fontsize=10)
    t = tr[:, 0] - tr[0, 0]
    label, sigma, log_scale = sigma_series(result)
    (ax2.semilogy if log_scale else ax2.plot)(t, sigma, color="#1f5fbf")
    colors = {"healthy": "#c8ecc8", "degraded": "#f8e4b0", "failed": "#f4c0c0"}
    changes = result.health_changes
    for i, ch in enumerate(changes):
        start = ch["t_s"] - tr[0, 0]
        end = (changes[i + 1]["t_s"] - tr[0, 0]) if i + 1 < len(changes) else t[-1]
        ax2.axvspan(start, end, color=colors.get(ch["status"], "#dddddd"), alpha=0.8, linewidth=0)
    for status, color in colors.items():
        ax2.fill([], [], color=color, label=status)
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel(label)
    ax2.legend(fontsize=8, loc="upper right")
    ax2.set_title("uncertainty and health", fontsize=10)
    ax2.grid(True, linewidth=0.3, which="both")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _draw_distances(ax: Any, result: Any, compare_to: Any, summary: dict[str, Any]) -> None:
    """Distance over time of our track, the GPS fixes and the autopilot's estimate from the
    truth (or, without truth, of ours and the GPS from the autopilot's estimate)."""
    t0 = float(result.track[0, 0])
    truth = result.truth is not None
    ref = summary.get("reference", {})
    shift = (ref.get("offset_x_m", 0.0), ref.get("offset_y_m", 0.0))
    series = [
        ("EKF estimate", result.track[:, :3], "#1f5fbf", 1.0),
        ("GPS fixes", result.gps, "#e08030", 0.6),
    ]
    if truth and result.reference is not None:
        aligned = result.reference.copy()
        aligned[:, 1] += shift[0]
        aligned[:, 2] += shift[1]
        series.append(("autopilot", aligned, "#30a030", 0.8))
    base = compare_to.copy()
    if not truth:
        base[:, 1] += shift[0]
        base[:, 2] += shift[1]
    for name, track, color, width in series:
        if len(track) < 2:
            continue
        sel = (track[:, 0] >= base[0, 0]) & (track[:, 0] <= base[-1, 0])
        bx = np.interp(track[sel, 0], base[:, 0], base[:, 1])
        by = np.interp(track[sel, 0], base[:, 0], base[:, 2])
        d = np.hypot(track[sel, 1] - bx, track[sel, 2] - by)
        ax.plot(track[sel, 0] - t0, d, color=color, linewidth=width, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("distance [m]")
    ax.set_title(
        f"distance from the truth ({summary['comparison'].get('truth')})"
        if truth
        else f"distance from {summary['comparison'].get('autopilot') or 'the reference'}",
        fontsize=10,
    )
    ax.grid(True, linewidth=0.3)
    ax.legend(fontsize=8)
