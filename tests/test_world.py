"""The building world on synthetic inputs: projection, repair, orientation, merging, selection."""

from __future__ import annotations

import bz2
import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from pyproj import Geod
from shapely.geometry import Point, Polygon

from facadebot.errors import InputError, TargetSelectionError, WorldError
from facadebot.world.buildings import (
    building_height,
    load_world,
    merge_blocks,
    parse_height,
    polygon_walls,
    repair_footprint,
    select_target,
)
from facadebot.world.footprints import Issue, RawFootprint, RawPolygon, read_footprints
from facadebot.world.local_frame import LocalFrame

FRAME = LocalFrame(47.0, 8.0)
IDENTITY = FRAME.transformer_from(FRAME.crs)


def write_geojson(
    path: Path, rings_by_name: dict[str, list], frame: LocalFrame = FRAME, **props: dict
) -> Path:
    """A WGS84 GeoJSON file with one Polygon feature per (name → local-metre rings)."""
    features = []
    for name, rings in rings_by_name.items():
        coords = []
        for ring in rings:
            xy = np.asarray(ring, float)
            lon, lat = frame.to_wgs84(xy[:, 0], xy[:, 1])
            coords.append(np.column_stack([lon, lat]).tolist())
        features.append(
            {
                "type": "Feature",
                "properties": {"name": name, **props.get(name, {})},
                "geometry": {"type": "Polygon", "coordinates": coords},
            }
        )
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    return path


def square(x0: float, y0: float, size: float) -> list[tuple[float, float]]:
    return [(x0, y0), (x0 + size, y0), (x0 + size, y0 + size), (x0, y0 + size), (x0, y0)]


# --------------------------------------------------------------------------- projection


@settings(max_examples=200, deadline=None)
@given(
    lat0=st.floats(-80, 80),
    lon0=st.floats(-179, 179),
    dx=st.floats(-5000, 5000),
    dy=st.floats(-5000, 5000),
)
def test_projection_round_trip_is_below_1_cm(
    lat0: float, lon0: float, dx: float, dy: float
) -> None:
    frame = LocalFrame(lat0, lon0)
    lon, lat = frame.to_wgs84(dx, dy)
    x, y = frame.from_wgs84(lon, lat)
    assert math.hypot(float(x) - dx, float(y) - dy) < 0.01
    lon2, lat2 = frame.to_wgs84(x, y)
    _, _, dist = Geod(ellps="WGS84").inv(lon, lat, lon2, lat2)
    assert dist < 0.01


@settings(max_examples=100, deadline=None)
@given(
    lat0=st.floats(-75, 75),
    lon0=st.floats(-179, 179),
    bearing=st.floats(0, 360),
    dist=st.floats(1, 2000),
)
def test_local_frame_is_metric_east_north(
    lat0: float, lon0: float, bearing: float, dist: float
) -> None:
    """A point reached by walking ``dist`` metres on a geodesic is that far away, in that direction."""
    geod = Geod(ellps="WGS84")
    lon, lat, _ = geod.fwd(lon0, lat0, bearing, dist)
    x, y = LocalFrame(lat0, lon0).from_wgs84(lon, lat)
    assert math.hypot(float(x), float(y)) == pytest.approx(dist, rel=1e-6, abs=1e-3)
    # compass bearing (0 north, clockwise) → ENU yaw (0 east, counter-clockwise)
    yaw = math.atan2(float(y), float(x))
    expected = math.radians(90.0 - bearing)
    assert math.remainder(yaw - expected, math.tau) == pytest.approx(0.0, abs=1e-4)


def test_frame_origin_is_checked() -> None:
    with pytest.raises(InputError, match="origin"):
        LocalFrame(95.0, 0.0)


# --------------------------------------------------------------------------- orientation


@st.composite
def star_polygons(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray | None]:
    n = draw(st.integers(3, 14))
    gaps = np.array(draw(st.lists(st.floats(0.05, 1.0), min_size=n, max_size=n)))
    angles = np.cumsum(gaps) / gaps.sum() * 2 * np.pi
    radii = np.array(draw(st.lists(st.floats(8.0, 40.0), min_size=n, max_size=n)))
    ring = np.column_stack([radii * np.cos(angles), radii * np.sin(angles)])
    assume(Polygon(ring).is_valid)
    if draw(st.booleans()):
        ring = ring[::-1]
    hole = None
    outline = Polygon(ring)
    if (
        draw(st.booleans())
        and outline.contains(Point(0, 0))
        and outline.exterior.distance(Point(0, 0)) > 3.0
    ):
        hole = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])
        if draw(st.booleans()):
            hole = hole[::-1]
    return ring, hole


