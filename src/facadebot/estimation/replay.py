"""Running the pose EKF over a recorded log: the library behind ``facadebot ekf replay``.

:func:`replay` feeds every message of a :class:`~facadebot.estimation.log_readers.LogData` to a
:class:`~facadebot.estimation.ekf.PoseEkf` in time order and samples the estimate at most every
``sample_dt_s``, recording health changes on the way. Nothing here reads a clock: the log's
timestamps are the time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.config import EkfSection
from facadebot.errors import InputError
from facadebot.messages import Acceleration, Attitude, GpsFix, ReferencePose, WheelSpeed, YawRate
from facadebot.world.local_frame import LocalFrame

from .ekf import PoseEkf
from .log_readers import LogData

FloatArray = npt.NDArray[np.float64]
SENSOR_TYPES: dict[str, type] = {
    "gps": GpsFix,
    "heading": Attitude,
    "gyro": YawRate,
    "wheel": WheelSpeed,
    "accel": Acceleration,
}


@dataclass
class ReplayResult:
    frame: LocalFrame | None
    track: FloatArray
    """Rows: t_s, x_m, y_m, yaw_rad, speed_mps, cov_xx, cov_xy, cov_yy."""
    lonlat: FloatArray
    gps: FloatArray
    """Rows: t_s, x_m, y_m of the GPS fixes that had a position (local frame)."""
    reference: FloatArray | None
    """Rows: t_s, x_m, y_m of the log's own estimate, when it has one (north/east as logged)."""
    health_changes: list[dict[str, Any]] = field(default_factory=list)
    counts: dict[str, dict[str, int]] = field(default_factory=dict)
    messages: int = 0
    truth: FloatArray | None = None
    """Rows: t_s, x_m, y_m of the log's ground truth (a simulator's), when it has one."""
    calibration: dict[str, Any] = field(default_factory=dict)
    """What the filter learnt or was told: heading offset, GPS latency, noise scales."""

    @property
    def t0_s(self) -> float:
        return float(self.track[0, 0]) if len(self.track) else 0.0


def replay(
    log: LogData,
    config: EkfSection | None = None,
    *,
    sensors: set[str] | None = None,
    frame: LocalFrame | None = None,
    sample_dt_s: float = 0.05,
    progress: Callable[[int, int], None] | None = None,
) -> ReplayResult:
    """Filter ``log`` (only the ``sensors`` named in :data:`SENSOR_TYPES`, default all)."""
    inputs = _fusable(log, sensors)
    ekf = PoseEkf(config, frame)
    rows: list[tuple[float, ...]] = []
    gps_rows: list[tuple[float, float, float]] = []
    changes: list[dict[str, Any]] = []
    last_status: str | None = None
    last_sample = -math.inf
    total = len(inputs)
    for k, msg in enumerate(inputs):
        ekf.process(msg)
        t = msg.t_ns * 1e-9
        if (
            isinstance(msg, GpsFix)
            and ekf.frame is not None
            and math.isfinite(msg.lat_deg)
            and msg.quality > 0
        ):
            gx, gy = ekf.frame.from_wgs84(msg.lon_deg, msg.lat_deg)
            gps_rows.append((t, float(gx), float(gy)))
        if t - last_sample >= sample_dt_s or k == total - 1:
            last_sample = t
            p = ekf.pose()
            rows.append(
                (
                    t,
                    p.x_m,
                    p.y_m,
                    p.yaw_rad,
                    p.speed_mps,
                    p.cov_xy[0, 0],
                    p.cov_xy[0, 1],
                    p.cov_xy[1, 1],
                )
            )
            health = ekf.health(t)
            if health.status != last_status:
                changes.append(
                    {"t_s": round(t, 3), "status": health.status, "reason": health.reason}
                )
                last_status = health.status
        if progress is not None and (k % 2000 == 0 or k == total - 1):
            progress(k + 1, total)
    track = np.array(rows, dtype=float).reshape(-1, 8)
    lonlat = np.full((len(track), 2), np.nan)
    if ekf.frame is not None and len(track):
        lon, lat = ekf.frame.to_wgs84(track[:, 1], track[:, 2])
        lonlat = np.column_stack([lon, lat])
    return ReplayResult(
        ekf.frame,
        track,
        lonlat,
        np.array(gps_rows, float).reshape(-1, 3),
        reference_track(log, ekf.frame),
        changes,
        ekf.counts(),
        total,
        truth_track(log, ekf.frame),
        ekf.calibration_report(),
    )


