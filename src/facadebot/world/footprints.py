"""Readers for building-footprint files, before any geometry repair.

Three formats, told apart by their content (the suffix only decides compression):

- **GeoJSON** (RFC 7946): a FeatureCollection (or one Feature) of Polygon and MultiPolygon
  features in WGS84 longitude/latitude, or in the projected CRS that a (2008-style) ``crs``
  member names, e.g. ``{"type": "name", "properties": {"name": "EPSG:32619"}}``.
- **OpenStreetMap XML** (``.osm``, ``.osm.bz2``): closed ways tagged ``building=*`` and
  ``type=multipolygon`` relations tagged ``building=*``, whose outer and inner member ways are
  joined end to end into rings. A relation whose outer members are missing from the file is
  reported and skipped, not fatal.
- **Local-frame JSON**: ``{"origin_lat": …, "origin_lon": …, "buildings": [{"exterior": [[x, y],
  …], "holes": [...], "name": …, "osm_way_id": …}]}``, rings in metres east/north of the origin
  (``exterior_ccw_open`` is accepted for ``exterior``).

Every reader returns a :class:`FootprintFile`: rings as arrays in the file's own CRS, one
:class:`RawFootprint` per building, and :class:`Issue` records for what it had to skip.
Structural damage (unparseable XML or JSON, coordinates that are not numbers) raises
:class:`~facadebot.errors.WorldError` naming the file and the position.
"""

from __future__ import annotations

import bz2
import io
import json
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from pyproj import CRS
from pyproj.exceptions import CRSError

from facadebot.errors import WorldError

from .local_frame import LocalFrame

FloatArray = npt.NDArray[np.float64]
CRS84 = CRS.from_user_input("OGC:CRS84")


@dataclass(frozen=True)
class Issue:
    """Something a reader or the repair step did to one feature: skipped, dropped, repaired."""

    ident: str
    message: str

    def __str__(self) -> str:
        return f"{self.ident}: {self.message}"


@dataclass(frozen=True)
class RawPolygon:
    """One polygon as read: an exterior ring and hole rings, each an (n, 2) array, x/lon first."""

    exterior: FloatArray
    holes: tuple[FloatArray, ...] = ()


@dataclass(frozen=True)
class RawFootprint:
    """One building as the file describes it, coordinates still in the file's CRS."""

    ident: str
    """``way/<id>``, ``relation/<id>``, a GeoJSON feature id, or ``feature/<index>``."""
    file_index: int
    """Position among the buildings of the file (0-based, in file order); ``#N`` selects it."""
    name: str | None
    tags: Mapping[str, str]
    polygons: tuple[RawPolygon, ...]

    @property
    def osm_id(self) -> int | None:
        kind, _, num = self.ident.partition("/")
        return int(num) if kind in ("way", "relation") and num.isdigit() else None


@dataclass
class FootprintFile:
    path: Path
    format: str
    crs: CRS
    footprints: list[RawFootprint]
    issues: list[Issue] = field(default_factory=list)