@settings(max_examples=150, deadline=None)
@given(star_polygons())
def test_rings_are_oriented_and_normals_point_outward(
    shape: tuple[np.ndarray, np.ndarray | None],
) -> None:
    ring, hole = shape
    raw = RawFootprint(
        "feature/0", 0, None, {}, (RawPolygon(ring, (hole,) if hole is not None else ()),)
    )
    issues: list[Issue] = []
    geom = repair_footprint(raw, IDENTITY, issues)
    assert geom is not None
    assert issues == []
    assert isinstance(geom, Polygon)
    assert geom.exterior.is_ccw
    assert all(not interior.is_ccw for interior in geom.interiors)
    walls = polygon_walls(geom)
    assert len(walls) == len(ring) + (4 if hole is not None else 0)
    np.testing.assert_allclose(np.hypot(*walls.normal.T), 1.0)
    d = walls.end - walls.start
    np.testing.assert_allclose(np.einsum("ij,ij->i", d, walls.normal), 0.0, atol=1e-9)
    mid = (walls.start + walls.end) / 2
    eps = 1e-3
    outside = shapely.points(mid + eps * walls.normal)
    inside = shapely.points(mid - eps * walls.normal)
    assert not np.any(shapely.contains(geom, outside))
    assert np.all(shapely.contains(geom, inside))
    # The building is on the left of every directed wall: cross(d, inside - start) > 0.
    rel = mid - eps * walls.normal - walls.start
    assert np.all(d[:, 0] * rel[:, 1] - d[:, 1] * rel[:, 0] > 0)


# --------------------------------------------------------------------------- repair


def repair(*polygons: RawPolygon) -> tuple[Polygon | None, list[str]]:
    issues: list[Issue] = []
    geom = repair_footprint(RawFootprint("way/7", 0, None, {}, polygons), IDENTITY, issues)
    return geom, [i.message for i in issues]


def test_self_intersection_is_repaired_into_its_parts() -> None:
    bowtie = np.array([[0, 0], [10, 10], [10, 0], [0, 10], [0, 0]], float)
    geom, issues = repair(RawPolygon(bowtie))
    assert geom is not None
    assert geom.geom_type == "MultiPolygon"
    assert len(geom.geoms) == 2
    assert geom.area == pytest.approx(50.0)
    assert len(issues) == 1
    assert issues[0].startswith("invalid (Self-intersection")
    assert "2 polygon(s)" in issues[0]
    assert all(p.exterior.is_ccw for p in geom.geoms)


def test_rings_with_too_few_coordinates_or_no_area_are_dropped() -> None:
    geom, issues = repair(RawPolygon(np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 0.0]])))
    assert geom is None
    assert issues == [
        "exterior ring has 2 distinct coordinate(s), fewer than the 3 a ring needs; dropped"
    ]
    sliver = np.array([[0, 0], [6, 0.001], [12, 0], [0, 0]], float)
    geom, issues = repair(RawPolygon(sliver))
    assert geom is None
    assert len(issues) == 1
    assert "zero area" in issues[0]


def test_bad_hole_is_dropped_but_the_building_kept() -> None:
    outer = np.array(square(0, 0, 20), float)
    geom, issues = repair(RawPolygon(outer, (np.array([[5.0, 5.0], [6.0, 6.0]]),)))
    assert geom is not None
    assert geom.area == pytest.approx(400.0)
    assert issues == ["hole 0 has 2 distinct coordinate(s), fewer than the 3 a ring needs; dropped"]


def test_open_rings_are_closed_and_repeated_points_removed() -> None:
    ring = np.array([[0, 0], [0, 0], [10, 0], [10, 10], [10, 10], [0, 10]], float)
    geom, issues = repair(RawPolygon(ring))
    assert issues == []
    assert geom is not None
    assert len(geom.exterior.coords) == 5
    assert geom.area == pytest.approx(100.0)


# --------------------------------------------------------------------------- blocks and facade