def _fusable(log: LogData, sensors: set[str] | None) -> list[Any]:
    """The log's messages of the ``sensors`` (default all), refused where nothing would give
    the filter a position."""
    use = set(SENSOR_TYPES) if sensors is None else set(sensors)
    unknown = use - set(SENSOR_TYPES)
    if unknown:
        raise InputError(f"unknown sensors {sorted(unknown)} (known: {', '.join(SENSOR_TYPES)})")
    kinds = tuple(SENSOR_TYPES[s] for s in use)
    inputs = [m for m in log.messages if isinstance(m, kinds)]
    if not inputs:
        raise InputError(
            f"{log.path}: no {', '.join(sorted(use))} messages to fuse "
            f"(the log has {dict(log.counts) or 'nothing usable'})"
        )
    if not any(isinstance(m, GpsFix | WheelSpeed) for m in inputs):
        raise InputError(
            f"{log.path}: neither GPS fixes nor wheel speed: nothing gives the position"
        )
    return inputs


def reference_track(log: LogData, frame: LocalFrame | None) -> FloatArray | None:
    """The log's own estimate as (t_s, x_m, y_m): lat/lon through ``frame``, or its north/east."""
    refs = [m for m in log.messages if isinstance(m, ReferencePose) and not m.truth]
    return _pose_track(refs, frame)


def truth_track(log: LogData, frame: LocalFrame | None) -> FloatArray | None:
    """The log's ground truth (SIMSTATE, SIM) as (t_s, x_m, y_m) through ``frame``."""
    refs = [m for m in log.messages if isinstance(m, ReferencePose) and m.truth]
    return _pose_track(refs, frame)


def _pose_track(refs: list[ReferencePose], frame: LocalFrame | None) -> FloatArray | None:
    if not refs:
        return None
    t = np.array([r.t_ns * 1e-9 for r in refs])
    if refs[0].lat_deg is not None and frame is not None:
        x, y = frame.from_wgs84(
            [math.nan if r.lon_deg is None else r.lon_deg for r in refs],
            [math.nan if r.lat_deg is None else r.lat_deg for r in refs],
        )
        return np.column_stack([t, x, y])
    if refs[0].north_m is not None:
        return np.column_stack([t, [r.east_m for r in refs], [r.north_m for r in refs]])
    return None


def compare_to_reference(
    result: ReplayResult, t0_s: float, t1_s: float, *, align: bool = True
) -> dict[str, float]:
    """Horizontal RMSE of the track against the log's reference between t0_s and t1_s.

    The reference's local frame (e.g. ArduPilot's EKF origin) is not ours; with ``align`` the
    constant offset between the two frames (their mean difference) is removed first and
    reported.
    """
    if result.reference is None:
        raise InputError("the log has no reference estimate to compare with")
    tr = result.track
    sel = (tr[:, 0] >= t0_s) & (tr[:, 0] <= t1_s)
    if not np.any(sel):
        raise InputError(f"no estimate between {t0_s:g} s and {t1_s:g} s")
    ref = result.reference
    rx = np.interp(tr[sel, 0], ref[:, 0], ref[:, 1])
    ry = np.interp(tr[sel, 0], ref[:, 0], ref[:, 2])
    dx, dy = tr[sel, 1] - rx, tr[sel, 2] - ry
    off = (float(dx.mean()), float(dy.mean())) if align else (0.0, 0.0)
    err = np.hypot(dx - off[0], dy - off[1])
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "max_m": float(err.max()),
        "offset_x_m": off[0],
        "offset_y_m": off[1],
        "samples": int(sel.sum()),
    }


