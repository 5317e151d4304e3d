"""Slow, obvious reference implementations that the fast library code is checked against.

:func:`reference_cast` casts each ray as a shapely LineString and intersects it with every
wall, one ray at a time. It shares nothing with :mod:`facadebot.planning.raycast` but the
rules: first hit with t > ε, ties to the lower wall index, a wall lying along the ray does not
count. The benchmark imports it too, to measure the fast caster against it.
"""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import LineString, Point

T_EPS_M = 1e-6


def reference_cast(
    positions: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_rays: int, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(wall index or -1, distance or inf) for every (position, ray), shapely per ray."""
    walls = [LineString([a, b]) for a, b in zip(starts, ends, strict=True)]
    tree = shapely.STRtree(walls)
    n = len(positions)
    out_wall = np.full((n, n_rays), -1, dtype=np.int64)
    out_t = np.full((n, n_rays), np.inf)
    for i, q in enumerate(positions):
        origin = Point(q)
        for k in range(n_rays):
            phi = 2.0 * np.pi * k / n_rays
            ray = LineString([q, q + max_range_m * np.array([np.cos(phi), np.sin(phi)])])
            best_t, best_e = np.inf, -1
            for e in sorted(int(x) for x in tree.query(ray)):
                hit = ray.intersection(walls[e])
                if hit.is_empty or hit.geom_type != "Point":
                    continue  # no hit, or the wall lies along the ray
                t = origin.distance(hit)
                if t > T_EPS_M and t < best_t:
                    best_t, best_e = t, e
            out_wall[i, k] = best_e
            out_t[i, k] = best_t
    return out_wall, out_t


def bruteforce_cast(
    positions: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_rays: int, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The obvious vectorised method: every ray against every wall (n × rays × walls)."""
    phi = 2.0 * np.pi * np.arange(n_rays) / n_rays
    r = np.column_stack([np.cos(phi), np.sin(phi)])
    s = ends - starts
    out_wall = np.full((len(positions), n_rays), -1, dtype=np.int64)
    out_t = np.full((len(positions), n_rays), np.inf)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]  # (rays, walls)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, q in enumerate(positions):
            aq = starts - q
            t = (aq[None, :, 0] * s[None, :, 1] - aq[None, :, 1] * s[None, :, 0]) / denom
            u = (aq[None, :, 0] * r[:, None, 1] - aq[None, :, 1] * r[:, None, 0]) / denom
            t = np.where((t > T_EPS_M) & (t <= max_range_m) & (u >= 0) & (u <= 1), t, np.inf)
            best = np.argmin(t, axis=1)
            out_t[i] = t[np.arange(n_rays), best]
            out_wall[i] = np.where(np.isfinite(out_t[i]), best, -1)
    return out_wall, out_t
