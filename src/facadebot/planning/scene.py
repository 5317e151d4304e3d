"""What the planner sees: walls that occlude, the target's facade walls and their buckets,
and the free space the robot may stand in.

- **Occluding walls** are the exposed walls (:meth:`World.exposed_walls`) of every building
  within 2·d_max of the target: a sight line from a position within d_max of the target that
  reaches a target wall within d_max never leaves that disc. Walls shared inside a block are
  left out; no ray from free space can reach them.
- **Facade walls** are the world's (:func:`facadebot.world.facade_walls`): the target's
  exposed walls with consecutive collinear pieces joined, one planar section and one mosaic
  each.
- **Buckets**: each facade wall of length L is cut into ⌈L / b⌉ equal buckets (b the bucket
  width), so a bucket never spans a corner and is at most b long.
- **Free space**: the disc of radius d_max around the target, minus every block grown by the
  robot's clearance, keeping only its largest connected part (the one the robot drives in;
  an enclosed courtyard is unreachable, and so are the walls only it sees).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import Polygon

from facadebot.errors import InputError
from facadebot.world import FacadeWall, World, facade_walls

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass(frozen=True)
class WallBuckets:
    """Where one facade wall's buckets are in :class:`Buckets`: ``count`` equal buckets from
    index ``first``."""

    first: int
    count: int
    width_m: float


@dataclass(frozen=True)
class Buckets:
    """Every bucket of the target's facade; arrays are (B,) or (B, 2).

    ``s0_m``/``s1_m`` are the extent along the bucket's wall (from the wall's start);
    ``p0_m``/``p1_m`` the extent along the whole facade, walls in order.
    """

    wall: IntArray
    s0_m: FloatArray
    s1_m: FloatArray
    p0_m: FloatArray
    p1_m: FloatArray
    center: FloatArray
    normal: FloatArray

    def __len__(self) -> int:
        return len(self.wall)

    @property
    def width_m(self) -> FloatArray:
        return np.asarray(self.s1_m - self.s0_m, dtype=float)


@dataclass(frozen=True)
class Scene:
    """Walls, facade, buckets and free space for one target (see the module docstring)."""

    world: World
    edge_start: FloatArray
    edge_end: FloatArray
    edge_normal: FloatArray
    edge_wall: npt.NDArray[np.int32]
    """Facade wall id of each occluding edge, or -1 where it is not the target's."""
    edge_offset_m: FloatArray
    """Distance along its facade wall from the wall's start to the edge's start."""
    walls: tuple[FacadeWall, ...]
    wall_buckets: tuple[WallBuckets, ...]
    """Per wall (by id): its buckets."""
    buckets: Buckets
    free: Any
    """Shapely (Multi)Polygon: where the robot's centre may be."""
    keep_out: Any
    """Shapely geometry: the blocks grown by the clearance."""
    d_max_m: float
    clearance_m: float
    target_height_m: float

    @property
    def facade_length_m(self) -> float:
        return float(sum(w.length_m for w in self.walls))

    def bucket_of(self, edge: npt.NDArray[np.int64], u: FloatArray) -> IntArray:
        """Bucket index hit at parameter ``u`` along occluding ``edge`` (which must be a target edge)."""
        wall_ids = self.edge_wall[edge]
        first = np.array([w.first for w in self.wall_buckets], dtype=np.int64)
        count = np.array([w.count for w in self.wall_buckets], dtype=np.int64)
        width = np.array([w.width_m for w in self.wall_buckets])
        length = np.hypot(*(self.edge_end[edge] - self.edge_start[edge]).T)
        s = self.edge_offset_m[edge] + u * length
        local = np.clip(np.floor(s / width[wall_ids]).astype(np.int64), 0, count[wall_ids] - 1)
        return np.asarray(first[wall_ids] + local, dtype=np.int64)

    def in_free_space(self, xy: npt.ArrayLike) -> npt.NDArray[np.bool_]:
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        return np.asarray(shapely.contains_xy(self.free, pts[:, 0], pts[:, 1]), dtype=bool)


