"""Writing a :class:`~facadebot.planning.plan.Plan`: JSON, GeoJSON and a QGroundControl plan.

- ``plan.json``: parameters, the local frame, guards (local and WGS84, with their spans), the
  path (local metres and lon/lat), facade walls, every bucket (extent, wall, goodness,
  threshold), coverage, tour lengths, the GREEDY baseline and timings.
- ``plan.geojson``: the target, guards, the path and the buckets as lines coloured by how
  full they are (simplestyle ``stroke``), for QGIS or geojson.io.
- ``plan.plan``: a QGroundControl mission (file format version 1, mission version 2, the
  keys and types QGroundControl's ``MissionController``/``MissionItem`` loaders require) for
  a ground rover: the smoothed path as ``MAV_CMD_NAV_WAYPOINT`` items, and at each guard the
  camera work (see :func:`plan_to_qgc`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot import __version__

from .figures import PATH, TARGET, coverage_rgba
from .guards import Guard, Span
from .plan import Plan

FloatArray = npt.NDArray[np.float64]

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_CONDITION_DELAY = 112
MAV_CMD_DO_SET_ROI_LOCATION = 195
MAV_CMD_DO_SET_ROI_NONE = 197
MAV_CMD_IMAGE_START_CAPTURE = 2000
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_TYPE_GROUND_ROVER = 10
ALTITUDE_MODE_RELATIVE = 1
"""QGroundControl's ``AltitudeMode`` for altitudes relative to home (its enum: 1)."""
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
    """The buckets' colour scale of the figures (red empty → yellow → green full), as hex."""
    r, g, b, _ = coverage_rgba(fraction)
    return f"#{round(255 * r):02x}{round(255 * g):02x}{round(255 * b):02x}"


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
                "fill": TARGET,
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
                "stroke": PATH,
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
                    "marker-color": PATH,
                    "marker-size": "small",
                },
            }
        )
    return {"type": "FeatureCollection", "features": features}


def plan_to_qgc(
    plan: Plan,
    *,
    cruise_speed_mps: float = 1.0,
    settle_s: float = 2.0,
    capture_s: float = 3.0,
) -> dict[str, Any]:
    """A QGroundControl ``.plan`` for a rover: the path as waypoints, and at every guard, for
    each wall span it covers, a region of interest on the span's centre and a photo.

    At a guard the mission reads (ArduPilot runs the DO/CONDITION items that follow a NAV item
    while that NAV item runs, so each span gets its own NAV item at the guard, held long
    enough for the camera to turn and shoot):

    - ``NAV_WAYPOINT`` to the guard, no hold;
    - per span: ``NAV_WAYPOINT`` at the guard held ``settle_s + capture_s``, then
      ``DO_SET_ROI_LOCATION`` (the span's centre on the wall, at the height the guard's tilt
      aims at), ``CONDITION_DELAY`` ``settle_s`` (the gimbal turns), ``IMAGE_START_CAPTURE``
      (one photo);
    - ``DO_SET_ROI_NONE`` after the next waypoint: the camera faces forward while driving.

    Pan bearings reach the vehicle as ROI locations, which need no knowledge of the vehicle's
    heading or of the gimbal's angle convention."""
    items: list[dict[str, Any]] = []
    guards = {(round(g.x_m, 6), round(g.y_m, 6)): g for g in plan.guards}
    xy = _waypoints(plan, set(guards))
    lonlat = _lonlat(plan, xy)
    release_roi = False
    for (lon, lat), p in zip(lonlat, xy, strict=True):
        items.append(_item(MAV_CMD_NAV_WAYPOINT, [0, 0, 0, None, lat, lon, 0], located=True))
        if release_roi:
            items.append(_item(MAV_CMD_DO_SET_ROI_NONE, [0] * 7))
            release_roi = False
        guard = guards.get((round(float(p[0]), 6), round(float(p[1]), 6)))
        if guard is None:
            continue
        for span in guard.spans:
            items.append(
                _item(
                    MAV_CMD_NAV_WAYPOINT,
                    [settle_s + capture_s, 0, 0, None, lat, lon, 0],
                    located=True,
                )
            )
            roi_lon, roi_lat, roi_alt = _span_target(plan, guard, span)
            items.append(
                _item(
                    MAV_CMD_DO_SET_ROI_LOCATION,
                    [0, 0, 0, 0, roi_lat, roi_lon, roi_alt],
                    frame=MAV_FRAME_GLOBAL_RELATIVE_ALT,
                )
            )
            items.append(_item(MAV_CMD_CONDITION_DELAY, [settle_s, 0, 0, 0, 0, 0, 0]))
            # param1 camera id 0 (all), param2 interval 0, param3 one image, param4 0 (no seq).
            items.append(_item(MAV_CMD_IMAGE_START_CAPTURE, [0, 0, 1, 0, 0, 0, 0]))
            release_roi = True
    if release_roi:
        items.append(_item(MAV_CMD_DO_SET_ROI_NONE, [0] * 7))
    for seq, item in enumerate(items, start=1):
        item["doJumpId"] = seq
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
            "globalPlanAltitudeMode": ALTITUDE_MODE_RELATIVE,
            "hoverSpeed": 5,
            "items": items,
            "plannedHomePosition": [home[1], home[0], 0],
            "vehicleType": MAV_TYPE_GROUND_ROVER,
            "version": 2,
        },
        "rallyPoints": {"points": [], "version": 2},
        "version": 1,
    }


def _waypoints(plan: Plan, guards: set[tuple[float, float]]) -> FloatArray:
    """The smoothed path thinned to :data:`WAYPOINT_SPACING_M`, every guard and the end kept."""
    points: list[FloatArray] = []
    for p in plan.path:
        is_guard = (round(float(p[0]), 6), round(float(p[1]), 6)) in guards
        if not points or is_guard or float(np.hypot(*(p - points[-1]))) >= WAYPOINT_SPACING_M:
            points.append(p)
    if len(plan.path) and not np.array_equal(points[-1], plan.path[-1]):
        points.append(plan.path[-1])
    return np.array(points).reshape(-1, 2)


def _span_target(plan: Plan, guard: Guard, span: Span) -> tuple[float, float, float]:
    """(lon, lat, height above the guard in m) of the span's centre on its wall, at the height
    the guard's camera tilt aims at (capped at the wall's height)."""
    wall = next(w for w in plan.scene.walls if w.id == span.wall_id)
    direction = (wall.end - wall.start) / wall.length_m
    centre = wall.start + direction * (span.s0_m + span.s1_m) / 2.0
    distance = float(np.hypot(*(centre - guard.xy)))
    height = min(distance * float(np.tan(np.radians(guard.tilt_deg))), wall.height_m)
    ((lon, lat),) = _lonlat(plan, centre.reshape(1, 2))
    return lon, lat, round(height, 2)


def _item(
    command: int,
    params: list[float | None],
    *,
    frame: int = MAV_FRAME_MISSION,
    located: bool = False,
) -> dict[str, Any]:
    """One QGroundControl ``SimpleItem``. ``located``: a NAV item with a position, which also
    carries QGroundControl's altitude keys (relative to home, 0 m: the rover is on the ground).
    A ``None`` param is JSON null, which QGroundControl reads as NaN ("leave unchanged")."""
    item: dict[str, Any] = {
        "autoContinue": True,
        "command": command,
        "frame": MAV_FRAME_GLOBAL_RELATIVE_ALT if located else frame,
        "params": params,
        "type": "SimpleItem",
    }
    if located:
        item.update(AMSLAltAboveTerrain=None, Altitude=0, AltitudeMode=ALTITUDE_MODE_RELATIVE)
    return item
