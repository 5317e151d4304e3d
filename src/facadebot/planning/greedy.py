"""Candidate sampling and GOODNESSGREEDY guard selection (paper, section II.B).

Candidates are stratified-uniform: one uniformly random position in every
``spacing`` × ``spacing`` cell of the free space's bounding box, kept where it is free space
(outside every building grown by the clearance, within d_max of the target). Then,
repeatedly, the candidate that adds the most goodness to unfilled buckets becomes a guard,
until coverage reaches the target or no candidate adds anything. A chosen candidate is
never chosen again: a second capture from the same spot adds no new view.

The binary GREEDY baseline is the same loop over binary visibility (see
:mod:`facadebot.planning.goodness`), where every wall point must be seen once.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .coverage import Coverage
from .scene import Scene

FloatArray = npt.NDArray[np.float64]
MIN_GAIN = 1e-9


def stratified_samples(scene: Scene, spacing_m: float, rng: np.random.Generator) -> FloatArray:
    """One random position per ``spacing_m`` grid cell of free space (n × 2)."""
    if spacing_m <= 0:
        raise InputError(f"sample spacing must be positive (got {spacing_m})")
    x0, y0, x1, y1 = scene.free.bounds
    xs = np.arange(x0, x1, spacing_m)
    ys = np.arange(y0, y1, spacing_m)
    gx, gy = np.meshgrid(xs, ys)
    cells = np.column_stack([gx.ravel(), gy.ravel()])
    pts = cells + rng.uniform(0.0, spacing_m, size=cells.shape)
    inside = scene.in_free_space(pts)
    samples = pts[inside]
    if len(samples) == 0:
        raise InputError(
            f"{scene.world.target.label}: no free candidate position within "
            f"d_max = {scene.d_max_m:g} m (spacing {spacing_m:g} m)"
        )
    return np.asarray(samples, dtype=float)


@dataclass
class GreedyResult:
    chosen: list[int] = field(default_factory=list)
    """Candidate indices in the order they were chosen."""
    gains: list[float] = field(default_factory=list)
    coverage_after: list[float] = field(default_factory=list)


def goodness_greedy(
    contributions: npt.NDArray[np.float32],
    coverage: Coverage,
    coverage_target: float,
    max_guards: int | None = None,
) -> GreedyResult:
    """Choose guards among candidates until ``coverage_target`` or nothing adds more.

    ``coverage`` is updated in place with each guard's deposit.
    """
    result = GreedyResult()
    taken = np.zeros(len(contributions), dtype=bool)
    limit = max_guards if max_guards is not None else len(contributions)
    while len(result.chosen) < limit and coverage.fraction < coverage_target:
        gain = coverage.gain(contributions)
        gain[taken] = -np.inf
        best = int(np.argmax(gain))
        if not gain[best] > MIN_GAIN:
            break
        coverage.deposit(contributions[best])
        taken[best] = True
        result.chosen.append(best)
        result.gains.append(float(gain[best]))
        result.coverage_after.append(coverage.fraction)
    return result