def test_touching_footprints_merge_into_one_block_keeping_the_target(tmp_path: Path) -> None:
    # B shares part of A's east wall without sharing nodes (a T-junction), C is 5 cm away.
    a = square(0, 0, 20)
    b = [(20, 5), (30, 5), (30, 15), (20, 15), (20, 5)]
    c = square(-10.05, 0, 10)
    path = write_geojson(tmp_path / "w.geojson", {"A": [a], "B": [b], "C": [c]})
    world = load_world(path, target="A", origin=(47.0, 8.0))
    assert len(world.buildings) == 3
    assert len(world.blocks) == 2
    assert world.block_of[0] == world.block_of[1] != world.block_of[2]
    assert world.target.name == "A"
    assert world.target.area_m2 == pytest.approx(400.0, abs=0.05)
    block = world.blocks[world.block_of[0]]
    assert block.area == pytest.approx(500.0, abs=0.1)
    facade = world.target_facade()
    assert facade.length_m.sum() == pytest.approx(80.0 - 10.0, abs=0.05)
    # every facade piece still points away from the target
    mid = (facade.start + facade.end) / 2
    assert not np.any(
        shapely.contains(world.target.footprint, shapely.points(mid + 0.01 * facade.normal))
    )


def test_merge_blocks_keeps_holes_oriented() -> None:
    courtyard = Polygon(square(0, 0, 30), [square(10, 10, 10)])
    blocks, block_of = merge_blocks([courtyard, Polygon(square(30, 0, 5))])
    assert len(blocks) == 1
    assert block_of == (0, 0)
    assert blocks[0].exterior.is_ccw
    assert not blocks[0].interiors[0].is_ccw


def test_neighbours_within_distance(tmp_path: Path) -> None:
    path = write_geojson(
        tmp_path / "w.geojson",
        {"A": [square(0, 0, 10)], "near": [square(30, 0, 10)], "far": [square(100, 0, 10)]},
    )
    world = load_world(path, target="A")
    assert [b.name for b in world.neighbours(world.target, 25.0)] == ["near"]
    assert world.neighbour_counts(25.0) == [1, 1, 0]
    assert world.neighbour_counts(100.0) == [2, 2, 2]


def test_default_origin_is_the_target_centroid(tmp_path: Path) -> None:
    path = write_geojson(
        tmp_path / "w.geojson", {"A": [square(100, 50, 10)], "B": [square(0, 0, 4)]}
    )
    world = load_world(path, target="A")
    c = world.target.footprint.centroid
    assert math.hypot(c.x, c.y) < 0.01
    fixed = load_world(path, target="A", origin=(47.0, 8.0))
    c = fixed.target.footprint.centroid
    assert (c.x, c.y) == pytest.approx((105.0, 55.0), abs=0.01)


def test_world_exports_back_to_wgs84(tmp_path: Path) -> None:
    ring = [(0, 0), (40, 0), (40, 30), (25, 30), (25, 10), (15, 10), (15, 30), (0, 30), (0, 0)]
    path = write_geojson(tmp_path / "w.geojson", {"U": [ring], "B": [square(60, 0, 10)]})
    world = load_world(path, target="U")
    out = tmp_path / "out.geojson"
    out.write_text(json.dumps(world.to_geojson()))
    again = load_world(
        out, target="U", origin=(world.frame.origin_lat_deg, world.frame.origin_lon_deg)
    )
    for a, b in zip(world.buildings, again.buildings, strict=True):
        assert a.ident == b.ident
        assert shapely.hausdorff_distance(a.footprint, b.footprint) < 0.01


# --------------------------------------------------------------------------- heights


@pytest.mark.parametrize(
    ("text", "metres"),
    [
        ("12", 12.0),
        ("12.5", 12.5),
        ("12.5 m", 12.5),
        ("7m", 7.0),
        (" 30 metres", 30.0),
        ("40'", 12.192),
        ("40 ft", 12.192),
        ("40'6\"", 12.3444),
        (".5", 0.5),
        ("tall", None),
        ("12;14", None),
        ("", None),
    ],
)
def test_parse_height(text: str, metres: float | None) -> None:
    got = parse_height(text)
    assert got == (pytest.approx(metres) if metres is not None else None)


