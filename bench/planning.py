"""Benchmark: view planning in the paper's setup, on the sample campus and real MIT targets.

Setup: 360 rays, 2 m buckets, φ = 30°, θ = 60°, one candidate per 5 × 5 m, d_min 1 m,
d_max 50 m, 300 particles with variance 150 m². For each scene, in the same run:

- ray–edge tests per second of the fast caster (angular z-buffer), of the obvious
  brute-force NumPy caster and of the per-ray shapely reference (tests/reference.py), counted
  as positions × rays × occluding edges so the figures compare, and the speed-ups;
- the greedy plan end to end as ``facadebot plan`` runs it (scene, candidates, guards, tour
  and the binary GREEDY baseline beside it; figures excluded), the world load before it, the
  command itself in a fresh process (imports, load, plan, exports, plan.png), and the
  particle planner's per-step time (median and p95);
- coverage, guards, tour length (MST walk and its 2-opt improvement), path length;
- peak traced memory of the greedy plan (tracemalloc: Python and NumPy allocations).

Run: ``make bench`` (or ``python bench/planning.py``); real targets need FACADEBOT_DATA.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import tracemalloc
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.reference

from tests.reference import bruteforce_cast, reference_cast

from benchutil import markdown_table, median_time
from facadebot.config import CameraSection, PlanningSection
from facadebot.planning.greedy import stratified_samples
from facadebot.planning.plan import plan_scan
from facadebot.planning.raycast import cast_rays
from facadebot.planning.scene import build_scene
from facadebot.world.buildings import World, build_world, load_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.sample import sample_world

N_RAYS = 360
D_MAX = 50.0


def scenes() -> list[tuple[str, Callable[[], World], list[str]]]:
    """(name, how to build its world, the ``facadebot plan`` arguments that plan the same)."""
    out: list[tuple[str, Callable[[], World], list[str]]] = [
        (
            "sample campus: Hall A",
            lambda: build_world(geojson_footprints(sample_world(0), "sample"), target="Hall A"),
            ["--target", "Hall A"],
        ),
    ]
    root = os.environ.get("FACADEBOT_DATA")
    mit = Path(root, "footprints", "mit_kendall_tech_square.osm") if root else None
    if mit is not None and mit.exists():
        for name, ident in (
            ("Draper Lab", "way/29716669"),
            ("Novartis", "way/29552462"),
            ("NE49", "way/29740162"),
        ):
            out.append(
                (
                    f"MIT: {name}",
                    lambda ident=ident: load_world(mit, target=ident),
                    [str(mit), "--target", ident],
                )
            )
    return out


def command_s(args: list[str], repeat: int = 3) -> float:
    """Median wall time of ``facadebot plan ARGS -o TMP`` as a user runs it: a fresh process
    (imports, world load, plan with its baseline, the exports and plan.png)."""
    exe = Path(sys.executable).with_name("facadebot")
    with tempfile.TemporaryDirectory() as tmp:

        def run() -> None:
            subprocess.run(
                [str(exe), "plan", *args, "-o", tmp, "--json"], check=True, capture_output=True
            )

        seconds, _ = median_time(run, repeat)
    return seconds


def bench_scene(name: str, make_world: Callable[[], World], args: list[str]) -> dict[str, Any]:
    load_s, world = median_time(make_world, 3)
    planning, camera = PlanningSection(), CameraSection()
    scene = build_scene(
        world,
        d_max_m=D_MAX,
        clearance_m=planning.clearance_m,
        bucket_width_m=planning.bucket_width_m,
    )
    samples = stratified_samples(scene, planning.sample_spacing_m, np.random.default_rng(0))
    edges = len(scene.edge_start)
    a, b = scene.edge_start, scene.edge_end
    fast_s, _ = median_time(lambda: cast_rays(samples, a, b, N_RAYS, D_MAX), 5)
    few = samples[: max(8, len(samples) // 40)]
    brute_s, _ = median_time(lambda: bruteforce_cast(few, a, b, N_RAYS, D_MAX), 3)
    one = samples[:2]
    ref_s, _ = median_time(lambda: reference_cast(one, a, b, N_RAYS, D_MAX), 1)
    fast_rate = len(samples) * N_RAYS * edges / fast_s
    brute_rate = len(few) * N_RAYS * edges / brute_s
    ref_rate = len(one) * N_RAYS * edges / ref_s

    # What `facadebot plan` runs: the greedy plan with the binary GREEDY baseline beside it.
    greedy_s, greedy = median_time(lambda: plan_scan(world, planning, camera, method="greedy"), 5)
    tracemalloc.start()
    plan_scan(world, planning, camera, method="greedy")
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    particle = plan_scan(world, planning, camera, method="particle", baseline=False)
    steps = np.array(particle.particle_steps_s) * 1000.0
    return {
        "scene": name,
        "candidates": len(samples),
        "edges": edges,
        "buckets": len(scene.buckets),
        "fast": fast_rate,
        "brute": brute_rate,
        "ref": ref_rate,
        "load_s": load_s,
        "greedy_s": greedy_s,
        "baseline_s": greedy.timings_s["baseline"],
        "command_s": command_s(args),
        "step_median_ms": float(np.median(steps)),
        "step_p95_ms": float(np.percentile(steps, 95)),
        "greedy_cov": greedy.coverage.fraction,
        "particle_cov": particle.coverage.fraction,
        "greedy_guards": len(greedy.guards),
        "particle_guards": len(particle.guards),
        "mst_m": greedy.tour_lengths_m["mst_walk_m"],
        "two_opt_m": greedy.tour_lengths_m["two_opt_m"],
        "path_m": greedy.path_length_m,
        "particle_path_m": particle.path_length_m,
        "peak_mib": peak / 2**20,
    }


def main() -> None:
    rows = [bench_scene(*scene) for scene in scenes()]
    print("## View planning, paper setup (360 rays, 2 m buckets, 5 m candidates, d 1–50 m)\n")
    header = ["scene", "candidates", "edges", "fast caster Mtests/s", "brute NumPy Mtests/s"]
    header += ["shapely ref Mtests/s", "fast / shapely", "fast / brute"]
    casts = [
        [
            r["scene"],
            str(r["candidates"]),
            str(r["edges"]),
            f"{r['fast'] / 1e6:.0f}",
            f"{r['brute'] / 1e6:.1f}",
            f"{r['ref'] / 1e6:.3f}",
            f"{r['fast'] / r['ref']:.0f}×",
            f"{r['fast'] / r['brute']:.0f}×",
        ]
        for r in rows
    ]
    print(markdown_table(header, casts))
    header = ["scene", "world load s", "greedy plan s (its baseline s)", "`facadebot plan` s"]
    header += ["particle step ms (median / p95)", "coverage greedy / particle"]
    header += ["guards greedy / particle", "tour MST walk m", "tour 2-opt m"]
    header += ["path m (greedy / particle)", "peak MiB"]
    plans = [
        [
            r["scene"],
            f"{r['load_s']:.3f}",
            f"{r['greedy_s']:.3f} ({r['baseline_s']:.3f})",
            f"{r['command_s']:.2f}",
            f"{r['step_median_ms']:.1f} / {r['step_p95_ms']:.1f}",
            f"{100 * r['greedy_cov']:.1f} % / {100 * r['particle_cov']:.1f} %",
            f"{r['greedy_guards']} / {r['particle_guards']}",
            f"{r['mst_m']:.0f}",
            f"{r['two_opt_m']:.0f}",
            f"{r['path_m']:.0f} / {r['particle_path_m']:.0f}",
            f"{r['peak_mib']:.0f}",
        ]
        for r in rows
    ]
    print()
    print(markdown_table(header, plans))
    print(
        "\ngreedy plan: plan_scan as `facadebot plan` calls it (scene, candidates, guards, tour "
        "and the binary GREEDY baseline), median of 5; `facadebot plan`: a fresh process "
        "(imports, world load, plan, exports, plan.png), median of 3"
    )
    if len(rows) == 1:
        print("\n(real MIT targets skipped: FACADEBOT_DATA/footprints not found)")


if __name__ == "__main__":
    main()