def set_truth(result: ReplayResult, truth_lonlat: FloatArray) -> None:
    """Give ``result`` a truth the log does not carry (rows t_s, lon_deg, lat_deg; a
    simulator's, for an NMEA stream), in the result's frame."""
    if result.frame is None:
        raise InputError("the replay has no geodetic frame (no GPS fix): a truth cannot be placed")
    x, y = result.frame.from_wgs84(truth_lonlat[:, 1], truth_lonlat[:, 2])
    result.truth = np.column_stack([truth_lonlat[:, 0], x, y])


def track_distance(a: FloatArray, b: FloatArray, *, align: bool = False) -> dict[str, float]:
    """Horizontal distance of track ``a`` (rows t_s, x_m, y_m) from track ``b``, interpolated
    at ``a``'s times inside ``b``'s span: RMS, median, max and the sample count. With ``align``
    the mean offset between the two (frames with different origins) is removed first."""
    if len(a) == 0 or len(b) < 2:
        return {"rmse_m": math.nan, "median_m": math.nan, "max_m": math.nan, "samples": 0}
    sel = (a[:, 0] >= b[0, 0]) & (a[:, 0] <= b[-1, 0])
    if not np.any(sel):
        return {"rmse_m": math.nan, "median_m": math.nan, "max_m": math.nan, "samples": 0}
    dx = a[sel, 1] - np.interp(a[sel, 0], b[:, 0], b[:, 1])
    dy = a[sel, 2] - np.interp(a[sel, 0], b[:, 0], b[:, 2])
    ok = np.isfinite(dx) & np.isfinite(dy)
    dx, dy = dx[ok], dy[ok]
    if align and len(dx):
        dx, dy = dx - dx.mean(), dy - dy.mean()
    err = np.hypot(dx, dy)
    if not len(err):
        return {"rmse_m": math.nan, "median_m": math.nan, "max_m": math.nan, "samples": 0}
    return {
        "rmse_m": float(np.sqrt(np.mean(err**2))),
        "median_m": float(np.median(err)),
        "max_m": float(err.max()),
        "samples": len(err),
    }


def positioned(result: ReplayResult) -> FloatArray:
    """(t_s, x_m, y_m) of the track once it has a position (from the first GPS fix fused;
    before it the position is the unknown start)."""
    tr = result.track
    if not len(result.gps):
        return tr[:, :3]
    return tr[tr[:, 0] >= result.gps[0, 0], :3]


def reference_is_geodetic(log: LogData) -> bool:
    """Whether the log's own estimate is in latitude/longitude (then in our frame as it is),
    rather than north/east from an origin of its own (then aligned by its mean offset)."""
    ref = next((m for m in log.messages if isinstance(m, ReferencePose) and not m.truth), None)
    return ref is not None and ref.lat_deg is not None


def comparison(result: ReplayResult, log: LogData) -> dict[str, Any]:
    """Our track, the raw GPS fixes and the autopilot's estimate (where the log has one),
    each against the truth (where it has one) and against each other.

    The autopilot's estimate in its own north/east frame (EKF1/XKF1/NKF1, PX4 local
    position) is aligned by its mean offset; a geodetic one (GLOBAL_POSITION_INT) is not.
    The ratios are RMSE over RMSE against the truth, or, without truth, ours against the
    autopilot is reported as a distance only.
    """
    tracks: dict[str, FloatArray] = {"ekf": positioned(result), "gps": result.gps}
    geodetic_ref = reference_is_geodetic(log)
    if result.reference is not None:
        tracks["autopilot"] = result.reference
    out: dict[str, Any] = {
        "autopilot": log.reference_name if result.reference is not None else None,
        "truth": None,
    }
    if result.truth is not None:
        out["truth"] = next(
            (m.source for m in log.messages if isinstance(m, ReferencePose) and m.truth),
            "simulator",
        )
        against = {
            name: track_distance(tr, result.truth, align=name == "autopilot" and not geodetic_ref)
            for name, tr in tracks.items()
        }
        out["vs_truth"] = {k: _rounded(v) for k, v in against.items()}
        ours, gps = against["ekf"]["rmse_m"], against["gps"]["rmse_m"]
        out["ekf_over_gps"] = round(ours / gps, 3) if gps > 0 else None
        if "autopilot" in against and against["autopilot"]["rmse_m"] > 0:
            out["ekf_over_autopilot"] = round(ours / against["autopilot"]["rmse_m"], 3)
    between = {}
    names = list(tracks)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            align = "autopilot" in (a, b) and not geodetic_ref
            between[f"{a}_vs_{b}"] = _rounded(track_distance(tracks[a], tracks[b], align=align))
    out["between"] = between
    return out


