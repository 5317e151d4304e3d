"""Guards: where to stand and what to capture there.

A guard carries what the capture step needs: its position (local metres and WGS84), the
camera tilt the goodness assumed, and for each stretch of facade wall it sees well — a
*span*, one run of neighbouring scoring rays on one wall — the wall's id, the extent along
the wall, the pan direction to the span's centre (ENU yaw, and compass bearing), the span's
angular width and its mean goodness.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from .goodness import GoodnessParams, RayGoodness, evaluate_rays
from .scene import Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Span:
    wall_id: int
    s0_m: float
    """Extent along the wall, from the wall's start."""
    s1_m: float
    yaw_deg: float
    """Pan direction to the span's centre: ENU yaw (0 east, counter-clockwise)."""
    bearing_deg: float
    """The same direction as a compass bearing (0 north, clockwise)."""
    width_deg: float
    goodness: float
    """Mean Γ of the span's rays."""

    def to_dict(self) -> dict[str, Any]:
        return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in vars(self).items()}


@dataclass(frozen=True)
class Guard:
    x_m: float
    y_m: float
    lat_deg: float
    lon_deg: float
    gain: float
    """Goodness this guard added to unfilled buckets when it was chosen."""
    goodness: float
    """Γ(q): mean goodness over all rays."""
    tilt_deg: float
    spans: tuple[Span, ...]

    @property
    def xy(self) -> FloatArray:
        return np.array([self.x_m, self.y_m])

    def to_dict(self) -> dict[str, Any]:
        return {
            "x_m": round(self.x_m, 3),
            "y_m": round(self.y_m, 3),
            "lat": round(self.lat_deg, 9),
            "lon": round(self.lon_deg, 9),
            "gain": round(self.gain, 4),
            "goodness": round(self.goodness, 4),
            "tilt_deg": round(self.tilt_deg, 3),
            "spans": [s.to_dict() for s in self.spans],
        }


def make_guard(
    scene: Scene,
    params: GoodnessParams,
    xy: npt.ArrayLike,
    gain: float,
    rays: RayGoodness | None = None,
) -> Guard:
    """A :class:`Guard` at ``xy`` with its spans (rays are cast unless given for that one position)."""
    q = np.asarray(xy, dtype=float).reshape(2)
    if rays is None:
        rays = evaluate_rays(scene, q[None, :], params)
    lon, lat = scene.world.frame.to_wgs84(q[0], q[1])
    spans = _spans(scene, rays, params.n_rays)
    return Guard(
        float(q[0]),
        float(q[1]),
        float(lat),
        float(lon),
        float(gain),
        float(rays.position_goodness[0]),
        params.tilt_deg,
        spans,
    )


def _spans(scene: Scene, rays: RayGoodness, n_rays: int) -> tuple[Span, ...]:
    bucket = rays.bucket[0]
    scoring = np.nonzero((bucket >= 0) & (rays.goodness[0] > 0))[0]
    if len(scoring) == 0:
        return ()
    wall = scene.buckets.wall[bucket[scoring]]
    # Runs of consecutive ray indices on one wall; the circle wraps from n_rays - 1 to 0.
    breaks = np.nonzero((np.diff(scoring) != 1) | (np.diff(wall) != 0))[0] + 1
    runs = np.split(np.arange(len(scoring)), breaks)
    if len(runs) > 1 and scoring[0] == 0 and scoring[-1] == n_rays - 1 and wall[0] == wall[-1]:
        runs = [np.concatenate([runs[-1], runs[0]]), *runs[1:-1]]
    edge = rays.hits.wall[0]
    spans = []
    dphi = 360.0 / n_rays
    for run in runs:
        k = scoring[run]
        e = edge[k].astype(np.int64)
        length = np.hypot(*(scene.edge_end[e] - scene.edge_start[e]).T)
        s = scene.edge_offset_m[e] + rays.hits.u[0][k] * length
        angles = np.radians(k * dphi)
        yaw = math.degrees(math.atan2(float(np.sin(angles).sum()), float(np.cos(angles).sum())))
        spans.append(
            Span(
                wall_id=int(wall[run[0]]),
                s0_m=float(s.min()),
                s1_m=float(s.max()),
                yaw_deg=yaw % 360.0,
                bearing_deg=(90.0 - yaw) % 360.0,
                width_deg=len(k) * dphi,
                goodness=float(rays.goodness[0][k].mean()),
            )
        )
    return tuple(spans)
