"""Planning a facade scan end to end: scene, candidates, guards, tour, smoothed path.

:func:`plan_scan` runs either method of the paper — GOODNESSGREEDY guards joined by the
roadmap tour (``greedy``), or the online particle planner simulated from a start position
(``particle``) — and returns a :class:`Plan` with everything the exports need. Stages report
to an optional ``progress(stage, done, total)`` callback; the library itself prints nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.config import CameraSection, PlanningSection
from facadebot.errors import InputError
from facadebot.world.buildings import World

from .coverage import Coverage
from .goodness import GoodnessParams, RayGoodness, bucket_contributions, evaluate_rays
from .greedy import goodness_greedy, stratified_samples
from .guards import Guard, make_guard
from .particle import ParticleParams, ParticlePlanner
from .scene import Scene, build_scene
from .tour import (
    build_roadmap,
    mst_order,
    order_length,
    polyline_length,
    smooth_path,
    tour_polyline,
    two_opt,
)

FloatArray = npt.NDArray[np.float64]
Progress = Callable[[str, int, int], None]


def goodness_params(
    planning: PlanningSection, camera: CameraSection, *, binary: bool = False
) -> GoodnessParams:
    return GoodnessParams(
        d_min_m=planning.d_min_m,
        d_max_m=planning.d_max_m,
        fov_h_deg=camera.fov_h_deg,
        fov_v_deg=camera.fov_v_deg,
        n_rays=planning.rays_per_position,
        binary=binary,
    )


@dataclass
class Plan:
    world: World
    scene: Scene
    method: str
    planning: PlanningSection
    camera: CameraSection
    params: GoodnessParams
    samples: FloatArray
    sample_goodness: FloatArray
    guards: list[Guard]
    path: FloatArray
    """Smoothed path, (k × 2) local metres, through the guards in visiting order."""
    path_raw: FloatArray
    coverage: Coverage
    start: FloatArray | None = None
    tour_lengths_m: dict[str, float] = field(default_factory=dict)
    spline_fallbacks: int = 0
    baseline: dict[str, Any] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    particle_steps_s: list[float] = field(default_factory=list)

    @property
    def path_length_m(self) -> float:
        return polyline_length(self.path)


def plan_scan(
    world: World,
    planning: PlanningSection,
    camera: CameraSection,
    *,
    method: str | None = None,
    start: npt.ArrayLike | None = None,
    baseline: bool = True,
    progress: Progress | None = None,
) -> Plan:
    """Plan the scan of ``world``'s target with ``method`` (default: the config's)."""
    method = method or planning.method
    if method not in ("greedy", "particle"):
        raise InputError(f"unknown planning method {method!r} (greedy or particle)")
    report = progress or (lambda stage, done, total: None)
    timings: dict[str, float] = {}
    t_all = time.perf_counter()

    with _timed(timings, "scene"):
        report("scene", 0, 1)
        params = goodness_params(planning, camera)
        scene = build_scene(
            world,
            d_max_m=planning.d_max_m,
            clearance_m=planning.clearance_m,
            bucket_width_m=planning.bucket_width_m,
        )
    with _timed(timings, "candidates"):
        report("candidates", 0, 1)
        cand = candidates(scene, params, planning)
    steps: list[float] = []
    start_xy: FloatArray | None = None
    with _timed(timings, "guards"):
        report("guards", 0, 1)
        if method == "greedy":
            guards = _greedy_guards(scene, params, cand, planning)
        else:
            start_xy = _start_position(scene, cand, start)
            guards = _particle_guards(scene, params, cand, planning, start_xy, steps, report)
    if not guards:
        raise InputError(f"{world.target.label}: no position adds any goodness; nothing to plan")
    with _timed(timings, "tour"):
        report("tour", 0, 1)
        if start_xy is None:
            guards, raw, tour_lengths = _greedy_tour(scene, guards, planning.tour)
        else:
            raw, tour_lengths = _sequence_tour(scene, start_xy, guards)
        path, fallbacks = smooth_path(raw, scene.free)
    base: dict[str, Any] = {}
    if baseline:
        with _timed(timings, "baseline"):
            report("baseline", 0, 1)
            base = binary_greedy_baseline(
                scene,
                planning,
                camera,
                cand.samples,
                cand.contributions,
                cand.rays.position_goodness,
                guards,
            )
    timings["total"] = time.perf_counter() - t_all
    return Plan(
        world=world,
        scene=scene,
        method=method,
        planning=planning,
        camera=camera,
        params=params,
        samples=cand.samples,
        sample_goodness=cand.rays.position_goodness,
        guards=guards,
        path=path,
        path_raw=raw,
        coverage=cand.coverage,
        start=start_xy,
        tour_lengths_m=tour_lengths,
        spline_fallbacks=fallbacks,
        baseline=base,
        timings_s=timings,
        particle_steps_s=steps,
    )


@contextmanager
def _timed(timings: dict[str, float], stage: str) -> Iterator[None]:
    t0 = time.perf_counter()
    try:
        yield
    finally:
        timings[stage] = time.perf_counter() - t0


@dataclass(frozen=True)
class Candidates:
    """The stratified candidate positions, their rays, what each gives every bucket, and the
    coverage those contributions are counted in (guards deposit into it)."""

    samples: FloatArray
    rays: RayGoodness
    contributions: npt.NDArray[np.float32]
    coverage: Coverage


def candidates(scene: Scene, params: GoodnessParams, planning: PlanningSection) -> Candidates:
    """One stratified candidate per ``sample_spacing_m`` cell, what each gives every bucket,
    and a fresh coverage over them (whose ``coverable`` says which buckets any can see)."""
    rng = np.random.default_rng(planning.seed)
    samples = stratified_samples(scene, planning.sample_spacing_m, rng)
    rays = evaluate_rays(scene, samples, params)
    contributions = bucket_contributions(rays, len(scene.buckets))
    coverage = Coverage.for_candidates(scene.buckets, contributions, planning.bucket_goodness)
    return Candidates(samples, rays, contributions, coverage)


def particle_planner(
    scene: Scene, params: GoodnessParams, cand: Candidates, planning: PlanningSection
) -> ParticlePlanner:
    """The online planner over ``cand`` with ``[planning]``'s particle settings (the daemon's
    and ``facadebot plan --method particle``'s)."""
    return ParticlePlanner(
        scene,
        params,
        cand.coverage,
        cand.samples,
        cand.contributions,
        ParticleParams(
            n_particles=planning.particles,
            variance_m2=planning.particle_variance_m2,
            min_gain=planning.particle_min_gain,
            max_widen=planning.particle_max_widen,
            coverage_target=planning.coverage_target,
        ),
        seed=planning.seed,
    )