def _rounded(d: dict[str, float]) -> dict[str, float]:
    return {
        k: (round(v, 3) if isinstance(v, float) and math.isfinite(v) else v) for k, v in d.items()
    }


def tuned_config(log: LogData, config: EkfSection) -> tuple[EkfSection, dict[str, Any]]:
    """``config`` with what the log can tell filled in where it is unset: the GPS latency
    (:func:`estimate_gps_latency`). Returns the config and what was found, with why."""
    if config.gps_latency_s is not None:
        return config, {"gps_latency_s": config.gps_latency_s, "gps_latency_source": "config"}
    est = estimate_gps_latency(log)
    if est is None:
        why = (
            "not observable from this log (it needs GPS course and a heading, at speed, in "
            "turns; an NMEA stream's fixes carry their own time)"
        )
        return config, {"gps_latency_s": None, "gps_latency_source": why}
    tuned = config.model_copy(update={"gps_latency_s": est.latency_s})
    return tuned, {
        "gps_latency_s": est.latency_s,
        "gps_latency_source": (
            f"estimated: GPS course against the heading over {est.fixes} fixes at speed, "
            f"residual {est.residual_deg:.2f}° (at 0 s: {est.residual_at_zero_deg:.2f}°)"
        ),
    }


def heading_offset_deg(
    log: LogData, window_s: float = 4.0, min_distance_m: float = 3.0
) -> float | None:
    """Median of (GPS course − attitude yaw) while moving: the IMU's yaw reference error.

    A value far from 0 means the heading source is not referenced to true north (a magnetic
    IMU without declination, a mis-mounted sensor); put it in ``ekf.heading_offset_deg``.
    """
    fixes = [
        m
        for m in log.messages
        if isinstance(m, GpsFix) and m.quality > 0 and math.isfinite(m.lat_deg)
    ]
    atts = [m for m in log.messages if isinstance(m, Attitude)]
    if len(fixes) < 3 or not atts:
        return None
    frame = LocalFrame(fixes[0].lat_deg, fixes[0].lon_deg)
    t = np.array([f.t_ns * 1e-9 for f in fixes])
    x, y = frame.from_wgs84([f.lon_deg for f in fixes], [f.lat_deg for f in fixes])
    ta = np.array([a.t_ns * 1e-9 for a in atts])
    yaw = np.unwrap([a.yaw_rad for a in atts])
    offsets = []
    j = 0
    for i in range(len(t)):
        while j < len(t) and t[j] - t[i] < window_s:
            j += 1
        if j >= len(t):
            break
        dx, dy = x[j] - x[i], y[j] - y[i]
        if math.hypot(dx, dy) >= min_distance_m:
            course = math.atan2(dy, dx)
            mid = float(np.interp((t[i] + t[j]) / 2, ta, yaw))
            offsets.append(math.degrees(math.remainder(course - mid, 2 * math.pi)))
    return float(np.median(offsets)) if offsets else None


LATENCY_MAX_S = 1.0
LATENCY_STEP_S = 0.01
LATENCY_MIN_SPEED_MPS = 2.0
LATENCY_MAX_RESIDUAL_DEG = 8.0
"""Above this robust RMS of (course − heading) the heading does not follow the course (a
copter, a crabbing plane): no latency is estimated from it."""


