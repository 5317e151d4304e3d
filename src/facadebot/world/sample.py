"""A generated campus block, so the demo and the tests have a world without any download.

The block is made procedurally from a seed, in metres, and written as WGS84 GeoJSON exactly as
a user's footprint file would be. It holds what a real site has:

- the target, "Hall A": a courtyard building open to the north (a U), about 300 m of
  perimeter, with a ``height`` tag;
- "Annex B", touching the target's east wall (the two share nodes, as in OSM data), so the
  shared stretch of wall is not facade;
- a library to the south, a lab to the west and a pavilion inside the courtyard, all close
  enough to occlude; a bike shed 0.8 m from the west wing (a gap no robot passes);
- a tower with no height tag (it gets the configured default) and a gym beyond d_max.

It is not a real place; the coordinates only look like one.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import shapely
from shapely.geometry import Polygon

from .buildings import feature_to_geojson
from .local_frame import LocalFrame

SAMPLE_ORIGIN = (47.40825, 8.50780)
"""(lat_deg, lon_deg) the sample campus is centred on."""


def _rect(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


Ring = list[tuple[float, float]]


def sample_world(seed: int = 0) -> dict[str, Any]:
    """The sample campus as a GeoJSON FeatureCollection (WGS84 lon/lat)."""
    rng = np.random.default_rng(seed)
    buildings = _campus(rng)
    angle_deg = 17.0 + float(rng.uniform(-5.0, 5.0))
    c, s = math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg))
    frame = LocalFrame(*SAMPLE_ORIGIN)
    features = []
    for ident, ring, props in buildings:
        xy = np.asarray(ring, dtype=float)
        rotated = np.column_stack([c * xy[:, 0] - s * xy[:, 1], s * xy[:, 0] + c * xy[:, 1]])
        features.append(feature_to_geojson(frame, Polygon(rotated), ident, props))
    return {
        "type": "FeatureCollection",
        "name": f"facadebot sample campus (seed {seed})",
        "features": features,
    }


def _campus(rng: np.random.Generator) -> list[tuple[str, Ring, dict[str, Any]]]:
    """The campus's buildings (id, ring in metres before the campus is rotated, OSM tags),
    their sizes and gaps varied by ``rng``."""

    def jitter(value: float, rel: float = 0.08) -> float:
        return round(float(value * rng.uniform(1.0 - rel, 1.0 + rel)), 2)

    w, h = jitter(72.0), jitter(54.0)  # outer width (east-west) and depth of Hall A
    cw, cd = jitter(30.0), jitter(32.0)  # courtyard width and depth, open to the north
    ay0, ay1 = -h / 2 + jitter(6.0), -h / 2 + jitter(26.0)  # where Annex B meets the east wall
    hall_a = [
        (-w / 2, -h / 2),
        (w / 2, -h / 2),
        (w / 2, ay0),
        (w / 2, ay1),  # shared nodes with Annex B
        (w / 2, h / 2),
        (cw / 2, h / 2),
        (cw / 2, h / 2 - cd),
        (-cw / 2, h / 2 - cd),
        (-cw / 2, h / 2),
        (-w / 2, h / 2),
    ]
    annex_w = jitter(16.0)
    lab_cx, lab_cy = -w / 2 - jitter(15.0) - 9.0, jitter(4.0, 0.5)
    lab = shapely.affinity.rotate(
        Polygon(_rect(lab_cx - 9, lab_cy - 20, lab_cx + 9, lab_cy + 20)),
        jitter(8.0, 0.5),
        origin="centroid",
    )
    pav_y = h / 2 - cd + jitter(10.0, 0.2)
    gap_lib = jitter(12.0)
    buildings: list[tuple[str, Ring, dict[str, Any]]] = [
        ("sample/hall-a", hall_a, {"name": "Hall A", "building": "university", "height": "18"}),
        (
            "sample/annex-b",
            _rect(w / 2, ay0, w / 2 + annex_w, ay1),
            {"name": "Annex B", "building": "university", "building:levels": "3"},
        ),
        (
            "sample/library",
            _rect(-30.0, -h / 2 - gap_lib - 18.0, 25.0, -h / 2 - gap_lib),
            {"name": "Library", "building": "library", "height": "24 m"},
        ),
        (
            "sample/lab",
            [tuple(c) for c in np.asarray(lab.exterior.coords)[:-1]],
            {"name": "Lab C", "building": "university", "building:levels": "5"},
        ),
        (
            "sample/pavilion",
            _rect(-4.0, pav_y, 4.0, pav_y + 6.0),
            {"name": "Pavilion", "building": "pavilion", "height": "4"},
        ),
        (
            "sample/bike-shed",
            _rect(-w / 2 - 0.8 - 3.0, -10.0, -w / 2 - 0.8, 6.0),
            {"name": "Bike shed", "building": "shed", "height": "2.5"},
        ),
        (
            "sample/tower",
            _rect(-w / 2 - 16.0, h / 2 + 9.0, -w / 2 - 6.0, h / 2 + 19.0),
            {"name": "Tower", "building": "yes"},
        ),
        (
            "sample/gym",
            _rect(w / 2 + 60.0, h / 2 + 50.0, w / 2 + 90.0, h / 2 + 70.0),
            {"name": "Gym", "building": "sports_hall", "building:levels": "2"},
        ),
    ]
    return buildings
