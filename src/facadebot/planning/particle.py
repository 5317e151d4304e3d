"""The online, particle-filter-like planner (paper, section II.C.2).

From the robot's position, :meth:`ParticlePlanner.next_guard` draws N particles from an
isotropic 2-D Gaussian around it (variance ``variance_m2`` per axis), keeps those in free
space, scores each by the goodness it would add to unfilled buckets, and returns the best as
the next guard. The caller captures there and calls :meth:`deposit`.

**Stalls.** When the best particle of a round adds less than ``min_gain`` (buckets around
the robot are full), the spread is widened by ``widen_factor`` and the round repeated, up
to ``max_widen`` times; then the planner falls back to the offline candidate that
contributes most to the unfilled bucket nearest the robot. The spread returns to its base
value after every useful round. When coverage reaches the target, or no candidate anywhere
can add anything, :meth:`next_guard` returns ``None``: the scan is complete.

The planner is deterministic under its seed; :meth:`save` and :meth:`restore` carry the
coverage, the guards so far and the random generator's state, so a restarted daemon resumes
the same scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .coverage import Coverage
from .goodness import GoodnessParams, bucket_contributions, evaluate_rays
from .guards import Guard, make_guard
from .scene import Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class ParticleParams:
    n_particles: int = 300
    variance_m2: float = 150.0
    min_gain: float = 0.05
    """A round whose best particle adds less than this (bucket-goodness units) is a stall."""
    widen_factor: float = 1.5
    """The standard deviation grows by this factor per stalled round."""
    max_widen: int = 4
    coverage_target: float = 0.97

    def __post_init__(self) -> None:
        if self.n_particles < 1:
            raise InputError(f"n_particles must be at least 1 (got {self.n_particles})")
        if self.variance_m2 <= 0:
            raise InputError(f"particle variance must be positive (got {self.variance_m2})")


@dataclass
class StepInfo:
    """What the last :meth:`ParticlePlanner.next_guard` call did."""

    rounds: int = 0
    particles_free: int = 0
    fallback: bool = False
    sigma_m: float = 0.0


class ParticlePlanner:
    """Chooses guards one at a time around the robot (see the module docstring)."""

    def __init__(
        self,
        scene: Scene,
        params: GoodnessParams,
        coverage: Coverage,
        candidates: FloatArray,
        candidate_contributions: npt.NDArray[np.float32],
        particle: ParticleParams | None = None,
        seed: int = 0,
    ) -> None:
        self.scene = scene
        self.params = params
        self.coverage = coverage
        self.candidates = np.asarray(candidates, dtype=float)
        self.candidate_contributions = candidate_contributions
        self.particle = particle or ParticleParams()
        self.rng = np.random.default_rng(seed)
        self.guards: list[Guard] = []
        self.last = StepInfo()

    @property
    def complete(self) -> bool:
        if self.coverage.fraction >= self.particle.coverage_target:
            return True
        return bool(self.coverage.gain(self.candidate_contributions).max(initial=0.0) <= 1e-9)

    def next_guard(self, pose: npt.ArrayLike) -> Guard | None:
        """The next guard to drive to from ``pose`` (x_m, y_m[, yaw]), or ``None`` when done."""
        if self.complete:
            return None
        centre = np.asarray(pose, dtype=float).reshape(-1)[:2]
        sigma = float(np.sqrt(self.particle.variance_m2))
        info = StepInfo()
        for _round in range(self.particle.max_widen + 1):
            info.rounds += 1
            info.sigma_m = sigma
            pts = centre + self.rng.normal(0.0, sigma, size=(self.particle.n_particles, 2))
            pts = pts[self.scene.in_free_space(pts)]
            info.particles_free = len(pts)
            if len(pts):
                rays = evaluate_rays(self.scene, pts, self.params)
                gain = self.coverage.gain(bucket_contributions(rays, len(self.scene.buckets)))
                best = int(np.argmax(gain))
                if gain[best] >= self.particle.min_gain:
                    self.last = info
                    return make_guard(self.scene, self.params, pts[best], float(gain[best]))
            sigma *= self.particle.widen_factor
        info.fallback = True
        self.last = info
        return self._fallback(centre)

    def _fallback(self, centre: FloatArray) -> Guard | None:
        """The offline candidate best for the unfilled bucket nearest ``centre``."""
        open_buckets = np.nonzero(self.coverage.coverable & ~self.coverage.full)[0]
        gains = self.coverage.gain(self.candidate_contributions)
        if len(open_buckets) == 0 or gains.max(initial=0.0) <= 1e-9:
            return None
        centres = self.scene.buckets.center[open_buckets]
        order = open_buckets[np.argsort(np.hypot(*(centres - centre).T), kind="stable")]
        for b in order:
            column = np.where(gains > 1e-9, self.candidate_contributions[:, b], -1.0)
            best = int(np.argmax(column))
            if column[best] > 0:
                return make_guard(
                    self.scene, self.params, self.candidates[best], float(gains[best])
                )
        best = int(np.argmax(gains))
        return make_guard(self.scene, self.params, self.candidates[best], float(gains[best]))

    def deposit(self, guard: Guard) -> float:
        """Record a capture at ``guard``: its rays fill the buckets. Returns what was added."""
        rays = evaluate_rays(self.scene, guard.xy[None, :], self.params)
        added = self.coverage.deposit(bucket_contributions(rays, len(self.scene.buckets))[0])
        self.guards.append(guard)
        return added

    # ----------------------------------------------------------------------- persistence

    def save(self) -> dict[str, Any]:
        """Everything needed to resume: coverage, guards so far, the generator's state."""
        return {
            "coverage": self.coverage.to_dict(),
            "rng": self.rng.bit_generator.state,
            "guards": [[g.x_m, g.y_m, g.gain] for g in self.guards],
        }

    def restore(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`save` output (for the same scene and parameters)."""
        self.coverage = Coverage.from_dict(state["coverage"], self.scene.buckets)
        self.rng.bit_generator.state = state["rng"]
        self.guards = [
            make_guard(self.scene, self.params, (x, y), gain) for x, y, gain in state["guards"]
        ]
