"""Planning a facade scan end to end: scene, candidates, guards, tour, smoothed path.

:func:`plan_scan` runs either method of the paper — GOODNESSGREEDY guards joined by the
roadmap tour (``greedy``), or the online particle planner simulated from a start position
(``particle``) — and returns a :class:`Plan` with everything the exports need. Stages report
to an optional ``progress(stage, done, total)`` callback; the library itself prints nothing.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.config import CameraSection, PlanningSection
from facadebot.errors import InputError
from facadebot.world.buildings import World

from .coverage import Coverage
from .goodness import GoodnessParams, bucket_contributions, evaluate_rays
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
    clock = time.perf_counter
    t_all = clock()

    t0 = clock()
    report("scene", 0, 1)
    params = goodness_params(planning, camera)
    scene = build_scene(
        world,
        d_max_m=planning.d_max_m,
        clearance_m=planning.clearance_m,
        bucket_width_m=planning.bucket_width_m,
    )
    timings["scene"] = clock() - t0

    t0 = clock()
    report("candidates", 0, 1)
    rng = np.random.default_rng(planning.seed)
    samples = stratified_samples(scene, planning.sample_spacing_m, rng)
    rays = evaluate_rays(scene, samples, params)
    contributions = bucket_contributions(rays, len(scene.buckets))
    coverage = Coverage.for_candidates(scene.buckets, contributions, planning.bucket_goodness)
    timings["candidates"] = clock() - t0

    steps: list[float] = []
    if method == "greedy":
        t0 = clock()
        report("guards", 0, 1)
        chosen = goodness_greedy(contributions, coverage, planning.coverage_target)
        guards = [
            make_guard(scene, params, samples[i], gain)
            for i, gain in zip(chosen.chosen, chosen.gains, strict=True)
        ]
        timings["guards"] = clock() - t0
        start_xy = None
    else:
        t0 = clock()
        start_xy = (
            np.asarray(start, float).reshape(2)
            if start is not None
            else samples[int(np.argmax(rays.position_goodness))]
        )
        if not scene.in_free_space(start_xy)[0]:
            raise InputError(
                f"start position ({start_xy[0]:.1f}, {start_xy[1]:.1f}) m is not in "
                "free space within d_max of the target"
            )
        planner = ParticlePlanner(
            scene,
            params,
            coverage,
            samples,
            contributions,
            ParticleParams(
                n_particles=planning.particles,
                variance_m2=planning.particle_variance_m2,
                min_gain=planning.particle_min_gain,
                max_widen=planning.particle_max_widen,
                coverage_target=planning.coverage_target,
            ),
            seed=planning.seed,
        )
        pose = start_xy
        limit = 4 * len(
            scene.buckets
        )  # a guard fills at least min_gain; this bound is never the stop
        while len(planner.guards) < limit:
            ts = clock()
            guard = planner.next_guard(pose)
            steps.append(clock() - ts)
            if guard is None:
                break
            planner.deposit(guard)
            pose = guard.xy
            report("guards", int(coverage.fraction * 1000), 1000)
        guards = planner.guards
        timings["guards"] = clock() - t0

    t0 = clock()
    report("tour", 0, 1)
    tour_lengths: dict[str, float] = {}
    if not guards:
        raise InputError(f"{world.target.label}: no position adds any goodness; nothing to plan")
    if method == "greedy":
        roadmap = build_roadmap(scene, np.array([g.xy for g in guards]))
        distances = roadmap.guard_distances()
        walk = mst_order(distances)
        improved = two_opt(walk, distances)
        tour_lengths = {
            "mst_walk_m": order_length(walk, distances),
            "two_opt_m": order_length(improved, distances),
        }
        order = improved if planning.tour == "2opt" else walk
        guards = [guards[i] for i in order]
        raw = tour_polyline(roadmap, order)
    else:
        assert start_xy is not None
        nodes = np.array([start_xy, *[g.xy for g in guards]])
        roadmap = build_roadmap(scene, nodes)
        sequence = list(range(len(nodes)))
        tour_lengths = {"sequence_m": order_length(sequence, roadmap.guard_distances())}
        raw = tour_polyline(roadmap, sequence)
    path, fallbacks = smooth_path(raw, scene.free)
    timings["tour"] = clock() - t0

    base: dict[str, Any] = {}
    if baseline:
        t0 = clock()
        report("baseline", 0, 1)
        base = binary_greedy_baseline(
            scene, planning, camera, samples, contributions, rays.position_goodness, guards
        )
        timings["baseline"] = clock() - t0
    timings["total"] = clock() - t_all
    return Plan(
        world,
        scene,
        method,
        planning,
        camera,
        params,
        samples,
        rays.position_goodness,
        guards,
        path,
        raw,
        coverage,
        start_xy,
        tour_lengths,
        fallbacks,
        base,
        timings,
        steps,
    )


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
