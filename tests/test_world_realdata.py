"""The building world on the real OpenStreetMap footprints in FACADEBOT_DATA/footprints."""

from __future__ import annotations

import bz2
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import shapely
from pyproj import Transformer
from shapely.geometry import Polygon

from facadebot.world.buildings import load_world
from facadebot.world.footprints import read_footprints

DRAPER = "way/29716669"
FOOTPRINT_FILES = [
    "mit_kendall_tech_square.osm",
    "osmnx_planet_10.068_48.135_10.071_48.137.osm",
    "mit_kendall_buildings.geojson",
    "mit_kendall_buildings_local.json",
]


def test_the_fixture_list_names_every_footprint_file(footprints_dir: Path) -> None:
    present = {p.name for p in footprints_dir.iterdir() if p.name != "SOURCES.md"}
    assert present == set(FOOTPRINT_FILES)


@pytest.mark.parametrize("name", FOOTPRINT_FILES)
def test_every_footprint_file_loads(footprints_dir: Path, name: str) -> None:
    world = load_world(footprints_dir / name)
    assert len(world.buildings) >= 30
    for b in world.buildings:
        for poly in getattr(b.footprint, "geoms", [b.footprint]):
            assert poly.is_valid
            assert poly.exterior.is_ccw
            assert all(not ring.is_ccw for ring in poly.interiors)


def test_mit_extract(mit_osm: Path) -> None:
    world = load_world(mit_osm, target=DRAPER)
    assert len(world.buildings) == 32
    assert world.issues == ()
    assert len(world.blocks) == 32  # no two footprints touch; the smallest gap is 0.6 m
    draper = world.target
    assert draper.name == "Draper Lab"
    assert draper.n_vertices == 38
    assert draper.height_source == "default"
    assert draper.height_m == 15.0
    assert world.target_facade().length_m.sum() == pytest.approx(draper.perimeter_m)
    convexity = draper.area_m2 / draper.footprint.convex_hull.area
    assert convexity == pytest.approx(0.69, abs=0.01)


def test_draper_perimeter_matches_utm_19n(mit_osm: Path) -> None:
    """Our local-frame perimeter against one computed independently in UTM 19N (EPSG:32619)."""
    root = ET.parse(mit_osm).getroot()
    nodes = {n.get("id"): (float(n.get("lon")), float(n.get("lat"))) for n in root.iter("node")}
    way = next(w for w in root.iter("way") if w.get("id") == "29716669")
    lonlat = np.array([nodes[nd.get("ref")] for nd in way.iter("nd")])
    e, n = Transformer.from_crs("EPSG:4326", "EPSG:32619", always_xy=True).transform(
        lonlat[:, 0], lonlat[:, 1]
    )
    utm_perimeter = Polygon(np.column_stack([e, n])).length
    ours = load_world(mit_osm, target="29716669").target.perimeter_m
    assert ours == pytest.approx(utm_perimeter, rel=0.005)
    # UTM's scale error here (~4e-5) is far smaller than the issue's 0.5 %; we are that close too.
    assert ours == pytest.approx(utm_perimeter, rel=2e-4)
    assert ours == pytest.approx(515.7, abs=0.1)  # SOURCES.md


def test_three_encodings_of_mit_agree(footprints_dir: Path) -> None:
    """OSM XML, the derived GeoJSON and the derived local-frame JSON give the same world."""
    origin = (42.36425, -71.0915)  # the local JSON's own origin
    worlds = [
        load_world(footprints_dir / name, origin=origin)
        for name in (
            "mit_kendall_tech_square.osm",
            "mit_kendall_buildings.geojson",
            "mit_kendall_buildings_local.json",
        )
    ]
    idents = [sorted(b.ident for b in w.buildings) for w in worlds]
    assert idents[0] == idents[1] == idents[2]
    by_ident = [{b.ident: b for b in w.buildings} for w in worlds]
    for ident in idents[0]:
        osm, geo, local = (d[ident] for d in by_ident)
        assert shapely.hausdorff_distance(osm.footprint, geo.footprint) < 0.005
        # local JSON used an equirectangular approximation rounded to 1 mm: < 2 cm per SOURCES.md
        assert shapely.hausdorff_distance(osm.footprint, local.footprint) < 0.02


def test_local_json_coordinates_match_our_projection(footprints_dir: Path) -> None:
    doc = json.loads((footprints_dir / "mit_kendall_buildings_local.json").read_text())
    world = load_world(
        footprints_dir / "mit_kendall_tech_square.osm",
        origin=(doc["origin_lat"], doc["origin_lon"]),
    )
    ours = {b.ident: b for b in world.buildings}
    worst = 0.0
    for entry in doc["buildings"]:
        theirs = Polygon(entry["exterior_ccw_open"])
        worst = max(
            worst, shapely.hausdorff_distance(ours[f"way/{entry['osm_way_id']}"].footprint, theirs)
        )
        assert ours[f"way/{entry['osm_way_id']}"].perimeter_m == pytest.approx(
            entry["perimeter_m"], abs=0.02
        )
    assert worst < 0.02


def test_compressed_osm_loads_the_same(mit_osm: Path, tmp_path: Path) -> None:
    packed = tmp_path / "mit.osm.bz2"
    packed.write_bytes(bz2.compress(mit_osm.read_bytes()))
    a, b = read_footprints(mit_osm), read_footprints(packed)
    assert [f.ident for f in a.footprints] == [f.ident for f in b.footprints]
    assert load_world(packed, target=DRAPER).target.perimeter_m == pytest.approx(
        load_world(mit_osm, target=DRAPER).target.perimeter_m
    )


def test_messy_bavarian_file_reports_its_bad_features(bavaria_osm: Path) -> None:
    world = load_world(bavaria_osm)
    issues = {i.ident: i.message for i in world.issues}
    assert set(issues) == {"way/275490779", "way/514007867", "way/275490781", "relation/318560"}
    assert issues["way/275490779"].startswith("has 1 node ref(s)")
    assert issues["way/514007867"].startswith("exterior ring has zero area")
    assert issues["way/275490781"].startswith("invalid (Self-intersection")
    assert "repaired with make_valid" in issues["way/275490781"]
    assert "outer way/43326015" in issues["relation/318560"]
    assert "dropped" in issues["relation/318560"]
    # 33 building ways + 1 relation; two ways and the relation dropped, the bow-tie kept.
    assert len(world.buildings) == 31
    # terraced houses share walls: far fewer blocks than buildings, and each block is valid
    assert len(world.blocks) < len(world.buildings) - 5
    assert all(block.is_valid for block in world.blocks)
    assert sum(b.area for b in world.blocks) == pytest.approx(
        shapely.unary_union([b.footprint for b in world.buildings]).area, rel=1e-6
    )


def test_terraced_house_target_keeps_identity_and_loses_shared_walls(bavaria_osm: Path) -> None:
    world = load_world(bavaria_osm)
    shared = [
        b
        for b in world.buildings
        if sum(1 for o in world.buildings if world.block_of[o.index] == world.block_of[b.index]) > 1
    ]
    assert shared, "expected touching houses in the Bavarian file"
    target = load_world(bavaria_osm, target=shared[0].ident)
    t = target.target
    assert t.ident == shared[0].ident
    assert t.area_m2 == pytest.approx(shared[0].area_m2, rel=1e-4)  # other origin, same 1 mm grid
    assert target.blocks[target.block_of[t.index]].area > t.area_m2 + 1.0
    facade = target.target_facade().length_m.sum()
    assert 0.0 < facade < t.perimeter_m - 1.0
