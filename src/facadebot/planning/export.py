"""Writing a :class:`~facadebot.planning.plan.Plan`: JSON, GeoJSON and a QGroundControl plan.

- ``plan.json``: parameters, the local frame, guards (local and WGS84, with their spans), the
  path (local metres and lon/lat), facade walls, every bucket (extent, wall, goodness,
  threshold), coverage, tour lengths, the GREEDY baseline and timings.
- ``plan.geojson``: the target, guards, the path and the buckets as lines coloured by how
  full they are (simplestyle ``stroke``), for QGIS or geojson.io.
- ``plan.plan``: a QGroundControl mission (file format version 1, mission version 2) for a
  ground rover: the smoothed path as ``MAV_CMD_NAV_WAYPOINT`` items, holding at each guard.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot import __version__

from .plan import Plan

FloatArray = npt.NDArray[np.float64]

MAV_CMD_NAV_WAYPOINT = 16
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_GROUND_ROVER = 10
WAYPOINT_SPACING_M = 2.0
"""The smoothed path is thinned to waypoints at least this far apart (guards always kept)."""


def _lonlat(plan: Plan, xy: FloatArray) -> list[list[float]]:
    if len(xy) == 0:
        return []
    lon, lat = plan.world.frame.to_wgs84(xy[:, 0], xy[:, 1])
    return [[round(float(a), 9), round(float(b), 9)] for a, b in zip(lon, lat, strict=True)]


def plan_to_json(plan: Plan) -> dict[str, Any]:
    """Everything about ``plan`` as ``plan.json`` holds it (see the module docstring)."""
    scene, cov = plan.scene, plan.coverage
    target = plan.world.target
    steps = np.array(plan.particle_steps_s) * 1000.0
    return {
        "facadebot_version": __version__,
        "method": plan.method,
        "world": {
            "file": str(plan.world.source),
            "target": {
                "id": target.ident,
                "name": target.name,
                "height_m": target.height_m,
                "height_source": target.height_source,
            },
            "frame": plan.world.frame.describe(),
        },
        "parameters": {
            "planning": plan.planning.model_dump(mode="json"),
            "camera": plan.camera.model_dump(mode="json"),
            "goodness": {
                "phi": "full vertical FOV, camera tilted up by phi/2",
                "tilt_deg": plan.params.tilt_deg,
                "tau_deg": plan.camera.fov_h_deg / 2.0,
            },
        },
        "start_m": None if plan.start is None else np.round(plan.start, 3).tolist(),
        "guards": [{"order": i, **g.to_dict()} for i, g in enumerate(plan.guards)],
        "path": _path_json(plan),
        "tour": {k: round(v, 3) for k, v in plan.tour_lengths_m.items()},
        "walls": _walls_json(plan),
        "buckets": _buckets_json(plan),
        "coverage": {
            "fraction": round(cov.fraction, 5),
            "target": plan.planning.coverage_target,
            "facade_length_m": round(scene.facade_length_m, 3),
            "coverable_length_m": round(float(cov.width_m[cov.coverable].sum()), 3),
            "uncoverable_length_m": round(cov.uncoverable_length_m, 3),
        },
        "candidates": len(plan.samples),
        "baseline": plan.baseline,
        "timings_s": {k: round(v, 4) for k, v in plan.timings_s.items()},
        "particle_step_ms": {
            "median": round(float(np.median(steps)), 3),
            "p95": round(float(np.percentile(steps, 95)), 3),
            "steps": len(steps),
        }
        if len(steps)
        else None,
    }


def _path_json(plan: Plan) -> dict[str, Any]:
    raw = plan.path_raw
    return {
        "local_m": np.round(plan.path, 3).tolist(),
        "lonlat": _lonlat(plan, plan.path),
        "length_m": round(plan.path_length_m, 3),
        "unsmoothed_length_m": round(float(np.hypot(*np.diff(raw, axis=0).T).sum()), 3)
        if len(raw) > 1
        else 0.0,
        "spline_fallbacks": plan.spline_fallbacks,
    }


def _walls_json(plan: Plan) -> list[dict[str, Any]]:
    scene = plan.scene
    return [
        {
            "id": w.id,
            "start_m": np.round(w.start, 3).tolist(),
            "end_m": np.round(w.end, 3).tolist(),
            "normal": np.round(w.normal, 6).tolist(),
            "length_m": round(w.length_m, 3),
            "lonlat": _lonlat(plan, np.array([w.start, w.end])),
            "height_m": round(w.height_m, 3),
            "buckets": scene.wall_buckets[w.id].count,
        }
        for w in scene.walls
    ]


def _buckets_json(plan: Plan) -> list[dict[str, Any]]:
    buckets, cov = plan.scene.buckets, plan.coverage
    return [
        {
            "index": b,
            "wall": int(buckets.wall[b]),
            "s0_m": round(float(buckets.s0_m[b]), 3),
            "s1_m": round(float(buckets.s1_m[b]), 3),
            "perimeter_start_m": round(float(buckets.p0_m[b]), 3),
            "perimeter_end_m": round(float(buckets.p1_m[b]), 3),
            "goodness": round(float(cov.total[b]), 4),
            "threshold": round(float(cov.threshold[b]), 4),
            "full": bool(cov.full[b]),
            "coverable": bool(cov.coverable[b]),
        }
        for b in range(len(buckets))
    ]


def _fill_color(fraction: float) -> str:
    """Red (empty) → yellow → green (full)."""
    f = min(max(fraction, 0.0), 1.0)
    r = round(255 * min(1.0, 2.0 * (1.0 - f)))
    g = round(255 * min(1.0, 2.0 * f))
    return f"#{r:02x}{g:02x}30"


def plan_to_geojson(plan: Plan) -> dict[str, Any]:
    from facadebot.world.buildings import feature_to_geojson

    frame = plan.world.frame
    target = plan.world.target
    features = [
        feature_to_geojson(
            frame,
            target.footprint,
            target.ident,
            {
                "role": "target",
                "name": target.name,
                "height": target.height_m,
                "fill": "#d64541",
                "fill-opacity": 0.4,
            },
        )
    ]
    cov, buckets = plan.coverage, plan.scene.buckets
    for b in range(len(buckets)):
        w = plan.scene.walls[int(buckets.wall[b])]
        direction = (w.end - w.start) / w.length_m
        ends = np.array(
            [w.start + direction * buckets.s0_m[b], w.start + direction * buckets.s1_m[b]]
        )
        ratio = float(cov.total[b] / cov.threshold[b]) if cov.threshold[b] > 0 else 0.0
        features.append(
            {
                "type": "Feature",
                "id": f"bucket/{b}",
                "geometry": {"type": "LineString", "coordinates": _lonlat(plan, ends)},
                "properties": {
                    "role": "bucket",
                    "wall": int(buckets.wall[b]),
                    "goodness": round(float(cov.total[b]), 4),
                    "threshold": round(float(cov.threshold[b]), 4),
                    "coverable": bool(cov.coverable[b]),
                    "stroke": _fill_color(ratio) if cov.coverable[b] else "#808080",
                    "stroke-width": 5,
                },
            }
        )
    features.append(
        {
            "type": "Feature",
            "id": "path",
            "geometry": {"type": "LineString", "coordinates": _lonlat(plan, plan.path)},
            "properties": {
                "role": "path",
                "length_m": round(plan.path_length_m, 2),
                "stroke": "#1f5fbf",
                "stroke-width": 2,
            },
        }
    )
    for i, g in enumerate(plan.guards):
        features.append(
            {
                "type": "Feature",
                "id": f"guard/{i}",
                "geometry": {
                    "type": "Point",
                    "coordinates": [round(g.lon_deg, 9), round(g.lat_deg, 9)],
                },
                "properties": {
                    "role": "guard",
                    "order": i,
                    "gain": round(g.gain, 4),
                    "goodness": round(g.goodness, 4),
                    "spans": len(g.spans),
                    "marker-color": "#1f5fbf",
                    "marker-size": "small",
                },
            }
        )
    return {"type": "FeatureCollection", "features": features}


def plan_to_qgc(
    plan: Plan, *, cruise_speed_mps: float = 1.0, guard_hold_s: float = 10.0
) -> dict[str, Any]:
    """A QGroundControl ``.plan``: the path as rover waypoints, a hold at every guard."""
    guards = {(round(g.x_m, 6), round(g.y_m, 6)) for g in plan.guards}
    points: list[tuple[FloatArray, bool]] = []
    for p in plan.path:
        is_guard = (round(float(p[0]), 6), round(float(p[1]), 6)) in guards
        if not points or is_guard or float(np.hypot(*(p - points[-1][0]))) >= WAYPOINT_SPACING_M:
            points.append((p, is_guard))
    if len(plan.path) and not np.array_equal(points[-1][0], plan.path[-1]):
        points.append((plan.path[-1], False))
    xy = np.array([p for p, _ in points]).reshape(-1, 2)
    lonlat = _lonlat(plan, xy)
    items = []
    for seq, ((lon, lat), (_, is_guard)) in enumerate(zip(lonlat, points, strict=True), start=1):
        items.append(
            {
                "AMSLAltAboveTerrain": None,
                "Altitude": 0,
                "AltitudeMode": 1,
                "autoContinue": True,
                "command": MAV_CMD_NAV_WAYPOINT,
                "doJumpId": seq,
                "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT,
                # param1 hold time [s], param2 acceptance radius (0: vehicle default), param3 pass
                # radius, param4 yaw (NaN, written as null: keep heading), then lat, lon, alt.
                "params": [guard_hold_s if is_guard else 0, 0, 0, None, lat, lon, 0],
                "type": "SimpleItem",
            }
        )
    home = (
        lonlat[0] if lonlat else [plan.world.frame.origin_lon_deg, plan.world.frame.origin_lat_deg]
    )
    return {
        "fileType": "Plan",
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "groundStation": "QGroundControl",
        "mission": {
            "cruiseSpeed": cruise_speed_mps,
            "firmwareType": MAV_AUTOPILOT_ARDUPILOTMEGA,
            "globalPlanAltitudeMode": 1,
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": [home[1], home[0], 0],
            "vehicleType": MAV_TYPE_GROUND_ROVER,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }
