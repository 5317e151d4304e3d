"""Where the next guard comes from: the online particle planner, or a greedy plan's tour.

Both sources answer the same three calls the daemon makes — :meth:`next_guard` from the
pose on arrival, :meth:`deposit` once a guard's frames are on disk, and :meth:`save` /
:meth:`restore` for a restart — over one :class:`~facadebot.planning.coverage.Coverage`:

- ``particle`` (``[planning] method = "particle"``): :class:`ParticlePlanner`, the paper's
  online planner, deciding guard by guard from where the robot is;
- ``greedy``: GOODNESSGREEDY's guards in the roadmap tour's order (the same plan
  ``facadebot plan`` writes), served one after the other from the guard nearest to where the
  robot is when the scan starts (the tour is a loop; it starts where the robot stands); a
  guard that would add less than ``particle_min_gain`` (others filled its buckets) is
  skipped, and the scan ends at ``coverage_target`` as the particle planner's does.

A wall's pass is over (:func:`walls_complete`, the daemon then tells the worker) when every
coverable bucket of it is full and — for a tour — no guard still to visit has a span on it;
the online planner cannot know its future guards, so it stops at the buckets, and the daemon
no longer captures spans of a wall whose pass is over (its buckets are full: they add
nothing, and they would start a second, partial pass).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from facadebot.config.schema import CameraSection, PlanningSection
from facadebot.planning.coverage import Coverage, buckets_fingerprint
from facadebot.planning.goodness import GoodnessParams, bucket_contributions, evaluate_rays
from facadebot.planning.guards import Guard
from facadebot.planning.plan import candidates, goodness_params, particle_planner, plan_scan
from facadebot.planning.scene import Scene, build_scene
from facadebot.world import World


class ScanSource(Protocol):
    scene: Scene
    coverage: Coverage

    def next_guard(self, pose: npt.ArrayLike) -> Guard | None: ...
    def deposit(self, guard: Guard) -> float: ...
    def save(self) -> dict[str, Any]: ...
    def restore(self, state: dict[str, Any]) -> None: ...


class TourSource:
    """A greedy plan's guards in tour order (see the module docstring)."""

    def __init__(
        self,
        scene: Scene,
        params: GoodnessParams,
        coverage: Coverage,
        guards: list[Guard],
        *,
        coverage_target: float = 1.0,
        min_gain: float = 1e-9,
    ) -> None:
        self.scene, self.params, self.coverage = scene, params, coverage
        self.tour = guards
        self.coverage_target = coverage_target
        self.min_gain = min_gain
        self.done: list[int] = []
        self.guards: list[Guard] = []

    def next_guard(self, pose: npt.ArrayLike) -> Guard | None:
        if not self.done and self.tour:  # the first guard: the tour begins nearest the robot
            here = np.asarray(pose, dtype=float).reshape(-1)[:2]
            first = int(np.argmin([np.hypot(*(g.xy - here)) for g in self.tour]))
            self.tour = self.tour[first:] + self.tour[:first]
        if self.coverage.fraction >= self.coverage_target:
            return None
        for i, guard in enumerate(self.tour):
            if i in self.done:
                continue
            rays = evaluate_rays(self.scene, guard.xy[None, :], self.params)
            gain = self.coverage.gain(bucket_contributions(rays, len(self.scene.buckets)))
            if float(gain[0]) >= self.min_gain:
                return guard
            self.done.append(i)  # others already filled (nearly all of) its buckets
        return None

    def deposit(self, guard: Guard) -> float:
        rays = evaluate_rays(self.scene, guard.xy[None, :], self.params)
        added = self.coverage.deposit(bucket_contributions(rays, len(self.scene.buckets))[0])
        self.done.append(self._index(guard))
        self.guards.append(guard)
        return added

    def remaining_walls(self) -> set[int]:
        """Walls a guard still to visit has a span on (their passes are not over yet)."""
        return {
            span.wall_id
            for i, guard in enumerate(self.tour)
            if i not in self.done
            for span in guard.spans
        }

    def skip(self, guard: Guard) -> None:
        """Never serve ``guard`` again (it could not be reached or captured)."""
        self.done.append(self._index(guard))

    def _index(self, guard: Guard) -> int:
        return next(i for i, g in enumerate(self.tour) if g.xy.tolist() == guard.xy.tolist())

    def save(self) -> dict[str, Any]:
        return {
            "coverage": self.coverage.to_dict(),
            "tour": [[g.x_m, g.y_m] for g in self.tour],
            "done": list(self.done),
        }

    def restore(self, state: dict[str, Any]) -> None:
        self.coverage = Coverage.from_dict(state["coverage"], self.scene.buckets)
        by_xy = {(g.x_m, g.y_m): g for g in self.tour}
        self.tour = [by_xy[(x, y)] for x, y in state["tour"]]
        self.done = [int(i) for i in state["done"]]
        self.guards = [self.tour[i] for i in self.done]


def build_source(
    world: World, planning: PlanningSection, camera: CameraSection
) -> tuple[ScanSource, GoodnessParams]:
    """The configured guard source for ``world``'s target, and its goodness parameters."""
    params = goodness_params(planning, camera)
    if planning.method == "greedy":
        plan = plan_scan(world, planning, camera, method="greedy", baseline=False)
        fresh = candidates(plan.scene, params, planning).coverage
        tour = TourSource(
            plan.scene,
            params,
            fresh,
            plan.guards,
            coverage_target=planning.coverage_target,
            min_gain=planning.particle_min_gain,
        )
        return tour, params
    scene = build_scene(
        world,
        d_max_m=planning.d_max_m,
        clearance_m=planning.clearance_m,
        bucket_width_m=planning.bucket_width_m,
    )
    return particle_planner(scene, params, candidates(scene, params, planning), planning), params


def walls_complete(scene: Scene, coverage: Coverage, source: object = None) -> set[int]:
    """Walls all of whose coverable buckets are full and that no guard still to visit of
    ``source`` (a tour) has a span on: their pass is complete."""
    remaining: set[int] = getattr(source, "remaining_walls", set)()
    out = set()
    full, coverable = coverage.full, coverage.coverable
    for wall in scene.walls:
        mask = scene.buckets.wall == wall.id
        if wall.id in remaining:
            continue
        if not (mask & coverable).any() or bool(full[mask & coverable].all()):
            out.add(wall.id)
    return out


def scene_fingerprint(scene: Scene, planning: PlanningSection) -> str:
    """The buckets' fingerprint and the planning method: a saved state fits only these."""
    return f"{buckets_fingerprint(scene.buckets)}-{planning.method}-{planning.seed}"


__all__ = ["ScanSource", "TourSource", "build_source", "scene_fingerprint", "walls_complete"]
