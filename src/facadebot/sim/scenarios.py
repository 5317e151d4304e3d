"""Named scenarios: what stands in front of the target's facade, and what goes wrong when.

One table, :data:`SCENARIOS`. A scenario says how many of each occluder to place per 100 m of
the target's facade (near trees, with large parallax, close to where the robot stands; far
trees close to the wall, which hide the same stretch in most frames; signs; parked cars;
people walking along the facade) and which events happen during the run. An event is either
a *fault* the simulator injects itself (any name of :data:`facadebot.sim.control.FAULTS`) or a
*harness* action (:data:`HARNESS_EVENTS`: the mission harness kills the worker or cuts its
link; the simulator announces it on the control socket and in the truth log when it is due).
Events are due at a time after the start or — so that "mid-drive" means mid-drive — once the
truck has driven a distance (and, where an event says so, once it is that close to a wall).

:func:`place_occluders` puts the occluders in the world from a seed: along the facade walls in
proportion to their length, at the scenario's distances from the wall, clear of every building
and of each other.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import shapely
from shapely.geometry import Point

from facadebot.errors import InputError
from facadebot.world import FacadeWalls, World

from .control import FAULTS

OccluderKind = Literal["near_tree", "far_tree", "sign", "car", "person"]

HARNESS_EVENTS = {
    "worker_kill": "the mission harness kills the mosaic worker and starts it again",
    "link_down": "the mission harness cuts the link between the daemon and the worker",
}
"""Events the simulator cannot cause itself: it announces them when due."""


@dataclass(frozen=True)
class OccluderMix:
    """Occluders per 100 m of the target's facade (rounded; a positive density gives at least 1)."""

    near_trees: float = 0.0
    far_trees: float = 0.0
    signs: float = 0.0
    cars: float = 0.0
    people: float = 0.0


@dataclass(frozen=True)
class ScenarioEvent:
    """A fault or harness action, due ``at_s`` after the start or once ``at_driven_m`` were
    driven (whichever is set) — and with ``within_m`` set, not before the truck is that close
    to a building —, lasting ``duration_s`` (``None``: until cleared)."""

    name: str
    at_s: float | None = None
    at_driven_m: float | None = None
    duration_s: float | None = None
    within_m: float | None = None

    def __post_init__(self) -> None:
        if self.name not in FAULTS and self.name not in HARNESS_EVENTS:
            known = ", ".join([*FAULTS, *HARNESS_EVENTS])
            raise InputError(f"unknown scenario event {self.name!r} (known: {known})")
        if (self.at_s is None) == (self.at_driven_m is None):
            raise InputError(f"event {self.name}: give exactly one of at_s and at_driven_m")
        if self.within_m is not None and not self.within_m > 0:
            raise InputError(f"event {self.name}: within_m must be > 0 (got {self.within_m})")

    @property
    def handled_by(self) -> Literal["sim", "harness"]:
        return "sim" if self.name in FAULTS else "harness"


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    occluders: OccluderMix
    events: tuple[ScenarioEvent, ...] = ()


NOMINAL_MIX = OccluderMix(near_trees=1.0, far_trees=1.5, signs=0.7, cars=1.0)
MID_DRIVE_M = 15.0
"""Where the fault scenarios strike: after this much driving the truck is on its way."""

PULL_WITHIN_M = 2.5
"""The ``gps_pull`` scenario's pull begins this close to a wall (a jump of ≤ 2.3 m)."""

SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario("clean", "no occluders, no faults: the facade alone", OccluderMix()),
        Scenario("nominal", "near and far trees, signs and parked cars; no faults", NOMINAL_MIX),
        Scenario(
            "person",
            "nominal, and people walking along the facade through the captures",
            OccluderMix(**{**NOMINAL_MIX.__dict__, "people": 1.3}),
        ),
        Scenario(
            "gps_dropout",
            "nominal; the GPS loses its fix for 20 s mid-drive (the daemon holds, then resumes)",
            NOMINAL_MIX,
            (ScenarioEvent("gps_dropout", at_driven_m=MID_DRIVE_M, duration_s=20.0),),
        ),
        Scenario(
            "gps_pull",
            "nominal; passing a wall mid-drive, a reflection pulls the GPS fix onto it for 20 s "
            "(the daemon backs out of the geofence, then goes on)",
            NOMINAL_MIX,
            (
                ScenarioEvent(
                    "gps_pull", at_driven_m=MID_DRIVE_M, duration_s=20.0, within_m=PULL_WITHIN_M
                ),
            ),
        ),
        Scenario(
            "esc_silent",
            "nominal; the ESC node goes silent for 10 s mid-drive (the daemon holds)",
            NOMINAL_MIX,
            (ScenarioEvent("esc_silent", at_driven_m=MID_DRIVE_M, duration_s=10.0),),
        ),
        Scenario(
            "worker_restart",
            "nominal; the harness kills the worker mid-drive and restarts it (0 frames lost)",
            NOMINAL_MIX,
            (ScenarioEvent("worker_kill", at_driven_m=MID_DRIVE_M),),
        ),
        Scenario(
            "link_down",
            "nominal; the link to the worker is down for 30 s mid-drive",
            NOMINAL_MIX,
            (ScenarioEvent("link_down", at_driven_m=MID_DRIVE_M, duration_s=30.0),),
        ),
    )
}


def scenario(name: str) -> Scenario:
    """The scenario called ``name``; an input error listing the names otherwise."""
    if name not in SCENARIOS:
        raise InputError(f"unknown scenario {name!r} (known: {', '.join(SCENARIOS)})")
    return SCENARIOS[name]


@dataclass(frozen=True)
class OccluderSpec:
    """One placed occluder. ``(x_m, y_m)`` is where it stands (a person: one end of its walk)."""

    kind: OccluderKind
    x_m: float
    y_m: float
    height_m: float
    yaw_rad: float
    """Signs: the direction the panel faces; cars: the heading; trees, people: unused."""
    wall_id: int
    distance_m: float
    """From the facade wall it stands in front of."""
    seed: int
    """Of its texture."""
    walk_to: tuple[float, float] | None = None
    """People walk from (x, y) to here and back."""
    speed_mps: float = 0.0
    phase_s: float = 0.0

    def position(self, t_s: float) -> tuple[float, float]:
        """Where it stands at time ``t_s`` (people walk back and forth; the rest stand)."""
        if self.walk_to is None or self.speed_mps <= 0.0:
            return self.x_m, self.y_m
        dx, dy = self.walk_to[0] - self.x_m, self.walk_to[1] - self.y_m
        length = math.hypot(dx, dy)
        if length == 0.0:
            return self.x_m, self.y_m
        period = 2.0 * length / self.speed_mps
        u = ((t_s + self.phase_s) % period) / period  # triangle wave: there and back
        f = 2.0 * u if u < 0.5 else 2.0 - 2.0 * u
        return self.x_m + f * dx, self.y_m + f * dy

    def walked_m(self, t_s: float) -> float:
        """Distance walked by ``t_s`` (for the stride of the walking poses)."""
        return self.speed_mps * (t_s + self.phase_s)


@dataclass(frozen=True)
class _Kind:
    distance_m: tuple[float, float]
    """From the wall."""
    height_m: tuple[float, float]
    radius_m: float
    """Kept clear of buildings and other occluders."""


KINDS: dict[OccluderKind, _Kind] = {
    "far_tree": _Kind((1.5, 4.0), (6.0, 11.0), 1.0),
    "near_tree": _Kind((6.0, 12.0), (4.0, 8.0), 1.0),
    "sign": _Kind((2.0, 6.0), (2.2, 2.8), 0.4),
    "car": _Kind((3.0, 7.0), (1.45, 1.45), 2.4),
    "person": _Kind((1.5, 6.0), (1.75, 1.75), 0.4),
}


