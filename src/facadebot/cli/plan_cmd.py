"""``facadebot plan``: plan where to stand and how to drive to scan a building's facade."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.errors import InputError

from .common import EXIT_OK, HelpFormatter, StageProgress, output_dir, print_json, shows_progress
from .world_cmd import open_world, world_args, write_json

EPILOG = """\
examples:
  facadebot plan campus.geojson --target "Hall A" -o out/plan
  facadebot plan map.osm --target 29716669 --method particle --start -40,-60 -o out/draper
  facadebot plan --config config/tools.toml --figures -o out/plan

outputs in OUT/: plan.json (everything), plan.geojson (QGIS, geojson.io), plan.plan
(QGroundControl mission: waypoints, and at each guard a region of interest and a photo per
wall span), plan.png; with --figures also goodness_*.png. A re-run removes these files
from OUT/ first (and nothing else), so the folder never mixes two runs.
"""
OWNED = ("plan.json", "plan.geojson", "plan.plan", "plan.png", "goodness_*.png")
"""The files ``facadebot plan`` writes into its output folder (removed before a new run)."""


def register(commands: Any) -> None:
    plan = commands.add_parser(
        "plan",
        help="plan guards and a path to scan the target's facade",
        formatter_class=HelpFormatter,
        description="Choose viewing positions (guards) that see every wall of the target well, "
        "and a collision-free path through them: GOODNESSGREEDY with a roadmap "
        "tour, or the online particle planner.",
        epilog=EPILOG,
    )
    world_args(plan)
    plan.add_argument(
        "--method", choices=["greedy", "particle"], help="default: the config's (greedy)"
    )
    plan.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    plan.add_argument(
        "--start",
        metavar="X,Y",
        help="particle planner start, local metres (default: the best candidate)",
    )
    plan.add_argument("--seed", type=int, help="random seed (default: the config's, 0)")
    plan.add_argument(
        "--d-min-m",
        type=float,
        help="nearest useful distance to a wall, m (default: the config's, 1.0)",
    )
    plan.add_argument("--fov-h-deg", type=float, help="horizontal field of view θ")
    plan.add_argument("--fov-v-deg", type=float, help="vertical field of view φ")
    plan.add_argument(
        "--bucket-width-m",
        type=float,
        help="width of the wall stretches coverage is counted in, m (default: the config's, 2.0)",
    )
    plan.add_argument(
        "--sample-spacing-m",
        type=float,
        help="one candidate viewing position per cell of this side, m (default: the config's, 5.0)",
    )
    plan.add_argument(
        "--figures", action="store_true", help="also draw the goodness terms on a 1 m grid"
    )
    plan.add_argument("--json", action="store_true", help="print the plan's summary as JSON")
    plan.set_defaults(run=_plan)


def _plan(args: argparse.Namespace) -> int:
    from facadebot.planning.export import plan_to_geojson, plan_to_json, plan_to_qgc
    from facadebot.planning.figures import draw_goodness_terms, draw_plan
    from facadebot.planning.plan import plan_scan

    world, config = open_world(args)
    start = None
    if args.start is not None:
        try:
            start = np.array([float(v) for v in args.start.split(",")], dtype=float).reshape(2)
        except ValueError as err:
            raise InputError(f"--start: expected X,Y in local metres (got {args.start!r})") from err
    out = output_dir(args.output)  # a folder that cannot be made fails before the work
    with StageProgress("plan", enabled=shows_progress(args)) as progress:
        plan = plan_scan(world, config.planning, config.camera, start=start, progress=progress)
    output_dir(out, OWNED)  # the last run's files go only once this one has a plan to write
    summary = plan_to_json(plan)
    write_json(out / "plan.json", summary)
    write_json(out / "plan.geojson", plan_to_geojson(plan))
    write_json(out / "plan.plan", plan_to_qgc(plan))
    t0 = time.perf_counter()
    written = [
        out / "plan.json",
        out / "plan.geojson",
        out / "plan.plan",
        draw_plan(plan, out / "plan.png"),
    ]
    if args.figures:
        written += draw_goodness_terms(plan.scene, plan.params, out)
    figures_s = time.perf_counter() - t0
    brief = {
        "method": plan.method,
        "target": world.target.ident,
        "guards": len(plan.guards),
        "coverage": summary["coverage"],
        "path_length_m": summary["path"]["length_m"],
        "tour": summary["tour"],
        "timings_s": summary["timings_s"],
        "figures_s": round(figures_s, 3),
        "outputs": [str(p) for p in written],
    }
    if args.json:
        print_json(brief)
        return EXIT_OK
    cov = summary["coverage"]
    print(
        f"{plan.method} plan for {world.target.label}: {len(plan.guards)} guards, coverage "
        f"{100 * cov['fraction']:.1f} % of {cov['coverable_length_m']:.1f} m coverable facade "
        f"({cov['uncoverable_length_m']:.1f} m uncoverable), path {plan.path_length_m:.1f} m"
    )
    if "mst_walk_m" in plan.tour_lengths_m:
        print(
            f"tour: MST walk {plan.tour_lengths_m['mst_walk_m']:.1f} m, "
            f"2-opt {plan.tour_lengths_m['two_opt_m']:.1f} m (using {config.planning.tour})"
        )
    if plan.baseline:
        b = plan.baseline
        print(
            f"baseline GREEDY: {b['guards']} guards, {100 * b['goodness_coverage']:.1f} % coverage by "
            f"goodness (mean guard goodness {b['mean_guard_goodness']:.3f} vs {b['plan_mean_guard_goodness']:.3f})"
        )
    print(
        f"planned in {plan.timings_s['total']:.2f} s; wrote " + ", ".join(str(p) for p in written)
    )
    return EXIT_OK
