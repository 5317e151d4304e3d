"""The building world: footprints in the local metric frame, repaired, merged and oriented.

:func:`load_world` turns a footprint file (see :mod:`facadebot.world.footprints`) into a
:class:`World`:

1. the target is selected by OSM id, ``#index`` or name (:func:`select_target`);
2. the local frame's origin is the configured one, else the target's centroid (else the centre
   of all footprints), and every ring is projected into it (:class:`LocalFrame`);
3. each footprint is repaired: open rings closed; rings with fewer than 4 coordinates or zero
   area dropped; invalid polygons repaired by ``make_valid`` (only the polygonal parts kept);
   coordinates snapped to a 1 mm grid so that shared walls union exactly. Each action is an
   :class:`~facadebot.world.footprints.Issue` naming the feature;
4. rings are oriented: exteriors counter-clockwise, holes clockwise. The building is then on
   the left of every directed edge, so each wall's outward normal (into free space) is its
   right-hand normal ``(dy, -dx) / length``. Each ring starts at its lowest vertex in (x, y)
   order, so the walls' numbering along it is the same for a world read back from a file the
   tools wrote;
5. footprints that touch or share walls are merged into occluder *blocks*; every building
   keeps its own outline and identity, and the target's facade is its walls less the parts
   shared with a neighbour in its block (a wall nobody can see).

Heights come from the ``height`` tag (metres, or feet as ``40'`` / ``40 ft``), else
``building:levels`` times ``level_height_m``, else ``default_height_m``.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt
import shapely
from pyproj import Geod, Transformer
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from facadebot.errors import TargetSelectionError, WorldError

from .footprints import FootprintFile, Issue, RawFootprint, RawPolygon, read_footprints
from .local_frame import WGS84, LocalFrame

log = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.float64]
Footprint: TypeAlias = Polygon | MultiPolygon

GRID_M = 1e-3
"""Snapping grid of repaired footprints: shared walls must union exactly."""
MIN_AREA_M2 = 1e-4
"""Rings with less area than this (1 cm²) count as zero-area."""
MIN_MEAN_WIDTH_M = 1e-2
"""Rings thinner than this on average (2·area / perimeter) are slivers: colinear points that
rounding gave a few mm² of area. No wall is a centimetre thick."""
MERGE_GAP_M = 1e-2
"""Footprints closer than this are one occluder block: no robot or sight line passes a 1 cm
gap, and T-junctions between neighbours that do not share nodes leave gaps of rounding size."""
SHARED_WALL_TOL_M = MERGE_GAP_M
"""A target wall closer than this to a neighbour in its block is shared, not facade."""
MAX_CANDIDATES_SHOWN = 40


@dataclass(frozen=True)
class Building:
    """One building in the local frame, with its own outline and identity."""

    ident: str
    index: int
    """Position in :attr:`World.buildings`."""
    file_index: int
    """Position among the buildings of the source file (what ``#N`` selects)."""
    name: str | None
    tags: Mapping[str, str]
    footprint: Footprint
    """Oriented: exteriors counter-clockwise, holes clockwise; metres in the local frame."""
    height_m: float
    height_source: str
    """``height tag``, ``levels tag`` or ``default``."""

    @property
    def label(self) -> str:
        return f"{self.name} ({self.ident})" if self.name else self.ident

    @property
    def perimeter_m(self) -> float:
        return float(self.footprint.length)

    @property
    def area_m2(self) -> float:
        return float(self.footprint.area)

    @property
    def n_vertices(self) -> int:
        """Distinct vertices over all rings (closing repeats not counted)."""
        return sum(len(ring.coords) - 1 for ring in _rings(self.footprint))


@dataclass(frozen=True)
class Walls:
    """Directed wall segments with outward unit normals; row k is one wall.

    ``start`` and ``end`` are (E, 2) metres in the local frame; the building lies to the left
    of ``start → end``; ``normal`` is the (E, 2) outward unit normal; ``owner`` is the (E,)
    index of the building (or block) the wall belongs to.
    """

    start: FloatArray
    end: FloatArray
    normal: FloatArray
    owner: npt.NDArray[np.int64]

    @property
    def length_m(self) -> FloatArray:
        return np.asarray(np.hypot(*(self.end - self.start).T), dtype=float)

    def __len__(self) -> int:
        return len(self.start)


@dataclass(frozen=True)
class World:
    """Buildings, merged occluder blocks and the selected target, in one local frame."""

    source: Path
    format: str
    frame: LocalFrame
    buildings: tuple[Building, ...]
    blocks: tuple[Polygon, ...]
    """Occluders: unions of touching footprints, oriented like the footprints."""
    block_of: tuple[int, ...]
    """``block_of[i]`` is the index in ``blocks`` of ``buildings[i]``."""
    target_index: int | None
    issues: tuple[Issue, ...]

    @property
    def target(self) -> Building:
        if self.target_index is None:
            raise TargetSelectionError(
                f"{self.source}: no target building was selected", candidate_lines(self.buildings)
            )
        return self.buildings[self.target_index]

    def neighbours(self, building: Building, within_m: float) -> list[Building]:
        """Other buildings whose footprint comes within ``within_m`` of ``building``'s."""
        tree = self._tree()
        hits = tree.query(building.footprint, predicate="dwithin", distance=within_m)
        return [self.buildings[int(i)] for i in sorted(hits) if int(i) != building.index]

    def neighbour_counts(self, within_m: float) -> list[int]:
        """For every building, how many others lie within ``within_m`` of it."""
        tree = self._tree()
        left, _right = tree.query(
            [b.footprint for b in self.buildings], predicate="dwithin", distance=within_m
        )
        counts = np.bincount(left, minlength=len(self.buildings)) - 1  # each hits itself
        return [int(c) for c in counts]

    def target_facade(self) -> Walls:
        """The target's walls that face free space: its outline less walls shared in its block."""
        return self.exposed_walls(self.target)

    def exposed_walls(self, building: Building) -> Walls:
        """``building``'s walls less the stretches it shares with buildings of its block.

        Walls keep their direction and outward normal; a wall partly shared is cut to the
        pieces that face free space (pieces under 10 cm are dropped).
        """
        walls = polygon_walls(building.footprint, owner=building.index)
        block = self.block_of[building.index]
        others = [
            b.footprint
            for b in self.buildings
            if b.index != building.index and self.block_of[b.index] == block
        ]
        if not others:
            return walls
        shared = shapely.unary_union(others).buffer(SHARED_WALL_TOL_M)
        pieces = shapely.difference(
            shapely.linestrings(np.stack([walls.start, walls.end], axis=1)), shared
        )
        starts, ends, normals = [], [], []
        for piece, normal in zip(pieces, walls.normal, strict=True):
            for line in getattr(piece, "geoms", [piece]):
                if line.is_empty or line.length < 10 * SHARED_WALL_TOL_M:
                    continue
                xy = np.asarray(line.coords)
                starts.append(xy[0])
                ends.append(xy[-1])
                normals.append(normal)
        n = len(starts)
        return Walls(
            np.array(starts, float).reshape(n, 2),
            np.array(ends, float).reshape(n, 2),
            np.array(normals, float).reshape(n, 2),
            np.full(n, building.index, dtype=np.int64),
        )

    def to_geojson(self) -> dict[str, Any]:
        """The buildings back in WGS84 lon/lat, as a GeoJSON FeatureCollection."""
        features = []
        for b in self.buildings:
            role = "target" if b.index == self.target_index else "building"
            props = {
                "name": b.name,
                "height": b.height_m,
                "role": role,
                "block": self.block_of[b.index],
            }
            features.append(feature_to_geojson(self.frame, b.footprint, b.ident, props))
        return {
            "type": "FeatureCollection",
            "features": features,
            "facadebot": {"frame": self.frame.describe(), "source": str(self.source)},
        }

    def _tree(self) -> shapely.STRtree:
        return shapely.STRtree([b.footprint for b in self.buildings])


# --------------------------------------------------------------------------- loading


@dataclass(frozen=True)
class OriginDistortion:
    """How far the local frame's origin is from the buildings, and what that does to lengths:
    a transverse Mercator frame's scale grows with the distance from its origin (1 + d²/2R²
    across its meridian, and it breaks down far away)."""

    distance_m: float
    """From the frame's origin to the centre of what was measured (geodesic)."""
    length_m: float
    """The measured outline's length in the world's frame."""
    true_length_m: float
    """The same outline's length in a frame with its origin at the outline's centre."""
    measured: str
    """What was measured: the target's outline, or every building's."""

    @property
    def ratio(self) -> float:
        return self.length_m / self.true_length_m if self.true_length_m > 0 else 1.0


def origin_distortion(world: World) -> OriginDistortion:
    """How the world's frame distorts the target's outline (every building's without a
    target) against a frame centred on it."""
    subject = [world.target] if world.target_index is not None else list(world.buildings)
    rings = [
        np.asarray(ring.coords)
        for b in subject
        for poly in getattr(b.footprint, "geoms", [b.footprint])
        for ring in (poly.exterior, *poly.interiors)
    ]
    centre = shapely.union_all([b.footprint for b in subject]).centroid
    lon_c, lat_c = world.frame.to_wgs84(centre.x, centre.y)
    centred = LocalFrame(float(lat_c), float(lon_c))
    length = true_length = 0.0
    for xy in rings:
        length += float(np.hypot(*np.diff(xy, axis=0).T).sum())
        lon, lat = world.frame.to_wgs84(xy[:, 0], xy[:, 1])
        x, y = centred.from_wgs84(lon, lat)
        true_length += float(np.hypot(np.diff(x), np.diff(y)).sum())
    _, _, distance = Geod(ellps="WGS84").inv(
        world.frame.origin_lon_deg, world.frame.origin_lat_deg, float(lon_c), float(lat_c)
    )
    measured = (
        f"{world.target.label}'s outline" if world.target_index is not None else "the outlines"
    )
    return OriginDistortion(float(distance), length, true_length, measured)


def load_world(
    path: str | Path,
    *,
    target: str | None = None,
    origin: tuple[float, float] | None = None,
    default_height_m: float = 15.0,
    level_height_m: float = 3.0,
) -> World:
    """Load a footprint file into a :class:`World` (see the module docstring for the steps).

    ``origin`` is (lat_deg, lon_deg) of the local frame; ``None`` puts it at the target's
    centroid, or at the centre of all footprints when no target is given. A file that holds
    a single footprint has it as its target when ``target`` is not given: there is no other.
    """
    return build_world(
        read_footprints(path),
        target=target,
        origin=origin,
        default_height_m=default_height_m,
        level_height_m=level_height_m,
    )


def build_world(
    file: FootprintFile,
    *,
    target: str | None = None,
    origin: tuple[float, float] | None = None,
    default_height_m: float = 15.0,
    level_height_m: float = 3.0,
) -> World:
    """Build a :class:`World` from footprints already read; see :func:`load_world`."""
    if not file.footprints:
        detail = (
            f" ({len(file.issues)} feature(s) skipped: {file.issues[0]} …)" if file.issues else ""
        )
        raise WorldError(f"{file.path}: no buildings in the file{detail}")
    chosen: RawFootprint | None = None
    if target:
        chosen = select_target(file.footprints, target, source=file.path)
    elif len(file.footprints) == 1:
        chosen = file.footprints[0]
    to_wgs84 = Transformer.from_crs(file.crs, WGS84, always_xy=True)
    if origin is not None:
        frame = LocalFrame(*origin)
    elif chosen is not None:
        frame = _centroid_frame([chosen], to_wgs84)
    else:
        frame = _centroid_frame(file.footprints, to_wgs84)
    to_local = frame.transformer_from(file.crs)

    issues = list(file.issues)
    buildings: list[Building] = []
    target_index: int | None = None
    for raw in file.footprints:
        geom = repair_footprint(raw, to_local, issues)
        if geom is None:
            if chosen is not None and raw.ident == chosen.ident:
                reasons = "; ".join(i.message for i in issues if i.ident == raw.ident)
                raise WorldError(
                    f"{file.path}: target {raw.ident} has unrepairable geometry: {reasons}"
                )
            continue
        height, source, problem = building_height(raw.tags, default_height_m, level_height_m)
        if problem:
            issues.append(Issue(raw.ident, problem))
        if chosen is not None and raw.ident == chosen.ident:
            target_index = len(buildings)
        buildings.append(
            Building(
                raw.ident, len(buildings), raw.file_index, raw.name, raw.tags, geom, height, source
            )
        )
    if not buildings:
        raise WorldError(
            f"{file.path}: no usable buildings: every footprint was dropped "
            f"({'; '.join(map(str, issues[:5]))})"
        )
    blocks, block_of = merge_blocks([b.footprint for b in buildings])
    for issue in issues:
        log.info("%s: %s", file.path.name, issue)
    return World(
        file.path,
        file.format,
        frame,
        tuple(buildings),
        blocks,
        block_of,
        target_index,
        tuple(issues),
    )


def repair_footprint(
    raw: RawFootprint, to_local: Transformer, issues: list[Issue]
) -> Footprint | None:
    """Project, validate and orient one footprint; ``None`` (with issues) when nothing is left."""
    parts: list[Polygon] = []
    for k, poly in enumerate(raw.polygons):
        where = f"polygon {k}: " if len(raw.polygons) > 1 else ""
        exterior = _project(_clean_ring(poly.exterior), to_local)
        problem = _count_problem(exterior)
        if problem:
            issues.append(Issue(raw.ident, f"{where}exterior ring {problem}; dropped"))
            continue
        holes = []
        for h, hole in enumerate(poly.holes):
            ring = _project(_clean_ring(hole), to_local)
            hole_problem = _count_problem(ring) or _area_problem(Polygon(ring))
            if hole_problem:
                issues.append(Issue(raw.ident, f"{where}hole {h} {hole_problem}; dropped"))
            else:
                holes.append(ring)
        shape = Polygon(exterior, holes)
        if shape.is_valid:
            problem = _area_problem(shape)
            if problem:
                issues.append(Issue(raw.ident, f"{where}exterior ring {problem}; dropped"))
            else:
                parts.append(shape)
            continue
        reason = shapely.is_valid_reason(shape)
        fixed = [p for p in _polygonal_parts(shapely.make_valid(shape)) if _area_problem(p) is None]
        if not fixed:
            issues.append(
                Issue(raw.ident, f"{where}invalid ({reason}) with no area once repaired; dropped")
            )
            continue
        issues.append(
            Issue(
                raw.ident,
                f"{where}invalid ({reason}); repaired with make_valid into {len(fixed)} polygon(s)",
            )
        )
        parts.extend(fixed)
    if not parts:
        return None
    merged = _polygonal_parts(shapely.set_precision(shapely.unary_union(parts), GRID_M))
    merged = [p for p in merged if _area_problem(p) is None]
    if not merged:
        issues.append(Issue(raw.ident, f"no area left on a {GRID_M * 1000:g} mm grid; dropped"))
        return None
    return _as_footprint(merged)


def merge_blocks(footprints: Sequence[Footprint]) -> tuple[tuple[Polygon, ...], tuple[int, ...]]:
    """Union footprints that touch (closer than :data:`MERGE_GAP_M`) into oriented blocks.

    Returns the blocks and, for each footprint, the index of its block. The union is taken of
    the footprints grown by half the gap and then shrunk back (mitred, so corners stay sharp);
    a block therefore differs from the union of its footprints only inside those gaps.
    """
    half = MERGE_GAP_M / 2.0
    grown = shapely.buffer(list(footprints), half, join_style="mitre")
    union = shapely.unary_union(grown).buffer(-half, join_style="mitre")
    union = shapely.set_precision(
        shapely.union(union, shapely.unary_union(list(footprints))), GRID_M
    )
    blocks = tuple(_canonical(p) for p in _polygonal_parts(union))
    tree = shapely.STRtree(blocks)
    block_of = []
    for fp in footprints:
        hits = tree.query(fp.representative_point(), predicate="intersects")
        if len(hits) == 0:  # cannot happen for a footprint of the union; keep the invariant loud
            raise WorldError("internal: a footprint fell outside every merged block")
        block_of.append(int(hits[0]))
    return blocks, tuple(block_of)


def polygon_walls(geom: Footprint, owner: int = 0) -> Walls:
    """Every edge of an oriented footprint as a wall with its outward unit normal."""
    starts, ends = [], []
    for ring in _rings(geom):
        xy = np.asarray(ring.coords, dtype=float)
        starts.append(xy[:-1])
        ends.append(xy[1:])
    start = np.concatenate(starts) if starts else np.zeros((0, 2))
    end = np.concatenate(ends) if ends else np.zeros((0, 2))
    d = end - start
    length = np.hypot(d[:, 0], d[:, 1])
    keep = length > 0
    start, end, d, length = start[keep], end[keep], d[keep], length[keep]
    normal = np.stack([d[:, 1], -d[:, 0]], axis=1) / length[:, None]
    return Walls(start, end, normal, np.full(len(start), owner, dtype=np.int64))


# --------------------------------------------------------------------------- target selection


def select_target(
    footprints: Sequence[RawFootprint], selector: str, *, source: Path | str = ""
) -> RawFootprint:
    """The footprint ``selector`` names.

    ``way/123`` or ``relation/123`` (or any exact feature id) selects by id; ``123`` by OSM id;
    ``#4`` by 0-based position in the file; anything else by name, case-insensitively, exact
    first and then as a unique substring.
    """
    prefix = f"{source}: " if source else ""
    sel = selector.strip()
    by_ident = [f for f in footprints if f.ident == sel]
    if by_ident:
        return by_ident[0]
    if sel.startswith("#"):
        if sel[1:].isdigit() and int(sel[1:]) < len(footprints):
            return footprints[int(sel[1:])]
        raise TargetSelectionError(
            f"{prefix}no building at index {sel} (the file has {len(footprints)}: #0 to #{len(footprints) - 1})",
            candidate_lines(footprints),
        )
    if sel.isdigit():
        matches = [f for f in footprints if f.osm_id == int(sel)]
        if len(matches) == 1:
            return matches[0]
        if matches:
            raise TargetSelectionError(
                f"{prefix}OSM id {sel} is ambiguous; name it as way/{sel} or relation/{sel}",
                candidate_lines(matches),
            )
        raise TargetSelectionError(
            f"{prefix}no building with OSM id {sel} (#{sel} selects by position)",
            candidate_lines(footprints),
        )
    key = sel.casefold()
    exact = [f for f in footprints if f.name and f.name.casefold() == key]
    if len(exact) == 1:
        return exact[0]
    partial = exact or [f for f in footprints if f.name and key in f.name.casefold()]
    if len(partial) == 1:
        log.info("target %r matched %s by name", sel, partial[0].ident)
        return partial[0]
    if partial:
        raise TargetSelectionError(
            f"{prefix}target {sel!r} matches {len(partial)} buildings; select one by its id",
            candidate_lines(partial),
        )
    raise TargetSelectionError(
        f"{prefix}no building named or identified {sel!r}", candidate_lines(footprints)
    )


def candidate_lines(items: Sequence[RawFootprint] | Sequence[Building]) -> list[str]:
    """``ident  #index  name`` per building, shortened to a readable length."""
    lines = [
        f"{f.ident:<22} #{f.file_index:<4} {f.name or '(no name)'}"
        for f in items[:MAX_CANDIDATES_SHOWN]
    ]
    if len(items) > MAX_CANDIDATES_SHOWN:
        lines.append(f"... and {len(items) - MAX_CANDIDATES_SHOWN} more")
    return lines


# --------------------------------------------------------------------------- heights

_METRES = re.compile(r"^\s*(\d+(?:\.\d+)?|\.\d+)\s*(?:m|meters?|metres?)?\s*$", re.IGNORECASE)
_FEET = re.compile(
    r"^\s*(\d+(?:\.\d+)?)\s*(?:'|ft|feet)\s*(?:(\d+(?:\.\d+)?)\s*(?:\"|in))?\s*$", re.IGNORECASE
)
FOOT_M = 0.3048


def building_height(
    tags: Mapping[str, str], default_height_m: float, level_height_m: float
) -> tuple[float, str, str | None]:
    """(height in metres, where it came from, a problem with the tags or ``None``)."""
    problems = []
    text = tags.get("height")
    if text is not None:
        height = parse_height(text)
        if height is not None and height > 0:
            return height, "height tag", None
        problems.append(f"height tag {text!r} is not a positive length")
    levels_text = tags.get("building:levels")
    if levels_text is not None:
        try:
            levels = float(levels_text.strip())
        except ValueError:
            levels = -1.0
        if levels > 0:
            return levels * level_height_m, "levels tag", "; ".join(problems) or None
        problems.append(f"building:levels tag {levels_text!r} is not a positive number")
    return default_height_m, "default", "; ".join(problems) or None


def parse_height(text: str) -> float | None:
    """A length in metres from an OSM ``height`` value (``12``, ``12.5 m``, ``40'``, ``40'6"``)."""
    m = _METRES.match(text)
    if m:
        return float(m.group(1))
    f = _FEET.match(text)
    if f:
        return (float(f.group(1)) + float(f.group(2) or 0.0) / 12.0) * FOOT_M
    return None


# --------------------------------------------------------------------------- GeoJSON output


def feature_to_geojson(
    frame: LocalFrame, geom: Footprint, ident: str, properties: Mapping[str, Any]
) -> dict[str, Any]:
    """One local-frame footprint as a WGS84 GeoJSON Feature (exteriors CCW, RFC 7946)."""
    polys = []
    for poly in _polygonal_parts(geom):
        rings = []
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords, dtype=float)
            lon, lat = frame.to_wgs84(xy[:, 0], xy[:, 1])
            rings.append(
                [[round(float(a), 9), round(float(b), 9)] for a, b in zip(lon, lat, strict=True)]
            )
        polys.append(rings)
    geometry = (
        {"type": "Polygon", "coordinates": polys[0]}
        if len(polys) == 1
        else {"type": "MultiPolygon", "coordinates": polys}
    )
    props = {k: v for k, v in properties.items() if v is not None}
    return {"type": "Feature", "id": ident, "properties": props, "geometry": geometry}