def test_height_sources_in_order() -> None:
    assert building_height({"height": "21", "building:levels": "3"}, 15, 3) == (
        21.0,
        "height tag",
        None,
    )
    assert building_height({"building:levels": "4"}, 15, 3) == (12.0, "levels tag", None)
    assert building_height({}, 15, 3) == (15, "default", None)
    height, source, problem = building_height({"height": "high", "building:levels": "x"}, 15, 3)
    assert (height, source) == (15, "default")
    assert problem == (
        "height tag 'high' is not a positive length; "
        "building:levels tag 'x' is not a positive number"
    )


# --------------------------------------------------------------------------- target selection


def raw(ident: str, index: int, name: str | None) -> RawFootprint:
    return RawFootprint(ident, index, name, {}, (RawPolygon(np.array(square(0, 0, 1), float)),))


CANDIDATES = [
    raw("way/10", 0, "Hill Bldg"),
    raw("way/11", 1, "Draper Lab"),
    raw("way/12", 2, "Parsons Lab"),
    raw("relation/10", 3, None),
    raw("way/13", 4, "Draper Lab Annex"),
]


@pytest.mark.parametrize(
    ("selector", "ident"),
    [
        ("way/11", "way/11"),
        ("relation/10", "relation/10"),
        ("11", "way/11"),
        ("#2", "way/12"),
        ("Draper Lab", "way/11"),
        ("draper lab", "way/11"),
        ("  Hill Bldg ", "way/10"),
        ("parsons", "way/12"),
    ],
)
def test_select_target(selector: str, ident: str) -> None:
    assert select_target(CANDIDATES, selector).ident == ident


@pytest.mark.parametrize(
    ("selector", "message", "listed"),
    [
        ("Lab", "target 'Lab' matches 3 buildings", ["way/11", "way/12", "way/13"]),
        ("10", "OSM id 10 is ambiguous", ["way/10", "relation/10"]),
        (
            "99",
            "no building with OSM id 99",
            ["way/10", "way/11", "way/12", "relation/10", "way/13"],
        ),
        ("#9", "no building at index #9 (the file has 5: #0 to #4)", ["way/10"]),
        ("Stata", "no building named or identified 'Stata'", ["way/10", "way/13"]),
    ],
)
def test_select_target_errors_list_the_candidates(
    selector: str, message: str, listed: list[str]
) -> None:
    with pytest.raises(TargetSelectionError) as info:
        select_target(CANDIDATES, selector, source="map.osm")
    assert str(info.value).startswith(f"map.osm: {message}")
    listed_idents = [line.split()[0] for line in info.value.candidates]
    assert all(i in listed_idents for i in listed)
    assert "candidates:" in str(info.value)


def test_world_without_target_says_so(tmp_path: Path) -> None:
    two = {"A": [square(0, 0, 5)], "B": [square(20, 0, 5)]}
    world = load_world(write_geojson(tmp_path / "w.geojson", two))
    with pytest.raises(TargetSelectionError, match="no target building was selected"):
        _ = world.target


def test_the_only_building_of_a_file_is_its_target(tmp_path: Path) -> None:
    world = load_world(write_geojson(tmp_path / "w.geojson", {"A": [square(0, 0, 5)]}))
    assert world.target_index == 0
    assert world.target.name == "A"


def test_unrepairable_target_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "w.geojson"
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "flat"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[8.0, 47.0], [8.001, 47.0], [8.0, 47.0]]],
                },
            },
            {
                "type": "Feature",
                "properties": {"name": "ok"},
                "geometry": {
                    "type": "Polygon",
                    "coordinates": [[[8.0, 47.0], [8.001, 47.0], [8.001, 47.001], [8.0, 47.0]]],
                },
            },
        ],
    }
    path.write_text(json.dumps(doc))
    with pytest.raises(
        WorldError, match="target feature/0 has unrepairable geometry: exterior ring has 2"
    ):
        load_world(path, target="flat")
    world = load_world(path, target="ok")
    assert [b.name for b in world.buildings] == ["ok"]
    assert [str(i) for i in world.issues] == [
        "feature/0: exterior ring has 2 distinct coordinate(s), fewer than the 3 a ring needs; dropped"
    ]


# --------------------------------------------------------------------------- readers


