"""Small worlds for the simulator's tests: a lone box building, and the sample campus."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path

from facadebot.config import SimConfig
from facadebot.sim.scenarios import SCENARIOS
from facadebot.sim.scene import Scene, SceneParams, build_scene
from facadebot.sim.site import sim_world
from facadebot.world import World, load_world

BOX = {"width_m": 20.0, "depth_m": 12.0, "height_m": 9.0}
"""The lone building: x from 0 to 20 m, y from 0 to 12 m, 9 m tall (local metres)."""


def box_world(folder: Path, *, height_m: float = BOX["height_m"]) -> World:
    """A local-frame JSON world of one rectangular building, the target."""
    w, d = BOX["width_m"], BOX["depth_m"]
    doc = {
        "origin_lat": 47.4,
        "origin_lon": 8.5,
        "buildings": [
            {
                "id": "box",
                "name": "Box",
                "height": height_m,
                "exterior": [[0, 0], [w, 0], [w, d], [0, d]],
            }
        ],
    }
    path = folder / "box.json"
    path.write_text(json.dumps(doc))
    return load_world(path, target="Box", origin=(47.4, 8.5))


def box_scene(
    folder: Path, scenario: str = "clean", seed: int = 0, m_per_px: float = 0.02
) -> Scene:
    return build_scene(
        box_world(folder), SCENARIOS[scenario], SceneParams(seed, 150.0, m_per_px, 0.05)
    )


@cache
def campus() -> World:
    return sim_world(None, SimConfig().world)


@cache
def campus_scene(scenario: str = "nominal", seed: int = 0) -> Scene:
    """The sample campus at coarse textures (fast to build)."""
    return build_scene(campus(), SCENARIOS[scenario], SceneParams(seed, 150.0, 0.04, 0.1))