def read_footprints(path: str | Path) -> FootprintFile:
    """Read any supported footprint file; see the module docstring for the formats."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise WorldError(f"{path}: cannot read: {err.strerror or err}") from err
    if raw[:3] == b"BZh":
        try:
            raw = bz2.decompress(raw)
        except (OSError, ValueError, EOFError) as err:
            raise WorldError(f"{path}: damaged bzip2 data: {err}") from err
    head = raw.lstrip()[:1]
    if head == b"<":
        return _read_osm(path, raw)
    if head in (b"{", b"["):
        return _read_json(path, raw)
    raise WorldError(
        f"{path}: not a footprint file (expected GeoJSON, OSM XML or local-frame JSON; "
        f"it starts with {raw[:16]!r})"
    )


# --------------------------------------------------------------------------- OSM XML


def _read_osm(path: Path, raw: bytes) -> FootprintFile:
    nodes: dict[int, tuple[float, float]] = {}
    ways: dict[int, tuple[list[int], dict[str, str]]] = {}
    relations: list[tuple[int, list[tuple[str, int, str]], dict[str, str]]] = []
    issues: list[Issue] = []
    order: list[tuple[str, int]] = []
    try:
        for elem in _iter_osm(raw):
            tag = elem.tag
            if tag == "node":
                nid = int(elem.attrib["id"])
                lat, lon = elem.attrib.get("lat"), elem.attrib.get("lon")
                if lat is not None and lon is not None:
                    nodes[nid] = (float(lon), float(lat))
            elif tag == "way":
                wid = int(elem.attrib["id"])
                refs = [int(nd.attrib["ref"]) for nd in elem.iter("nd")]
                ways[wid] = (refs, _osm_tags(elem))
                order.append(("way", wid))
            elif tag == "relation":
                rid = int(elem.attrib["id"])
                members = [
                    (m.attrib["type"], int(m.attrib["ref"]), m.attrib.get("role", ""))
                    for m in elem.iter("member")
                ]
                relations.append((rid, members, _osm_tags(elem)))
                order.append(("relation", rid))
            else:
                continue
            elem.clear()
    except ET.ParseError as err:
        line, col = err.position
        raise WorldError(
            f"{path}: malformed OSM XML at line {line}, column {col}: {err.msg}"
        ) from err
    except (KeyError, ValueError) as err:
        raise WorldError(f"{path}: malformed OSM element: {err!r}") from err

    footprints: list[RawFootprint] = []
    rel_by_id = {rid: (members, tags) for rid, members, tags in relations}
    for kind, ident_num in order:
        if kind == "way":
            refs, tags = ways[ident_num]
            if not _is_building(tags):
                continue
            ident = f"way/{ident_num}"
            if len(refs) < 4:
                issues.append(
                    Issue(
                        ident,
                        f"has {len(refs)} node ref(s), fewer than the 4 a closed ring needs; dropped",
                    )
                )
                continue
            if refs[0] != refs[-1]:
                issues.append(
                    Issue(ident, "building way is not closed (first and last node differ); dropped")
                )
                continue
            missing = [r for r in refs if r not in nodes]
            if missing:
                issues.append(
                    Issue(ident, f"refers to {len(missing)} node(s) missing from the file; dropped")
                )
                continue
            ring = np.array([nodes[r] for r in refs], dtype=float)
            footprints.append(_footprint(ident, len(footprints), tags, (RawPolygon(ring),)))
        else:
            members, tags = rel_by_id[ident_num]
            if not _is_building(tags) or tags.get("type") != "multipolygon":
                continue
            ident = f"relation/{ident_num}"
            polygons = _assemble_multipolygon(ident, members, ways, nodes, issues)
            if polygons:
                footprints.append(_footprint(ident, len(footprints), tags, polygons))
    return FootprintFile(path, "osm", CRS84, footprints, issues)


def _iter_osm(raw: bytes) -> Iterator[ET.Element]:
    for _event, elem in ET.iterparse(io.BytesIO(raw), events=("end",)):
        yield elem


def _osm_tags(elem: ET.Element) -> dict[str, str]:
    return {t.attrib["k"]: t.attrib.get("v", "") for t in elem.iter("tag")}


def _is_building(tags: Mapping[str, str]) -> bool:
    value = tags.get("building")
    return value is not None and value.strip().lower() not in ("", "no")


def _footprint(
    ident: str, index: int, tags: Mapping[str, str], polygons: tuple[RawPolygon, ...]
) -> RawFootprint:
    name = tags.get("name") or None
    return RawFootprint(ident, index, name, dict(tags), polygons)


def _assemble_multipolygon(
    ident: str,
    members: list[tuple[str, int, str]],
    ways: Mapping[int, tuple[list[int], dict[str, str]]],
    nodes: Mapping[int, tuple[float, float]],
    issues: list[Issue],
) -> tuple[RawPolygon, ...]:
    """Join a multipolygon relation's member ways into rings and put holes in their outers."""
    from shapely import Point, Polygon

    by_role: dict[str, list[list[int]]] = {"outer": [], "inner": []}
    missing: dict[str, list[int]] = {"outer": [], "inner": []}
    for mtype, ref, role in members:
        if mtype != "way":
            continue
        role = "inner" if role == "inner" else "outer"  # an empty role is an old-style outer
        if ref not in ways or any(r not in nodes for r in ways[ref][0]):
            missing[role].append(ref)
        else:
            by_role[role].append(ways[ref][0])
    if missing["outer"] or missing["inner"]:
        listed = "; ".join(
            f"{role} " + ", ".join(f"way/{r}" for r in refs)
            for role, refs in missing.items()
            if refs
        )
        consequence = "dropped" if missing["outer"] else "assembled without those holes"
        issues.append(Issue(ident, f"member ways missing from the file ({listed}); {consequence}"))
        if missing["outer"]:
            return ()
    outers, bad_outer = _join_rings(by_role["outer"])
    inners, bad_inner = _join_rings(by_role["inner"])
    if bad_outer or bad_inner:
        issues.append(
            Issue(
                ident,
                f"{bad_outer + bad_inner} member way chain(s) do not close into rings; ignored",
            )
        )
    if not outers:
        issues.append(Issue(ident, "no closed outer ring; dropped"))
        return ()
    outer_arrays = [np.array([nodes[r] for r in ring], dtype=float) for ring in outers]
    holes: list[list[FloatArray]] = [[] for _ in outers]
    shapes = [Polygon(a) for a in outer_arrays]
    for ring in inners:
        arr = np.array([nodes[r] for r in ring], dtype=float)
        probe = Point(arr[: len(arr) - 1].mean(axis=0))
        for k, shape in enumerate(shapes):
            if shape.contains(probe):
                holes[k].append(arr)
                break
        else:
            issues.append(Issue(ident, "an inner ring lies in no outer ring; ignored"))
    return tuple(RawPolygon(a, tuple(h)) for a, h in zip(outer_arrays, holes, strict=True))