@dataclass(frozen=True)
class LatencyEstimate:
    latency_s: float
    heading_offset_deg: float
    residual_deg: float
    """Robust RMS of course − (heading + offset) at that latency."""
    residual_at_zero_deg: float
    fixes: int


def estimate_gps_latency(log: LogData) -> LatencyEstimate | None:
    """The GPS's latency from the log: the lag τ that best lines up the GPS course with the
    heading, course(t) ≈ heading(t − τ) + offset, over the fixes at speed (≥
    :data:`LATENCY_MIN_SPEED_MPS`) — in a turn a late fix's course lags the heading by τ·ψ̇.

    Returns None where the log cannot tell: no course or no heading, too few fixes at speed,
    no turns (the course does not change, τ is unobservable), or a heading that does not
    follow the course at all (residual above :data:`LATENCY_MAX_RESIDUAL_DEG`). An NMEA
    log's fixes carry their own UTC: their latency is 0 by construction (and None here).
    """
    fixes = [
        m
        for m in log.messages
        if isinstance(m, GpsFix)
        and m.quality > 0
        and m.course_deg is not None
        and m.speed_mps is not None
        and m.speed_mps >= LATENCY_MIN_SPEED_MPS
    ]
    atts = [m for m in log.messages if isinstance(m, Attitude)]
    if len(fixes) < 20 or len(atts) < 20:
        return None
    ta = np.array([a.t_ns * 1e-9 for a in atts])
    yaw = np.unwrap([a.yaw_rad for a in atts])
    tf = np.array([f.t_ns * 1e-9 for f in fixes])
    course = np.array([math.pi / 2 - math.radians(f.course_deg or 0.0) for f in fixes])
    inside = (tf - LATENCY_MAX_S > ta[0]) & (tf < ta[-1])
    tf, course = tf[inside], course[inside]
    if len(tf) < 20:
        return None
    # On a uniform 100 Hz grid, smoothed over 0.5 s (a centred mean keeps a steady turn as it
    # is): interpolating the raw samples would favour lags between them, where it averages two.
    grid = np.arange(ta[0], ta[-1], 0.01)
    width = 51
    smooth = np.convolve(np.interp(grid, ta, yaw), np.ones(width) / width, mode="valid")
    ta, yaw = grid[width // 2 : width // 2 + len(smooth)], smooth
    rate = np.gradient(yaw, ta)
    if float(np.percentile(np.abs(np.interp(tf, ta, rate)), 90)) < 0.05:
        return None  # no turns worth the name
    clip = math.radians(10.0)

    def cost(lag: float) -> tuple[float, float]:
        r = _wrap(course - np.interp(tf - lag, ta, yaw))
        off = math.atan2(float(np.sin(r).mean()), float(np.cos(r).mean()))
        d = _wrap(r - off)
        return float(np.sqrt(np.mean(np.minimum(d * d, clip * clip)))), off

    lags = np.arange(0.0, LATENCY_MAX_S + 1e-9, LATENCY_STEP_S)
    costs = [cost(float(lag)) for lag in lags]
    k = int(np.argmin([c for c, _o in costs]))
    best, off = costs[k]
    if math.degrees(best) > LATENCY_MAX_RESIDUAL_DEG:
        return None
    lag = float(lags[k])
    if 0 < k < len(lags) - 1:  # parabola through the neighbours
        c0, c1, c2 = costs[k - 1][0], best, costs[k + 1][0]
        den = c0 - 2 * c1 + c2
        if den > 0:
            lag += 0.5 * (c0 - c2) / den * LATENCY_STEP_S
    return LatencyEstimate(
        round(lag, 3),
        round(math.degrees(off), 2),
        round(math.degrees(best), 2),
        round(math.degrees(costs[0][0]), 2),
        len(tf),
    )


def _wrap(a: FloatArray) -> FloatArray:
    return np.asarray(np.pi - np.mod(np.pi - a, 2.0 * np.pi), dtype=float)
