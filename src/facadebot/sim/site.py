"""Where the simulation takes place: the world it loads and where the truck starts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Point

from facadebot.config.schema import WorldSection
from facadebot.errors import InputError
from facadebot.world import FacadeWalls, World, build_world, load_world

SAMPLE_TARGET = "Hall A"


def sim_world(footprints: Path | None, section: WorldSection, target: str | None = None) -> World:
    """The world of a footprint file (any the tools read) or, with none, the generated sample
    campus (target "Hall A" unless another is named); ``target`` overrides the section's."""
    chosen = target or section.target
    origin = (
        None
        if section.origin_lat_deg is None or section.origin_lon_deg is None
        else (section.origin_lat_deg, section.origin_lon_deg)
    )
    heights = {
        "default_height_m": section.default_height_m,
        "level_height_m": section.level_height_m,
    }
    if footprints is None:
        from facadebot.world.footprints import geojson_footprints
        from facadebot.world.sample import sample_world

        file = geojson_footprints(sample_world(), "sample campus (seed 0)")
        return build_world(file, target=chosen or SAMPLE_TARGET, origin=origin, **heights)
    if chosen is None:
        raise InputError(f"{footprints}: name the target building (--target or world.target)")
    return load_world(footprints, target=chosen, origin=origin, **heights)


def default_start(
    world: World, walls: FacadeWalls, clearance_m: float = 1.5
) -> tuple[float, float, float]:
    """(x, y, yaw): 8 m in front of the middle of a facade wall at least 10 m long, heading
    along it, at least ``clearance_m`` from every building — of those, the one farthest from
    the other buildings (open sky: the GPS has a fix from the start)."""
    blocks = shapely.unary_union([b.footprint for b in world.buildings])
    others = [b.footprint for b in world.buildings if b.index != world.target_index]
    around = shapely.unary_union(others) if others else None
    best: tuple[float, float, float, float] | None = None
    for wall in walls.walls:
        if wall.length_m < 10.0 and best is not None:
            continue
        x, y = (wall.start + wall.end) / 2 + wall.normal * 8.0
        here = Point(x, y)
        if blocks.distance(here) < clearance_m:
            continue
        room = float(around.distance(here)) if around is not None else math.inf
        if best is None or room > best[0]:
            best = (room, float(x), float(y), math.atan2(wall.direction[1], wall.direction[0]))
    if best is None:
        raise InputError(f"{world.target.label}: no free place to start in front of its facade")
    return best[1], best[2], best[3]


def parse_start(text: str) -> tuple[float, float, float]:
    """``X,Y,YAW`` (metres, metres, degrees ENU) → (x, y, yaw_rad)."""
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError as err:
        raise InputError(
            f"--start: expected X,Y,YAW (metres, metres, degrees) (got {text!r})"
        ) from err
    if not all(np.isfinite([x, y, yaw])):
        raise InputError(f"--start: values must be finite (got {text!r})")
    return x, y, math.radians(yaw)


def check_start(world: World, start: tuple[float, float, float]) -> None:
    """An input error when the truck's reference point at ``start`` is inside a building."""
    here = Point(start[0], start[1])
    for b in world.buildings:
        if b.footprint.covers(here):
            raise InputError(
                f"--start: ({start[0]:g}, {start[1]:g}) is inside building {b.ident}"
                + (f" ({b.name})" if b.name else "")
            )
