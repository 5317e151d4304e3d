"""The simulated world: generated facades, buildings in 3-D, truth textures, scenarios."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely.geometry import Point

from facadebot.cli.sim_cmd import SCENARIO_NAMES
from facadebot.errors import InputError
from facadebot.sim.control import FAULTS
from facadebot.sim.facade_texture import facade_style, facade_texture
from facadebot.sim.scenarios import (
    PULL_WITHIN_M,
    SCENARIOS,
    ScenarioEvent,
    place_occluders,
    scenario,
)
from facadebot.world import facade_walls

from .sim_worlds import box_scene, campus, campus_scene


def texture(
    seed: int, length_m: float = 30.0, height_m: float = 12.0, m: float = 0.02
) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return facade_texture(length_m, height_m, m, facade_style(rng), rng)


def test_a_facade_texture_has_the_wall_size_at_its_scale_and_the_same_seed_gives_the_same_wall() -> (
    None
):
    a = texture(3)
    assert a.shape == (600, 1500, 3)
    assert a.dtype == np.uint8
    assert np.array_equal(a, texture(3))
    assert np.abs(a.astype(int) - texture(4).astype(int)).mean() > 10


def test_windows_repeat_on_a_grid_of_bays_but_are_not_identical() -> None:
    rng = np.random.default_rng(7)
    style = facade_style(rng)
    img = facade_texture(40.0, 15.0, 0.02, style, rng).astype(float)
    # Columns averaged over the upper storeys: their profile repeats with the bay width.
    upper = img[: img.shape[0] // 2].mean(axis=(0, 2))
    profile = upper - upper.mean()
    corr = np.correlate(profile, profile, "full")[len(profile) - 1 :]
    bay_px = style.bay_m / 0.02
    lo, hi = round(bay_px * 0.9), round(bay_px * 1.1)
    peak = lo + int(np.argmax(corr[lo:hi]))
    assert abs(peak - bay_px) <= 2
    assert corr[peak] > 0.5 * corr[0]
    # ... while two neighbouring bays' pixels differ (blinds, glass, dirt).
    w = round(bay_px)
    mid = img.shape[1] // 2
    a, b = img[:, mid - w : mid], img[:, mid : mid + w]
    assert np.abs(a - b).mean() > 2.0


def test_bad_wall_sizes_are_refused() -> None:
    rng = np.random.default_rng(0)
    style = facade_style(rng)
    with pytest.raises(InputError, match="positive"):
        facade_texture(0.0, 10.0, 0.02, style, rng)
    with pytest.raises(InputError, match="coarser"):
        facade_texture(900.0, 10.0, 0.02, style, rng)


def test_every_building_in_range_is_extruded_to_its_height_and_every_facade_wall_has_its_truth() -> (
    None
):
    scene = campus_scene()
    world = scene.world
    heights = {}
    for s in scene.surfaces:
        assert s.v[2] == -1.0
        assert s.origin[2] == pytest.approx(s.height_m)
        heights.setdefault(s.label, set()).add(round(s.height_m, 6))
    for b in world.neighbours(world.target, 150.0):
        assert heights[f"building {b.ident}"] == {round(b.height_m, 6)}
    walls = facade_walls(world)
    assert sorted(scene.truth) == [w.id for w in walls.walls]
    for wall in walls.walls:
        truth = scene.truth[wall.id]
        assert truth.m_per_px == 0.04
        assert truth.image.shape[:2] == (
            math.ceil(wall.height_m / 0.04),
            math.ceil(wall.length_m / 0.04),
        )
        assert scene.labels[truth.surface] == f"wall {wall.id}"


def test_the_truth_view_of_a_span_is_the_truth_texture_resampled(tmp_path: Path) -> None:
    scene = box_scene(tmp_path, m_per_px=0.02)
    truth = scene.truth[0]
    same = scene.truth_view(0, 2.0, 6.0, 1.0, 5.0)
    # s 2…6 m, z 1…5 m at the truth's own scale: exactly its columns 100…300, rows (9−5)/0.02…
    assert same.shape == (200, 200, 3)
    rows = slice(round((9.0 - 5.0) / 0.02), round((9.0 - 1.0) / 0.02))
    assert np.array_equal(same, truth.image[rows, 100:300])
    coarse = scene.truth_view(0, 2.0, 6.0, 1.0, 5.0, m_per_px=0.08)
    assert coarse.shape == (50, 50, 3)
    expected = same.reshape(50, 4, 50, 4, 3).mean(axis=(1, 3))
    assert np.abs(coarse.astype(float) - expected).mean() < 3.0
    with pytest.raises(InputError, match="no facade wall 9"):
        scene.truth_view(9, 0.0, 1.0)


def test_the_scenario_table_has_the_mission_scenarios_and_each_event_is_a_fault_or_a_harness_action() -> (
    None
):
    assert {
        "nominal",
        "person",
        "gps_dropout",
        "worker_restart",
        "link_down",
        "esc_silent",
        "clean",
        "gps_pull",
    } <= set(SCENARIOS)
    # the CLI's help names every scenario without importing the simulator
    assert SCENARIO_NAMES.split(", ") == list(SCENARIOS)
    pull = SCENARIOS["gps_pull"].events[0]
    assert (pull.handled_by, pull.within_m) == ("sim", PULL_WITHIN_M)
    assert any(
        e.name == "gps_dropout" and e.duration_s == 20.0 for e in SCENARIOS["gps_dropout"].events
    )
    assert SCENARIOS["link_down"].events[0].handled_by == "harness"
    assert SCENARIOS["esc_silent"].events[0].handled_by == "sim"
    assert SCENARIOS["person"].occluders.people > 0
    assert SCENARIOS["nominal"].occluders.people == 0
    with pytest.raises(InputError, match="unknown scenario 'nope'"):
        scenario("nope")
    with pytest.raises(InputError, match="unknown scenario event"):
        ScenarioEvent("gps_explodes", at_s=1.0)
    with pytest.raises(InputError, match="exactly one"):
        ScenarioEvent(next(iter(FAULTS)), at_s=1.0, at_driven_m=2.0)
    with pytest.raises(InputError, match="within_m must be > 0"):
        ScenarioEvent("gps_pull", at_s=1.0, within_m=0.0)


def test_occluders_are_placed_by_seed_in_front_of_the_facade_and_clear_of_every_building() -> None:
    world = campus()
    walls = facade_walls(world)
    start = (0.0, 60.0)
    a = place_occluders(world, walls, SCENARIOS["person"], seed=5, keep_clear=(start,))
    assert a == place_occluders(world, walls, SCENARIOS["person"], seed=5, keep_clear=(start,))
    assert a != place_occluders(world, walls, SCENARIOS["person"], seed=6, keep_clear=(start,))
    kinds = {o.kind for o in a}
    assert kinds == {"near_tree", "far_tree", "sign", "car", "person"}
    blocks = shapely.unary_union([b.footprint for b in world.buildings])
    for o in a:
        assert blocks.distance(Point(o.x_m, o.y_m)) > 0.3
        assert math.hypot(o.x_m - start[0], o.y_m - start[1]) >= 3.0
        wall = walls.walls[o.wall_id]
        rel = np.array([o.x_m, o.y_m]) - wall.start
        assert float(rel @ wall.normal) == pytest.approx(o.distance_m, abs=1e-6)
    far = [o.distance_m for o in a if o.kind == "far_tree"]
    near = [o.distance_m for o in a if o.kind == "near_tree"]
    assert max(far) < min(near)  # far trees stand by the wall, near ones by the robot
    assert not place_occluders(world, walls, SCENARIOS["clean"], seed=5)


def test_people_walk_back_and_forth_at_their_speed() -> None:
    person = next(o for o in campus_scene("person").occluders if o.kind == "person")
    assert person.walk_to is not None
    length = math.dist((person.x_m, person.y_m), person.walk_to)
    period = 2 * length / person.speed_mps
    t0 = -person.phase_s  # at its start point
    assert person.position(t0) == pytest.approx((person.x_m, person.y_m))
    assert person.position(t0 + period / 2) == pytest.approx(person.walk_to)
    a, b = person.position(t0 + 1.0), person.position(t0 + 2.0)
    assert math.dist(a, b) == pytest.approx(person.speed_mps, rel=1e-6)
    assert person.position(t0 + period) == pytest.approx((person.x_m, person.y_m))