# --------------------------------------------------------------------------- helpers


def _clean_ring(ring: FloatArray) -> FloatArray:
    """Drop consecutive duplicate points and close the ring."""
    if len(ring) == 0:
        return ring
    keep = np.ones(len(ring), dtype=bool)
    keep[1:] = np.any(np.diff(ring, axis=0) != 0, axis=1)
    ring = ring[keep]
    if len(ring) and not np.array_equal(ring[0], ring[-1]):
        ring = np.vstack([ring, ring[:1]])
    return ring


def _count_problem(ring: FloatArray) -> str | None:
    """Why a closed ring has too few coordinates to bound anything, or ``None``."""
    if len(ring) < 4:
        distinct = len(ring) - 1 if len(ring) > 1 else len(ring)
        return f"has {distinct} distinct coordinate(s), fewer than the 3 a ring needs"
    return None


def _area_problem(poly: Polygon) -> str | None:
    """``has zero area`` for polygons under 1 cm² or thinner than 1 cm on average, else ``None``."""
    area, perimeter = float(poly.area), float(poly.exterior.length)
    if area < MIN_AREA_M2 or 2.0 * area / max(perimeter, 1e-12) < MIN_MEAN_WIDTH_M:
        return f"has zero area ({area:.2g} m² over a {perimeter:.1f} m outline)"
    return None