def _join_rings(chains: list[list[int]]) -> tuple[list[list[int]], int]:
    """Join node-id chains that share end nodes into closed rings; count chains left open."""
    pending = [list(c) for c in chains if len(c) >= 2]
    rings: list[list[int]] = []
    open_count = 0
    while pending:
        ring = pending.pop(0)
        while ring[0] != ring[-1]:
            for k, chain in enumerate(pending):
                if chain[0] == ring[-1]:
                    ring += chain[1:]
                elif chain[-1] == ring[-1]:
                    ring += chain[-2::-1]
                else:
                    continue
                del pending[k]
                break
            else:
                open_count += 1
                break
        else:
            rings.append(ring)
    return rings, open_count


# --------------------------------------------------------------------------- JSON formats


def _read_json(path: Path, raw: bytes) -> FootprintFile:
    try:
        doc = json.loads(raw)
    except UnicodeDecodeError as err:
        raise WorldError(f"{path}: not UTF-8 text (byte offset {err.start})") from err
    except json.JSONDecodeError as err:
        raise WorldError(
            f"{path}: malformed JSON at line {err.lineno}, column {err.colno}: {err.msg}"
        ) from err
    if isinstance(doc, dict) and doc.get("type") in ("FeatureCollection", "Feature"):
        return _read_geojson(path, doc)
    if isinstance(doc, dict) and "buildings" in doc and "origin_lat" in doc:
        return _read_local_json(path, doc)
    raise WorldError(
        f"{path}: JSON is neither a GeoJSON FeatureCollection/Feature nor local-frame "
        "footprints (an object with origin_lat, origin_lon and buildings)"
    )


def geojson_footprints(doc: dict[str, Any], source: str | Path) -> FootprintFile:
    """Footprints from an already parsed GeoJSON object; ``source`` names it in messages."""
    return _read_geojson(Path(source), doc)


def _read_geojson(path: Path, doc: dict[str, Any]) -> FootprintFile:
    crs = _geojson_crs(path, doc.get("crs"))
    features = doc.get("features") if doc["type"] == "FeatureCollection" else [doc]
    if not isinstance(features, list):
        raise WorldError(f"{path}: 'features' must be a list")
    footprints: list[RawFootprint] = []
    issues: list[Issue] = []
    for fi, feature in enumerate(features):
        where = f"{path}: features[{fi}]"
        if not isinstance(feature, dict) or feature.get("type") != "Feature":
            raise WorldError(f"{where}: not a GeoJSON Feature object")
        props = feature.get("properties") or {}
        if not isinstance(props, dict):
            raise WorldError(f"{where}: 'properties' must be an object")
        tags = {str(k): _tag_text(v) for k, v in props.items() if v is not None}
        ident = _geojson_ident(feature, props, fi)
        geometry = feature.get("geometry")
        gtype = geometry.get("type") if isinstance(geometry, dict) else None
        if gtype not in ("Polygon", "MultiPolygon"):
            issues.append(
                Issue(ident, f"geometry is {gtype or 'missing'}, not a footprint; skipped")
            )
            continue
        if "building" in tags and not _is_building(tags):
            continue
        assert isinstance(geometry, dict)
        coords = geometry.get("coordinates")
        parts = [coords] if gtype == "Polygon" else coords
        if not isinstance(parts, list):
            raise WorldError(f"{where}.geometry.coordinates: must be a list")
        polygons = tuple(_raw_polygon(f"{where}.geometry", p) for p in parts)
        name = tags.get("name") or None
        footprints.append(RawFootprint(ident, len(footprints), name, tags, polygons))
    return FootprintFile(path, "geojson", crs, footprints, issues)