@dataclass
class _Placer:
    world: World
    walls: FacadeWalls
    rng: np.random.Generator
    keep_clear: list[tuple[float, float, float]] = field(default_factory=list)
    """(x, y, radius) of everything placed so far and of the points to keep free."""

    def __post_init__(self) -> None:
        self.blocks = shapely.unary_union([b.footprint for b in self.world.buildings])
        lengths = np.array([w.length_m for w in self.walls.walls])
        self.weights = lengths / lengths.sum()

    def free(self, x: float, y: float, radius: float) -> bool:
        if self.blocks.distance(Point(x, y)) < radius + 0.3:
            return False
        return all(math.hypot(x - a, y - b) >= radius + r for a, b, r in self.keep_clear)

    def place(self, kind: OccluderKind, seed: int) -> OccluderSpec | None:
        spec = KINDS[kind]
        for _ in range(60):
            wall = self.walls.walls[int(self.rng.choice(len(self.walls.walls), p=self.weights))]
            s = float(self.rng.uniform(0.0, wall.length_m))
            d = float(self.rng.uniform(*spec.distance_m))
            x, y = wall.start + wall.direction * s + wall.normal * d
            if not self.free(float(x), float(y), spec.radius_m):
                continue
            height = float(self.rng.uniform(*spec.height_m))
            if kind == "sign":
                yaw = math.atan2(wall.normal[1], wall.normal[0]) + float(
                    self.rng.uniform(-0.4, 0.4)
                )
            else:
                yaw = math.atan2(wall.direction[1], wall.direction[0])
            walk_to = None
            speed = phase = 0.0
            if kind == "person":
                length = float(self.rng.uniform(10.0, 25.0))
                end = np.array([x, y]) + wall.direction * length * float(self.rng.choice([-1, 1]))
                if not self.free(
                    float(end[0]), float(end[1]), spec.radius_m
                ) or not self._clear_line((float(x), float(y)), (float(end[0]), float(end[1]))):
                    continue
                walk_to = (float(end[0]), float(end[1]))
                speed = float(self.rng.uniform(1.0, 1.5))
                phase = float(self.rng.uniform(0.0, 2.0 * length / speed))
            self.keep_clear.append((float(x), float(y), spec.radius_m))
            return OccluderSpec(
                kind, float(x), float(y), height, yaw, wall.id, d, seed, walk_to, speed, phase
            )
        return None

    def _clear_line(self, a: tuple[float, float], b: tuple[float, float]) -> bool:
        return bool(self.blocks.distance(shapely.LineString([a, b])) >= 0.7)


def place_occluders(
    world: World,
    walls: FacadeWalls,
    chosen: Scenario,
    seed: int,
    *,
    keep_clear: tuple[tuple[float, float], ...] = (),
) -> tuple[OccluderSpec, ...]:
    """The scenario's occluders in front of the target's facade walls (seeded; see the module
    docstring); nothing within 3 m of a ``keep_clear`` point (the truck's start)."""
    rng = np.random.default_rng([seed, 15])
    placer = _Placer(world, walls, rng, [(x, y, 3.0) for x, y in keep_clear])
    facade_m = sum(w.length_m for w in walls.walls)
    mix = chosen.occluders
    order: list[tuple[OccluderKind, float]] = [
        ("car", mix.cars),
        ("far_tree", mix.far_trees),
        ("near_tree", mix.near_trees),
        ("sign", mix.signs),
        ("person", mix.people),
    ]
    placed: list[OccluderSpec] = []
    for kind, density in order:
        count = max(1, round(density * facade_m / 100.0)) if density > 0 else 0
        for _ in range(count):
            spec = placer.place(kind, int(rng.integers(2**31)))
            if spec is not None:
                placed.append(spec)
    return tuple(placed)