def _greedy_guards(
    scene: Scene, params: GoodnessParams, cand: Candidates, planning: PlanningSection
) -> list[Guard]:
    chosen = goodness_greedy(cand.contributions, cand.coverage, planning.coverage_target)
    return [
        make_guard(scene, params, cand.samples[i], gain)
        for i, gain in zip(chosen.chosen, chosen.gains, strict=True)
    ]


def _start_position(scene: Scene, cand: Candidates, start: npt.ArrayLike | None) -> FloatArray:
    """The particle planner's start: ``start``, else the best candidate; in free space."""
    xy = (
        np.asarray(start, float).reshape(2)
        if start is not None
        else cand.samples[int(np.argmax(cand.rays.position_goodness))]
    )
    if not scene.in_free_space(xy)[0]:
        raise InputError(
            f"start position ({xy[0]:.1f}, {xy[1]:.1f}) m is not in "
            "free space within d_max of the target"
        )
    return xy


def _particle_guards(
    scene: Scene,
    params: GoodnessParams,
    cand: Candidates,
    planning: PlanningSection,
    start_xy: FloatArray,
    steps: list[float],
    report: Progress,
) -> list[Guard]:
    """The online planner run from ``start_xy`` as the robot would, each guard reached in turn
    (``steps``: the time of every ``next_guard`` call, appended)."""
    planner = particle_planner(scene, params, cand, planning)
    pose = start_xy
    # Every guard fills at least min_gain of some bucket, so the planner ends long before this
    # bound; it is there so that a planner bug cannot loop for ever.
    limit = 4 * len(scene.buckets)
    while len(planner.guards) < limit:
        t0 = time.perf_counter()
        guard = planner.next_guard(pose)
        steps.append(time.perf_counter() - t0)
        if guard is None:
            break
        planner.deposit(guard)
        pose = guard.xy
        report("guards", int(cand.coverage.fraction * 1000), 1000)
    return planner.guards


def _greedy_tour(
    scene: Scene, guards: list[Guard], tour: str
) -> tuple[list[Guard], FloatArray, dict[str, float]]:
    """The guards in visiting order (MST walk, or its 2-opt improvement), the roadmap path
    through them, and both tours' lengths."""
    roadmap = build_roadmap(scene, np.array([g.xy for g in guards]))
    distances = roadmap.guard_distances()
    walk = mst_order(distances)
    improved = two_opt(walk, distances)
    lengths = {
        "mst_walk_m": order_length(walk, distances),
        "two_opt_m": order_length(improved, distances),
    }
    order = improved if tour == "2opt" else walk
    return [guards[i] for i in order], tour_polyline(roadmap, order), lengths


def _sequence_tour(
    scene: Scene, start_xy: FloatArray, guards: list[Guard]
) -> tuple[FloatArray, dict[str, float]]:
    """The roadmap path from the start through the guards in the order they were chosen."""
    nodes = np.array([start_xy, *[g.xy for g in guards]])
    roadmap = build_roadmap(scene, nodes)
    sequence = list(range(len(nodes)))
    lengths = {"sequence_m": order_length(sequence, roadmap.guard_distances())}
    return tour_polyline(roadmap, sequence), lengths


def binary_greedy_baseline(
    scene: Scene,
    planning: PlanningSection,
    camera: CameraSection,
    samples: FloatArray,
    contributions: npt.NDArray[np.float32],
    sample_goodness: FloatArray,
    guards: list[Guard],
) -> dict[str, Any]:
    """The paper's binary GREEDY on the same candidates, and how its guards score by goodness.

    ``contributions`` and ``sample_goodness`` are the real-goodness values of ``samples``.
    """
    binary = goodness_params(planning, camera, binary=True)
    contrib_bin = bucket_contributions(evaluate_rays(scene, samples, binary), len(scene.buckets))
    cov_bin = Coverage.for_candidates(scene.buckets, contrib_bin, 1.0)
    chosen = goodness_greedy(contrib_bin, cov_bin, planning.coverage_target)
    cov_good = Coverage.for_candidates(scene.buckets, contributions, planning.bucket_goodness)
    for i in chosen.chosen:
        cov_good.deposit(contributions[i])
    return {
        "method": "GREEDY (binary visibility, every wall point seen once)",
        "guards": len(chosen.chosen),
        "binary_coverage": round(cov_bin.fraction, 4),
        "goodness_coverage": round(cov_good.fraction, 4),
        "mean_guard_goodness": round(float(np.mean(sample_goodness[chosen.chosen])), 4)
        if chosen.chosen
        else 0.0,
        "plan_mean_guard_goodness": round(float(np.mean([g.goodness for g in guards])), 4),
    }
