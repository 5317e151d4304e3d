"""The generated sample campus: what the demo and the simulator stand on."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from facadebot.world.buildings import World, build_world, load_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.sample import SAMPLE_ORIGIN, sample_world


def campus(seed: int = 0) -> World:
    return build_world(geojson_footprints(sample_world(seed), f"sample {seed}"), target="Hall A")


def test_sample_is_deterministic_per_seed() -> None:
    assert sample_world(3) == sample_world(3)
    assert sample_world(3) != sample_world(4)


@pytest.mark.parametrize("seed", [0, 1, 2, 7, 42])
def test_sample_campus_has_what_a_real_site_has(seed: int) -> None:
    world = campus(seed)
    target = world.target
    assert target.name == "Hall A"
    assert target.height_source == "height tag"
    assert 250.0 < target.perimeter_m < 400.0
    assert target.area_m2 / target.footprint.convex_hull.area < 0.85  # strongly concave (a U)
    # exactly one building touches the target, so part of its wall is not facade
    same_block = [
        b
        for b in world.buildings
        if b.index != target.index and world.block_of[b.index] == world.block_of[target.index]
    ]
    assert [b.name for b in same_block] == ["Annex B"]
    shared = target.perimeter_m - world.target_facade().length_m.sum()
    assert 10.0 < shared < 30.0
    near = {b.name for b in world.neighbours(target, 50.0)}
    assert {"Annex B", "Library", "Lab C", "Pavilion", "Bike shed", "Tower"} <= near
    assert "Gym" not in near
    assert {b.height_source for b in world.buildings} == {"height tag", "levels tag", "default"}
    shed = next(b for b in world.buildings if b.name == "Bike shed")
    assert shed.footprint.distance(target.footprint) == pytest.approx(0.8, abs=0.01)
    assert world.issues == ()


def test_sample_sits_where_it_says(tmp_path: Path) -> None:
    path = tmp_path / "campus.geojson"
    path.write_text(json.dumps(sample_world()))
    world = load_world(path, target="Hall A")
    lat, lon = SAMPLE_ORIGIN
    assert abs(world.frame.origin_lat_deg - lat) < 5e-4
    assert abs(world.frame.origin_lon_deg - lon) < 5e-4


@pytest.mark.parametrize("seed", [0, 1, 7])
def test_walls_keep_their_numbers_through_a_written_world(tmp_path: Path, seed: int) -> None:
    """The simulator builds the campus in memory and writes it; the daemon reads the file:
    wall N must be the same stretch of wall in both (GEOS's union had started the target's
    ring one vertex later in the file's world, so every wall id was off by one)."""
    from facadebot.world import facade_walls

    world = campus(seed)
    path = tmp_path / "world.geojson"
    path.write_text(json.dumps(world.to_geojson()))
    origin = (world.frame.origin_lat_deg, world.frame.origin_lon_deg)
    again = load_world(path, target=world.target.ident, origin=origin)
    before, after = facade_walls(world).walls, facade_walls(again).walls
    assert len(before) == len(after)
    for a, b in zip(before, after, strict=True):
        assert a.id == b.id
        assert np.hypot(*(a.start - b.start)) < 0.002
        assert np.hypot(*(a.end - b.end)) < 0.002
    # and a second round trip changes nothing either
    path.write_text(json.dumps(again.to_geojson()))
    third = load_world(path, target=world.target.ident, origin=origin)
    assert [w.start.tolist() for w in facade_walls(third).walls] == [
        w.start.tolist() for w in after
    ]
