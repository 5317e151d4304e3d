"""The target's facade as planar walls: what is planned for, captured and mosaicked per wall.

The target's exposed wall pieces (:meth:`World.exposed_walls`: its outline less the stretches
shared with buildings of its block) are joined where consecutive pieces are collinear — OSM
ways often put extra nodes on a straight wall — into one :class:`FacadeWall` each: one planar
section of facade, one wall id in the plan, the captures and the mosaics. Walls keep the
footprint's direction, so the building is on their left and ``normal`` points out; each
stands from the ground (z = 0) to the building's height.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .buildings import World

FloatArray = npt.NDArray[np.float64]

COLLINEAR_COS = math.cos(math.radians(1.0))
"""Consecutive facade pieces whose normals differ by less than 1° form one wall."""
JOIN_TOL_M = 0.02
"""Pieces whose end and start are closer than this are consecutive."""


@dataclass(frozen=True)
class FacadeWall:
    """One planar section of the target's facade, ground to roof."""

    id: int
    start: FloatArray
    """(2,) metres, local frame; the building is on the left of start → end."""
    end: FloatArray
    normal: FloatArray
    """Outward unit normal (into free space)."""
    height_m: float

    @property
    def length_m(self) -> float:
        return float(np.hypot(*(self.end - self.start)))

    @property
    def direction(self) -> FloatArray:
        """Unit vector from start to end."""
        return np.asarray((self.end - self.start) / self.length_m, dtype=float)

    def point_at(self, s_m: float, z_m: float = 0.0) -> FloatArray:
        """(3,) the point ``s_m`` along the wall from its start, ``z_m`` above the ground."""
        xy = self.start + self.direction * s_m
        return np.array([xy[0], xy[1], z_m])


@dataclass(frozen=True)
class FacadeWalls:
    """The joined walls, and for every exposed piece its wall and offset along it."""

    walls: tuple[FacadeWall, ...]
    piece_wall: npt.NDArray[np.int32]
    """(P,) the wall of each piece of :meth:`World.target_facade`, in its order."""
    piece_offset_m: FloatArray
    """(P,) distance along its wall from the wall's start to the piece's start."""


def facade_walls(world: World) -> FacadeWalls:
    """The target's facade walls (see the module docstring)."""
    target = world.target
    facade = world.target_facade()
    if len(facade) == 0:
        raise InputError(
            f"{target.label}: has no wall facing free space (it is enclosed by its block)"
        )
    start, end, normal = facade.start, facade.end, facade.normal
    groups = _collinear_groups(start, end, normal)
    walls = []
    piece_wall = np.zeros(len(start), dtype=np.int32)
    piece_offset = np.zeros(len(start))
    for wid, group in enumerate(groups):
        a, b = start[group[0]], end[group[-1]]
        length = float(np.hypot(*(b - a)))
        direction = (b - a) / length if length > 0 else np.array([1.0, 0.0])
        for i in group:
            piece_wall[i] = wid
            piece_offset[i] = float((start[i] - a) @ direction)
        walls.append(
            FacadeWall(
                wid, a.copy(), b.copy(), np.array([direction[1], -direction[0]]), target.height_m
            )
        )
    return FacadeWalls(tuple(walls), piece_wall, piece_offset)


def _collinear_groups(start: FloatArray, end: FloatArray, normal: FloatArray) -> list[list[int]]:
    """Runs of consecutive pieces that continue each other in the same direction."""

    def continues(i: int, group: list[int]) -> bool:
        return (
            np.hypot(*(start[i] - end[group[-1]])) < JOIN_TOL_M
            and float(normal[i] @ normal[group[0]]) > COLLINEAR_COS
        )

    groups: list[list[int]] = []
    for i in range(len(start)):
        if groups and continues(i, groups[-1]):
            groups[-1].append(i)
        else:
            groups.append([i])
    # A ring's first and last pieces may be one straight wall cut at the ring's start vertex.
    merged = True
    while merged and len(groups) > 1:
        merged = False
        for gi, group in enumerate(groups):
            gj = next(
                (j for j, other in enumerate(groups) if j != gi and continues(other[0], group)),
                None,
            )
            if gj is not None:
                groups[gi] = group + groups[gj]
                del groups[gj]
                merged = True
                break
    return groups
