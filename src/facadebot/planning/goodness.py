"""The real-valued view goodness of the paper (section II.A) and what a view deposits.

For a ray from q in direction r that first hits wall point p (distance d, outward normal n):

    Γ(q, r) = LOS · RANGE · INCIDENCE · FORESHORTENING · FRAMING

- LOS: 1 if the first wall the ray hits belongs to the target;
- RANGE: 1 if d_min ≤ d ≤ d_max;
- INCIDENCE: 1 if the angle between −r and n is at most τ = θ/2 (θ the horizontal field of
  view), i.e. −r·n ≥ cos τ; a ray at exactly τ counts;
- FORESHORTENING: −r·n, 1 head-on and 0 at grazing;
- FRAMING: min(h′, h_B) / max(h′, h_B) with h′ = d·tan φ and h_B the target's height.

**Which φ.** We use the full vertical field of view φ. The paper derives h′ from a camera
whose top image row looks up at φ; for a camera with a horizontal optical axis that is the
half-angle, but then half of every image is ground. Our camera is a pan-*tilt* unit, so the
capture tilts it up by φ/2 (:data:`tilt_deg` of a guard): the wall's foot sits on the bottom
row and the top row looks up at φ, which is exactly h′ = d·tan φ. With φ = 30° framing peaks
at d = 1.73·h_B (26 m for a 15 m building), inside d_max.

Γ(q) is the mean of Γ(q, r) over the ``n_rays`` rays (the full circle: the camera pans).

**Deposits and the bucket normalisation.** Uniform rays hit a near wall more densely than a
far one: a wall element of length dl at distance d and incidence α receives
(n_rays / 2π)·cos α·dl / d rays, so plain sums of Γ per bucket would favour near, head-on
views a second time (foreshortening is already in Γ) and add a 1/d bias. Each ray therefore
deposits Γ·ℓ / b into its bucket, where ℓ = d·Δφ / cos α is the length of wall its angular
slice Δφ = 2π / n_rays covers and b the bucket's width. A bucket then collects, per view,
the mean goodness with which that view sees it, independent of how many rays fell on it; a
bucket fully seen at goodness g from one guard holds g. The binary GREEDY baseline deposits
ℓ / b per visible ray (the fraction of the bucket seen).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .raycast import RayHits, cast_rays
from .scene import Scene

FloatArray = npt.NDArray[np.float64]
INCIDENCE_TOL = 1e-12
"""Slack on cos τ so a ray at exactly τ passes the incidence test despite rounding."""


@dataclass(frozen=True)
class GoodnessParams:
    """Camera and range parameters of the goodness function."""

    d_min_m: float = 1.0
    d_max_m: float = 50.0
    fov_h_deg: float = 60.0
    fov_v_deg: float = 30.0
    n_rays: int = 360
    binary: bool = False
    """GREEDY's binary visibility (LOS · RANGE · INCIDENCE) instead of the real goodness."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.d_min_m < self.d_max_m:
            raise InputError(
                f"d_min_m must be at least 0 and less than d_max_m "
                f"(got {self.d_min_m} and {self.d_max_m})"
            )
        for name, value in (("fov_h_deg", self.fov_h_deg), ("fov_v_deg", self.fov_v_deg)):
            if not 0.0 < value < 180.0:
                raise InputError(f"{name} must be in (0, 180) degrees (got {value})")
        if self.n_rays < 8:
            raise InputError(f"n_rays must be at least 8 (got {self.n_rays})")

    @property
    def cos_tau(self) -> float:
        return math.cos(math.radians(self.fov_h_deg / 2.0))

    @property
    def tan_phi(self) -> float:
        return math.tan(math.radians(self.fov_v_deg))

    @property
    def tilt_deg(self) -> float:
        """Camera tilt above the horizon that makes the framing term hold (φ/2)."""
        return self.fov_v_deg / 2.0


@dataclass(frozen=True)
class RayGoodness:
    """Per-ray results for n positions; arrays are (n, n_rays)."""

    hits: RayHits
    goodness: FloatArray
    """Γ(q, r); 0 where the ray does not score."""
    bucket: npt.NDArray[np.int64]
    """Bucket hit, or -1 where the ray does not score."""
    deposit: FloatArray
    """What the ray adds to its bucket (Γ·ℓ/b, or ℓ/b for binary visibility)."""
    foreshortening: FloatArray
    framing: FloatArray

    @property
    def position_goodness(self) -> FloatArray:
        """Γ(q): the mean goodness over each position's rays."""
        return np.asarray(self.goodness.mean(axis=1), dtype=float)


def evaluate_rays(scene: Scene, positions: npt.ArrayLike, params: GoodnessParams) -> RayGoodness:
    """Cast every ray from every position and score it (see the module docstring)."""
    hits = cast_rays(positions, scene.edge_start, scene.edge_end, params.n_rays, params.d_max_m)
    return score_hits(scene, hits, params)


def score_hits(scene: Scene, hits: RayHits, params: GoodnessParams) -> RayGoodness:
    shape = hits.wall.shape
    wall = hits.wall.reshape(-1).astype(np.int64)
    t = hits.t_m.reshape(-1)
    u = hits.u.reshape(-1)
    n_rays = shape[1] if len(shape) == 2 else params.n_rays
    r = np.tile(hits.directions, (shape[0], 1))
    hit = wall >= 0
    safe = np.where(hit, wall, 0)
    on_target = hit & (scene.edge_wall[safe] >= 0)
    cos_inc = -np.einsum("ij,ij->i", r, scene.edge_normal[safe])
    ok = (
        on_target
        & (t >= params.d_min_m)
        & (t <= params.d_max_m)
        & (cos_inc >= params.cos_tau - INCIDENCE_TOL)
    )
    fore = np.where(ok, np.clip(cos_inc, 0.0, 1.0), 0.0)
    h_top = np.where(ok, t, 0.0) * params.tan_phi
    h_b = scene.target_height_m
    framing = np.where(ok, np.minimum(h_top, h_b) / np.maximum(np.maximum(h_top, h_b), 1e-12), 0.0)
    goodness = np.where(ok, 1.0, 0.0) if params.binary else fore * framing
    bucket = np.full(len(wall), -1, dtype=np.int64)
    idx = np.nonzero(ok)[0]
    if len(idx):
        bucket[idx] = scene.bucket_of(wall[idx], u[idx])
    dphi = 2.0 * np.pi / n_rays
    width = scene.buckets.width_m
    ell = np.zeros(len(wall))
    ell[idx] = t[idx] * dphi / np.maximum(cos_inc[idx], 1e-9)
    deposit = np.zeros(len(wall))
    deposit[idx] = goodness[idx] * ell[idx] / width[bucket[idx]]
    return RayGoodness(
        hits=hits,
        goodness=goodness.reshape(shape),
        bucket=bucket.reshape(shape),
        deposit=deposit.reshape(shape),
        foreshortening=fore.reshape(shape),
        framing=framing.reshape(shape),
    )


def bucket_contributions(rays: RayGoodness, n_buckets: int) -> npt.NDArray[np.float32]:
    """(n positions × n buckets): what each position would deposit into each bucket."""
    n = rays.bucket.shape[0]
    flat_bucket = rays.bucket.reshape(-1)
    rows = np.repeat(np.arange(n), rays.bucket.shape[1])
    keep = flat_bucket >= 0
    key = rows[keep] * n_buckets + flat_bucket[keep]
    out = np.bincount(key, weights=rays.deposit.reshape(-1)[keep], minlength=n * n_buckets)
    return out.reshape(n, n_buckets).astype(np.float32)
