"""Casting panoramic rays from viewing positions into the building walls.

For positions Q (n × 2) and ``n_rays`` directions per position (ray k points at yaw
2πk / n_rays, ENU: 0 east, counter-clockwise), :func:`cast_rays` finds the first wall each ray
hits: its index, the distance ``t`` and the position ``u`` ∈ [0, 1] along the wall.

**Method: a 1-D z-buffer (angular rasterisation).** Seen from q, a wall segment ab covers the
angular interval between the bearings of a and b (the short way round, < π). Only the rays
inside that interval can hit it, and those rays certainly hit its supporting line inside the
segment, so for each (position, wall) pair we enumerate exactly those rays and compute
``t = ((a − q) × s) / (r × s)`` with s = b − a. Each ray keeps its smallest t. The work is the
sum over walls of the rays each subtends — a few rays for a distant wall — instead of
``n_rays × walls`` ray–segment tests for brute force; in the paper's setup that is 20–70×
less. Walls farther than ``max_range_m`` from q are skipped: they cannot hold a hit that
counts, nor hide one.

**Exact rules.**

- A hit needs t > :data:`T_EPS_M`; a position on a wall does not see that wall.
- A ray through a vertex shared by two walls hits both at (almost) the same t; the smaller
  computed t wins and an exact tie goes to the lower wall index, so the result is
  deterministic.
- A ray running along a wall (q on the wall's supporting line) does not hit that wall: the
  wall subtends no angle. It still stops at the first wall that crosses it.

**Memory.** Positions are processed in chunks of :data:`CHUNK_POSITIONS`. The peak is
O(chunk × walls) for the bearings (a few MB) plus O(pairs) for the enumerated (ray, wall)
pairs, about 16 bytes × 8 arrays per pair; :func:`cast_rays` sizes chunks so that the pairs of
one chunk stay under :data:`MAX_PAIRS` (≈ 200 MB at the default), whatever the scene.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

T_EPS_M = 1e-6
"""Hits closer than this to the ray's origin are ignored."""
ANGLE_PAD_RAD = 1e-12
"""Angular intervals are padded by this so a ray exactly through a vertex hits both walls."""
CHUNK_POSITIONS = 256
MAX_PAIRS = 1_500_000


@dataclass(frozen=True)
class RayHits:
    """First hits of ``n_rays`` rays from each of n positions; arrays are (n, n_rays).

    ``wall`` is the index of the wall hit, or -1 for no hit within range; ``t_m`` the distance
    (``inf`` without a hit); ``u`` the position along the wall from its start (0) to end (1).
    """

    wall: npt.NDArray[np.int32]
    t_m: FloatArray
    u: FloatArray
    directions: FloatArray
    """(n_rays, 2) unit direction of each ray."""


def ray_directions(n_rays: int) -> FloatArray:
    """Unit vectors at yaw 2πk / n_rays, k = 0 … n_rays − 1 (ENU, counter-clockwise from east)."""
    phi = 2.0 * np.pi * np.arange(n_rays) / n_rays
    return np.column_stack([np.cos(phi), np.sin(phi)])