def _project(ring: FloatArray, transformer: Transformer) -> FloatArray:
    if len(ring) == 0:
        return ring.reshape(0, 2)
    x, y = transformer.transform(ring[:, 0], ring[:, 1])
    out = np.column_stack([x, y])
    if not np.all(np.isfinite(out)):
        raise WorldError("coordinates could not be projected (outside the valid area of the CRS)")
    return out


def _polygonal_parts(geom: BaseGeometry) -> list[Polygon]:
    if geom.is_empty:
        return []
    if isinstance(geom, Polygon):
        return [geom]
    out: list[Polygon] = []
    for part in getattr(geom, "geoms", []):
        out.extend(_polygonal_parts(part))
    return out


def _as_footprint(parts: list[Polygon]) -> Footprint:
    oriented = [_canonical(p) for p in parts]
    return oriented[0] if len(oriented) == 1 else MultiPolygon(oriented)


def _canonical(poly: Polygon) -> Polygon:
    """``poly`` oriented (exterior counter-clockwise, holes clockwise), each ring starting at
    its lowest vertex in (x, y) order. GEOS's union and snapping may start a ring anywhere,
    and the walls are numbered along the ring: without a fixed start the same footprint read
    back from a file the tools wrote (``world export``, a simulator's world) numbered its walls
    differently."""
    oriented = orient(poly, 1.0)

    def started(ring: Any) -> list[tuple[float, float]]:
        xy = [(float(x), float(y)) for x, y in list(ring.coords)[:-1]]
        first = xy.index(min(xy))
        return xy[first:] + xy[:first]

    return Polygon(started(oriented.exterior), [started(r) for r in oriented.interiors])


