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


def naive_criminisi(
    image: np.ndarray, target: np.ndarray, patch: int = 11, max_steps: int | None = None
) -> tuple[np.ndarray, int]:
    """Criminisi et al. written the straightforward NumPy way, as a speed baseline.

    Every step recomputes the front and all priorities over the whole image and scores every
    source patch of the image by a sliding-window SSD; same rules as the fast version.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    img = image.astype(np.float32).copy()
    target = target.copy()
    h = patch // 2
    rows, cols = target.shape
    source = ~target
    conf = source.astype(np.float32)
    windows_src = sliding_window_view(source, (patch, patch))
    valid_source = windows_src.all(axis=(2, 3))
    steps = 0
    while target.any() and (max_steps is None or steps < max_steps):
        known = ~target
        front = []
        for y, x in zip(*np.nonzero(target), strict=True):
            if known[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2].any():
                front.append((y, x))
        best_p, best_pri = None, -1.0
        gray = img.mean(axis=2)
        gy, gx = np.gradient(np.where(known, gray, 0.0))
        ny, nx = np.gradient(known.astype(np.float32))
        for y, x in front:
            y0, y1, x0, x1 = (
                max(0, y - h),
                min(rows, y + h + 1),
                max(0, x - h),
                min(cols, x + h + 1),
            )
            c = conf[y0:y1, x0:x1].sum() / patch**2
            n = np.hypot(nx[y, x], ny[y, x]) or 1.0
            d = abs(-gy[y, x] * nx[y, x] / n + gx[y, x] * ny[y, x] / n) / 255.0
            if c * (d + 1e-3) > best_pri:
                best_pri, best_p = c * (d + 1e-3), (y, x)
        assert best_p is not None
        py, px = min(max(best_p[0], h), rows - h - 1), min(max(best_p[1], h), cols - h - 1)
        tpl = img[py - h : py + h + 1, px - h : px + h + 1]
        msk = known[py - h : py + h + 1, px - h : px + h + 1]
        windows = sliding_window_view(img, (patch, patch, img.shape[2]))[:, :, 0]
        ssd = (((windows - tpl) ** 2) * msk[None, None, :, :, None]).sum(axis=(2, 3, 4))
        ssd[~valid_source] = np.inf
        qy, qx = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
        holes = ~msk
        img[py - h : py + h + 1, px - h : px + h + 1][holes] = img[
            qy : qy + patch, qx : qx + patch
        ][holes]
        conf[py - h : py + h + 1, px - h : px + h + 1][holes] = best_pri
        target[py - h : py + h + 1, px - h : px + h + 1] &= msk
        steps += 1
    return img, steps