def _geojson_crs(path: Path, member: Any) -> CRS:
    if member is None:
        return CRS84
    name = member.get("properties", {}).get("name") if isinstance(member, dict) else None
    if not isinstance(name, str):
        raise WorldError(f'{path}: crs: expected {{"type": "name", "properties": {{"name": ...}}}}')
    try:
        crs = CRS.from_user_input(name)
    except CRSError as err:
        raise WorldError(f"{path}: crs: unknown coordinate reference system {name!r}") from err
    # EPSG:4326 declares lat/lon axis order, but GeoJSON coordinates are always x/lon first.
    return (
        CRS84
        if crs.is_geographic and crs.equals(CRS.from_epsg(4326), ignore_axis_order=True)
        else crs
    )


def _geojson_ident(feature: dict[str, Any], props: dict[str, Any], index: int) -> str:
    if isinstance(props.get("@id"), str):
        return str(props["@id"])
    for key, kind in (("osm_way_id", "way"), ("osm_relation_id", "relation")):
        if props.get(key) is not None:
            return f"{kind}/{props[key]}"
    if props.get("osm_id") is not None and props.get("osm_type") in ("way", "relation"):
        return f"{props['osm_type']}/{props['osm_id']}"
    fid = feature.get("id")
    if isinstance(fid, str) and fid:
        return fid
    if isinstance(fid, int):
        return f"feature/{fid}"
    return f"feature/{index}"


def _tag_text(value: Any) -> str:
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    return str(value)


def _raw_polygon(where: str, rings: Any) -> RawPolygon:
    if not isinstance(rings, list) or not rings:
        raise WorldError(f"{where}: a polygon must be a non-empty list of rings")
    arrays = [_ring_array(f"{where} ring {k}", r) for k, r in enumerate(rings)]
    return RawPolygon(arrays[0], tuple(arrays[1:]))


def _ring_array(where: str, ring: Any) -> FloatArray:
    try:
        arr = np.array([[float(p[0]), float(p[1])] for p in ring], dtype=float)
    except (TypeError, ValueError, IndexError, KeyError) as err:
        raise WorldError(f"{where}: coordinates must be [x, y] number pairs ({err})") from err
    if arr.size and not np.all(np.isfinite(arr)):
        raise WorldError(f"{where}: coordinates must be finite numbers")
    return arr.reshape(-1, 2)


def _read_local_json(path: Path, doc: dict[str, Any]) -> FootprintFile:
    try:
        frame = LocalFrame(float(doc["origin_lat"]), float(doc["origin_lon"]))
    except (KeyError, TypeError, ValueError) as err:
        raise WorldError(f"{path}: origin_lat and origin_lon must be numbers in degrees") from err
    buildings = doc["buildings"]
    if not isinstance(buildings, list):
        raise WorldError(f"{path}: 'buildings' must be a list")
    footprints: list[RawFootprint] = []
    for bi, entry in enumerate(buildings):
        where = f"{path}: buildings[{bi}]"
        if not isinstance(entry, dict):
            raise WorldError(f"{where}: must be an object")
        ring = entry.get("exterior", entry.get("exterior_ccw_open"))
        if ring is None:
            raise WorldError(f"{where}: has no 'exterior' ring")
        exterior = _ring_array(f"{where}.exterior", ring)
        holes = tuple(
            _ring_array(f"{where}.holes[{k}]", h) for k, h in enumerate(entry.get("holes", []))
        )
        tags = {
            str(k): _tag_text(v)
            for k, v in entry.items()
            if k not in ("exterior", "exterior_ccw_open", "holes") and v is not None
        }
        if entry.get("osm_way_id") is not None:
            ident = f"way/{entry['osm_way_id']}"
        elif entry.get("id") is not None:
            ident = str(entry["id"])
        else:
            ident = f"feature/{bi}"
        footprints.append(
            RawFootprint(ident, bi, tags.get("name") or None, tags, (RawPolygon(exterior, holes),))
        )
    return FootprintFile(path, "local-json", frame.crs, footprints, [])
