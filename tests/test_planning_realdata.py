"""Planning the scan of real MIT buildings (FACADEBOT_DATA/footprints)."""

from __future__ import annotations

from pathlib import Path

import pytest

from facadebot.config import CameraSection, PlanningSection
from facadebot.planning.plan import plan_scan
from facadebot.world.buildings import load_world

from .test_planning import assert_path_is_free

TARGETS = {"Draper Lab": "way/29716669", "Novartis": "way/29552462", "NE49": "way/29740162"}


@pytest.mark.parametrize("name", list(TARGETS))
@pytest.mark.parametrize(("method", "minimum"), [("greedy", 0.99), ("particle", 0.97)])
def test_real_targets_are_covered_by_a_free_path(
    mit_osm: Path, name: str, method: str, minimum: float
) -> None:
    world = load_world(mit_osm, target=TARGETS[name])
    planning = PlanningSection()
    plan = plan_scan(world, planning, CameraSection(), method=method, baseline=False)
    assert plan.coverage.fraction >= minimum
    assert_path_is_free(plan.path, world, planning.clearance_m)
    assert len(plan.samples) > 400
    if method == "greedy":
        assert plan.tour_lengths_m["two_opt_m"] <= plan.tour_lengths_m["mst_walk_m"]