OSM_MULTIPOLYGON = """<?xml version="1.0" encoding="UTF-8"?>
<osm version="0.6">
  <node id="1" lat="47.0000" lon="8.0000"/><node id="2" lat="47.0000" lon="8.0010"/>
  <node id="3" lat="47.0010" lon="8.0010"/><node id="4" lat="47.0010" lon="8.0000"/>
  <node id="5" lat="47.0003" lon="8.0003"/><node id="6" lat="47.0003" lon="8.0006"/>
  <node id="7" lat="47.0006" lon="8.0006"/><node id="8" lat="47.0006" lon="8.0003"/>
  <node id="9" lat="47.0020" lon="8.0000"/><node id="10" lat="47.0020" lon="8.0002"/>
  <node id="11" lat="47.0022" lon="8.0002"/>
  <way id="100"><nd ref="1"/><nd ref="2"/><nd ref="3"/></way>
  <way id="101"><nd ref="1"/><nd ref="4"/><nd ref="3"/></way>
  <way id="102"><nd ref="5"/><nd ref="6"/><nd ref="7"/><nd ref="8"/><nd ref="5"/></way>
  <way id="103"><nd ref="9"/><nd ref="10"/><nd ref="11"/><nd ref="9"/>
    <tag k="building" v="yes"/><tag k="name" v="Shed"/><tag k="building:levels" v="2"/></way>
  <way id="104"><nd ref="9"/><nd ref="10"/><nd ref="11"/><nd ref="1"/><tag k="building" v="yes"/></way>
  <way id="107"><nd ref="9"/><nd ref="10"/><nd ref="9"/><tag k="building" v="yes"/></way>
  <way id="105"><nd ref="9"/><nd ref="10"/><nd ref="11"/><nd ref="9"/><tag k="building" v="no"/></way>
  <way id="106"><nd ref="9"/><nd ref="10"/><nd ref="11"/><nd ref="9"/><tag k="highway" v="service"/></way>
  <relation id="200">
    <member type="way" ref="100" role="outer"/><member type="way" ref="101" role="outer"/>
    <member type="way" ref="102" role="inner"/><member type="way" ref="999" role="inner"/>
    <tag k="type" v="multipolygon"/><tag k="building" v="university"/><tag k="name" v="Court"/>
    <tag k="height" v="20 m"/>
  </relation>
</osm>
"""


def test_osm_multipolygon_relations_with_split_outer_and_holes(tmp_path: Path) -> None:
    path = tmp_path / "site.osm"
    path.write_text(OSM_MULTIPOLYGON)
    world = load_world(path, target="relation/200")
    assert [b.ident for b in world.buildings] == ["way/103", "relation/200"]
    court = world.target
    assert court.name == "Court"
    assert court.height_m == 20.0
    assert court.height_source == "height tag"
    assert isinstance(court.footprint, Polygon)
    assert len(court.footprint.interiors) == 1
    outer = Polygon(court.footprint.exterior).area
    assert court.area_m2 == pytest.approx(outer * (1 - 0.09), rel=0.01)
    messages = [str(i) for i in world.issues]
    assert (
        "relation/200: member ways missing from the file (inner way/999); assembled without those holes"
        in messages
    )
    assert "way/104: building way is not closed (first and last node differ); dropped" in messages
    assert "way/107: has 3 node ref(s), fewer than the 4 a closed ring needs; dropped" in messages
    assert world.buildings[0].height_m == 6.0


def test_osm_bz2_loads_the_same(tmp_path: Path) -> None:
    plain = tmp_path / "site.osm"
    plain.write_text(OSM_MULTIPOLYGON)
    packed = tmp_path / "site.osm.bz2"
    packed.write_bytes(bz2.compress(OSM_MULTIPOLYGON.encode()))
    a, b = read_footprints(plain), read_footprints(packed)
    assert [f.ident for f in a.footprints] == [f.ident for f in b.footprints]
    (tmp_path / "bad.osm.bz2").write_bytes(b"BZh9" + b"\x00" * 40)
    with pytest.raises(WorldError, match="damaged bzip2 data"):
        read_footprints(tmp_path / "bad.osm.bz2")


def test_malformed_xml_names_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.osm"
    path.write_text('<osm>\n  <node id="1" lat="1" lon="2">\n</osm>\n')
    with pytest.raises(
        WorldError, match=r"bad\.osm: malformed OSM XML at line 3, column 2: mismatched tag"
    ):
        read_footprints(path)