def cast_rays(
    positions: npt.ArrayLike,
    wall_start: FloatArray,
    wall_end: FloatArray,
    n_rays: int,
    max_range_m: float,
) -> RayHits:
    """First wall hit by each ray from each position (see the module docstring)."""
    q = np.asarray(positions, dtype=float).reshape(-1, 2)
    n = len(q)
    dirs = ray_directions(n_rays)
    wall = np.full((n, n_rays), -1, dtype=np.int32)
    t_out = np.full((n, n_rays), np.inf)
    u_out = np.zeros((n, n_rays))
    if n == 0 or len(wall_start) == 0:
        return RayHits(wall, t_out, u_out, dirs)
    chunk = CHUNK_POSITIONS
    lo = 0
    while lo < n:
        hi = min(n, lo + chunk)
        done = _cast_chunk(
            q[lo:hi],
            wall_start,
            wall_end,
            dirs,
            max_range_m,
            wall[lo:hi],
            t_out[lo:hi],
            u_out[lo:hi],
        )
        if not done:  # too many pairs for one chunk: halve it and retry
            chunk = max(1, (hi - lo) // 2)
            continue
        lo = hi
    return RayHits(wall, t_out, u_out, dirs)


def _cast_chunk(
    q: FloatArray,
    a: FloatArray,
    b: FloatArray,
    dirs: FloatArray,
    max_range_m: float,
    wall_out: npt.NDArray[np.int32],
    t_out: FloatArray,
    u_out: FloatArray,
) -> bool:
    n, n_rays = len(q), len(dirs)
    dphi = 2.0 * np.pi / n_rays
    ax = a[None, :, 0] - q[:, None, 0]
    ay = a[None, :, 1] - q[:, None, 1]
    bx = b[None, :, 0] - q[:, None, 0]
    by = b[None, :, 1] - q[:, None, 1]
    sx, sy = (b - a)[:, 0], (b - a)[:, 1]
    cross_ab = ax * by - ay * bx  # > 0: a → b runs counter-clockwise as seen from q

    # Distance from q to each wall, to skip walls out of range.
    seg2 = sx * sx + sy * sy
    w = np.clip(-(ax * sx + ay * sy) / np.where(seg2 > 0, seg2, 1.0), 0.0, 1.0)
    dist2 = (ax + w * sx) ** 2 + (ay + w * sy) ** 2
    norm_ab = np.sqrt((ax * ax + ay * ay) * (bx * bx + by * by))
    useful = (dist2 <= max_range_m * max_range_m) & (np.abs(cross_ab) > 1e-12 * norm_ab)

    pos_idx, wall_idx = np.nonzero(useful)
    ang_a = np.arctan2(ay[pos_idx, wall_idx], ax[pos_idx, wall_idx])
    ang_b = np.arctan2(by[pos_idx, wall_idx], bx[pos_idx, wall_idx])
    ccw = cross_ab[pos_idx, wall_idx] > 0
    start = np.where(ccw, ang_a, ang_b)
    width = np.mod(np.where(ccw, ang_b - ang_a, ang_a - ang_b), 2.0 * np.pi)
    k_lo = np.ceil((start - ANGLE_PAD_RAD) / dphi).astype(np.int64)
    k_hi = np.floor((start + width + ANGLE_PAD_RAD) / dphi).astype(np.int64)
    count = np.maximum(k_hi - k_lo + 1, 0)
    total = int(count.sum())
    if total > MAX_PAIRS and n > 1:
        return False
    if total == 0:
        return True

    # Enumerate every (position, wall, ray) pair: ray k runs from k_lo to k_hi per pair.
    rep = np.repeat(np.arange(len(count)), count)
    offsets = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
    k = np.mod(k_lo[rep] + offsets, n_rays)
    p = pos_idx[rep]
    e = wall_idx[rep]
    rx, ry = dirs[k, 0], dirs[k, 1]
    denom = rx * sy[e] - ry * sx[e]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax[p, e] * sy[e] - ay[p, e] * sx[e]) / denom
    keep = (t > T_EPS_M) & (t <= max_range_m) & np.isfinite(t)
    p, e, k, t = p[keep], e[keep], k[keep], t[keep]

    key = p * n_rays + k
    best_t = np.full(n * n_rays, np.inf)
    np.minimum.at(best_t, key, t)
    winner = t == best_t[key]
    best_e = np.full(n * n_rays, np.iinfo(np.int64).max)
    np.minimum.at(best_e, key[winner], e[winner])
    hit = np.isfinite(best_t)
    flat_wall = wall_out.reshape(-1)
    flat_t = t_out.reshape(-1)
    flat_u = u_out.reshape(-1)
    idx = np.nonzero(hit)[0]
    he = best_e[idx]
    ht = best_t[idx]
    hp, hk = np.divmod(idx, n_rays)
    flat_wall[idx] = he.astype(np.int32)
    flat_t[idx] = ht
    px = q[hp, 0] + ht * dirs[hk, 0] - a[he, 0]
    py = q[hp, 1] + ht * dirs[hk, 1] - a[he, 1]
    flat_u[idx] = np.clip(
        (px * sx[he] + py * sy[he]) / np.where(seg2[he] > 0, seg2[he], 1.0), 0.0, 1.0
    )
    return True