def _rings(geom: Footprint) -> Iterable[Any]:
    for poly in _polygonal_parts(geom):
        yield poly.exterior
        yield from poly.interiors


def _centroid_frame(footprints: Sequence[RawFootprint], to_wgs84: Transformer) -> LocalFrame:
    """A frame at the area-weighted centroid of the footprints' exterior rings."""
    lonlat = []
    for fp in footprints:
        for poly in fp.polygons:
            if len(poly.exterior):
                lon, lat = to_wgs84.transform(poly.exterior[:, 0], poly.exterior[:, 1])
                lonlat.append(np.column_stack([lon, lat]))
    if not lonlat:
        raise WorldError("no coordinates to place the local frame at")
    allpts = np.concatenate(lonlat)
    rough = LocalFrame(float(np.mean(allpts[:, 1])), float(np.mean(allpts[:, 0])))
    shapes = []
    for ring in lonlat:
        x, y = rough.from_wgs84(ring[:, 0], ring[:, 1])
        if len(ring) >= 4:
            shapes.append(Polygon(np.column_stack([x, y])).buffer(0))
    union = shapely.unary_union(shapes) if shapes else None
    if union is None or union.is_empty:
        x, y = rough.from_wgs84(allpts[:, 0], allpts[:, 1])
        cx, cy = float(np.mean(x)), float(np.mean(y))
    else:
        cx, cy = union.centroid.x, union.centroid.y
    lon0, lat0 = rough.to_wgs84(cx, cy)
    return LocalFrame(round(float(lat0), 9), round(float(lon0), 9))


__all__ = [
    "Building",
    "Footprint",
    "Issue",
    "RawPolygon",
    "Walls",
    "World",
    "build_world",
    "building_height",
    "candidate_lines",
    "feature_to_geojson",
    "load_world",
    "merge_blocks",
    "parse_height",
    "polygon_walls",
    "repair_footprint",
    "select_target",
]