def test_malformed_json_names_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "bad.geojson"
    path.write_text('{"type": "FeatureCollection",\n "features": [,]}')
    with pytest.raises(WorldError, match=r"bad\.geojson: malformed JSON at line 2, column 15"):
        read_footprints(path)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('{"type": "FeatureCollection", "features": []}', "no buildings in the file"),
        (
            '{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, '
            '"geometry": {"type": "Point", "coordinates": [8, 47]}}]}',
            r"no buildings in the file \(1 feature\(s\) skipped: feature/0: geometry is Point",
        ),
        (
            '{"type": "FeatureCollection", "features": [{"type": "Feature", "properties": {}, '
            '"geometry": {"type": "Polygon", "coordinates": [[[8, "x"], [8, 47], [9, 47]]]}}]}',
            r"features\[0\]\.geometry ring 0: coordinates must be \[x, y\] number pairs",
        ),
        (
            '{"type": "FeatureCollection", "crs": {"type": "name", "properties": {"name": "EPSG:999999"}}, '
            '"features": []}',
            "crs: unknown coordinate reference system 'EPSG:999999'",
        ),
        ('{"hello": 1}', "neither a GeoJSON FeatureCollection"),
        ("<osm></osm>", "no buildings in the file"),
        ("hello", "not a footprint file"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path: Path, content: str, message: str) -> None:
    path = tmp_path / "in.geojson"
    path.write_text(content)
    with pytest.raises(WorldError, match=message):
        load_world(path)


def test_missing_file_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(WorldError, match=r"nothere\.osm: cannot read: No such file"):
        load_world(tmp_path / "nothere.osm")


def test_geojson_in_a_projected_crs(tmp_path: Path) -> None:
    from pyproj import Transformer

    utm = Transformer.from_crs("EPSG:4326", "EPSG:32632", always_xy=True)
    lonlat = np.array([[8.0, 47.0], [8.001, 47.0], [8.001, 47.001], [8.0, 47.001], [8.0, 47.0]])
    e, n = utm.transform(lonlat[:, 0], lonlat[:, 1])
    projected = {
        "type": "FeatureCollection",
        "crs": {"type": "name", "properties": {"name": "urn:ogc:def:crs:EPSG::32632"}},
        "features": [
            {
                "type": "Feature",
                "id": 5,
                "properties": {"name": "P"},
                "geometry": {"type": "Polygon", "coordinates": [np.column_stack([e, n]).tolist()]},
            }
        ],
    }
    geographic = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "G"},
                "geometry": {"type": "Polygon", "coordinates": [lonlat.tolist()]},
            }
        ],
    }
    (tmp_path / "p.geojson").write_text(json.dumps(projected))
    (tmp_path / "g.geojson").write_text(json.dumps(geographic))
    p = load_world(tmp_path / "p.geojson", target="P", origin=(47.0005, 8.0005))
    g = load_world(tmp_path / "g.geojson", target="G", origin=(47.0005, 8.0005))
    assert p.target.ident == "feature/5"
    assert shapely.hausdorff_distance(p.target.footprint, g.target.footprint) < 0.01


def test_local_frame_json(tmp_path: Path) -> None:
    doc = {
        "origin_lat": 47.0,
        "origin_lon": 8.0,
        "buildings": [
            {"osm_way_id": 42, "name": "L", "exterior_ccw_open": square(0, 0, 10)[:-1]},
            {"id": "shed", "exterior": square(20, 0, 3)[:-1], "height": 4},
        ],
    }
    path = tmp_path / "local.json"
    path.write_text(json.dumps(doc))
    world = load_world(path, origin=(47.0, 8.0))
    assert [b.ident for b in world.buildings] == ["way/42", "shed"]
    assert world.buildings[0].footprint.bounds == pytest.approx((0, 0, 10, 10), abs=1e-3)
    assert world.buildings[1].height_m == 4.0


def test_polygon_walls_of_a_point_free_square() -> None:
    walls = polygon_walls(Polygon(square(0, 0, 2)))
    np.testing.assert_allclose(walls.normal, [[0, -1], [1, 0], [0, 1], [-1, 0]])
    assert walls.length_m.sum() == pytest.approx(8.0)
    assert Point(1, -0.001).within(Polygon(square(0, 0, 2))) is False