def build_scene(
    world: World, *, d_max_m: float, clearance_m: float, bucket_width_m: float
) -> Scene:
    """The planner's view of ``world``'s target (see the module docstring)."""
    target = world.target
    facade = world.target_facade()
    joined = facade_walls(world)
    walls, piece_wall, piece_offset = joined.walls, joined.piece_wall, joined.piece_offset_m
    wall_buckets = _wall_buckets(walls, bucket_width_m)
    buckets = _buckets(walls, wall_buckets)

    reach = target.footprint.buffer(2.0 * d_max_m)
    starts, ends, normals, wall_ids, offsets = (
        [facade.start],
        [facade.end],
        [facade.normal],
        [piece_wall],
        [piece_offset],
    )
    for b in world.buildings:
        if b.index == target.index or not b.footprint.intersects(reach):
            continue
        exposed = world.exposed_walls(b)
        starts.append(exposed.start)
        ends.append(exposed.end)
        normals.append(exposed.normal)
        wall_ids.append(np.full(len(exposed), -1, dtype=np.int32))
        offsets.append(np.zeros(len(exposed)))

    keep_out = shapely.unary_union(list(world.blocks)).buffer(clearance_m)
    free_all = target.footprint.buffer(d_max_m).difference(keep_out)
    parts = [free_all] if isinstance(free_all, Polygon) else list(getattr(free_all, "geoms", []))
    parts = [p for p in parts if isinstance(p, Polygon) and not p.is_empty]
    if not parts:
        raise InputError(
            f"{target.label}: no free space within d_max = {d_max_m:g} m "
            f"with a clearance of {clearance_m:g} m"
        )
    free = max(parts, key=lambda p: p.area)
    shapely.prepare(free)
    return Scene(
        world=world,
        edge_start=np.concatenate(starts),
        edge_end=np.concatenate(ends),
        edge_normal=np.concatenate(normals),
        edge_wall=np.concatenate(wall_ids).astype(np.int32),
        edge_offset_m=np.concatenate(offsets),
        walls=walls,
        wall_buckets=wall_buckets,
        buckets=buckets,
        free=free,
        keep_out=keep_out,
        d_max_m=d_max_m,
        clearance_m=clearance_m,
        target_height_m=target.height_m,
    )


def _wall_buckets(walls: tuple[FacadeWall, ...], bucket_width_m: float) -> tuple[WallBuckets, ...]:
    """⌈L / b⌉ equal buckets per wall, numbered along the facade."""
    out, first = [], 0
    for w in walls:
        count = max(1, math.ceil(w.length_m / bucket_width_m - 1e-9))
        out.append(WallBuckets(first, count, w.length_m / count))
        first += count
    return tuple(out)


def _buckets(walls: tuple[FacadeWall, ...], wall_buckets: tuple[WallBuckets, ...]) -> Buckets:
    wall, s0, s1, p0, p1, centers, normals = [], [], [], [], [], [], []
    along = 0.0
    for w, wb in zip(walls, wall_buckets, strict=True):
        width = wb.width_m
        direction = w.direction
        for k in range(wb.count):
            wall.append(w.id)
            s0.append(k * width)
            s1.append((k + 1) * width)
            p0.append(along + k * width)
            p1.append(along + (k + 1) * width)
            centers.append(w.start + direction * (k + 0.5) * width)
            normals.append(w.normal)
        along += w.length_m
    return Buckets(
        np.array(wall, dtype=np.int64),
        np.array(s0),
        np.array(s1),
        np.array(p0),
        np.array(p1),
        np.array(centers).reshape(-1, 2),
        np.array(normals).reshape(-1, 2),
    )


__all__ = ["Buckets", "FacadeWall", "Scene", "WallBuckets", "build_scene"]
