"""The building world: footprints (GeoJSON, OpenStreetMap, local-frame JSON) → a local metric
frame and back, repair, blocks and shared walls, heights, the target's facade walls, and the
generated sample campus.

A pure library (no asyncio, no clocks, no I/O but reading the footprint file) that planning,
state estimation, the simulator and the onboard daemon stand on.

- :mod:`.footprints` reads footprint files into raw rings with their tags.
- :mod:`.local_frame` is the one projection between WGS84 and the local ENU metres.
- :mod:`.buildings` repairs, projects, merges and orients them into a :class:`World`.
- :mod:`.facade` joins the target's exposed wall pieces into planar facade walls.
- :mod:`.sample` generates the sample campus the demo and tests use.
"""

from .buildings import (
    Building,
    OriginDistortion,
    Walls,
    World,
    build_world,
    load_world,
    origin_distortion,
)
from .facade import FacadeWall, FacadeWalls, facade_walls
from .local_frame import WGS84, LocalFrame

__all__ = [
    "WGS84",
    "Building",
    "FacadeWall",
    "FacadeWalls",
    "LocalFrame",
    "OriginDistortion",
    "Walls",
    "World",
    "build_world",
    "facade_walls",
    "load_world",
    "origin_distortion",
]
