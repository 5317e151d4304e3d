"""The simulated world in 3-D: textured buildings, the ground, and the scenario's occluders.

:func:`build_scene` extrudes every building within ``render_range_m`` of the target to its
height and gives each wall a generated facade (:mod:`.facade_texture`; one style per building,
seeded variations per wall, brightness by the wall's share of sunlight). The target's facade
walls (:func:`facadebot.world.facade_walls`: its exposed walls, collinear pieces joined) get
textures at ``texture_m_per_px`` and are kept as the *truth* for scoring
(:class:`TruthTexture`, :meth:`Scene.truth_view`); the other buildings' walls (their outlines
simplified to drop collinear vertices) at ``context_texture_m_per_px``.

Everything visible is a :class:`Surface`: a textured plane rectangle whose texel (c, r) —
at mip level l, texel size ``m_per_px · 2**l`` — has its centre at
``origin + (c + ½)·m·u + (r + ½)·m·v``; ``u`` runs along the texture's columns, ``v`` down its
rows, and the visible side is the one ``normal = v × u`` points to. Walls have ``u`` along the
wall (start → end, so column c is at s = (c + ½)·m) and ``v`` straight down from the roof
line. Parked cars are boxes of five surfaces and signs one two-sided surface, all with alpha;
trees and people are *billboards*, vertical surfaces turned toward the camera every frame
(people walking back and forth, their pose alternating with their stride).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt
import shapely

from facadebot.config.schema import SimSection
from facadebot.errors import InputError
from facadebot.world import FacadeWall, FacadeWalls, World, facade_walls
from facadebot.world.buildings import polygon_walls

from .facade_texture import facade_style, facade_texture
from .scenarios import OccluderSpec, Scenario, place_occluders
from .sprites import (
    CAR_HEIGHT_M,
    CAR_LENGTH_M,
    CAR_WIDTH_M,
    Sprite,
    car_textures,
    person_sprites,
    sign_sprite,
    tree_sprite,
)

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]

UP = np.array([0.0, 0.0, 1.0])
DOWN = -UP
GROUND_TILE_M = 10.24
GROUND_M_PER_PX = 0.02


def pyramid(image: Image, min_px: int = 8) -> tuple[Image, ...]:
    """Mip levels: each half the size of the one before, by 2 × 2 box averages (so texel
    centres stay at (c + ½)·2**l of the finest texels)."""
    levels = [np.ascontiguousarray(image)]
    while min(levels[-1].shape[:2]) >= 2 * min_px:
        img = levels[-1]
        h, w = img.shape[:2]
        if h % 2 or w % 2:
            img = cv2.copyMakeBorder(img, 0, h % 2, 0, w % 2, cv2.BORDER_REPLICATE)
        half = cv2.resize(img, (img.shape[1] // 2, img.shape[0] // 2), interpolation=cv2.INTER_AREA)
        levels.append(np.asarray(half, np.uint8))
    return tuple(levels)


@dataclass(frozen=True)
class Surface:
    """A textured plane rectangle (see the module docstring)."""

    origin: FloatArray
    u: FloatArray
    v: FloatArray
    width_m: float
    height_m: float
    m_per_px: float
    levels: tuple[Image, ...]
    ident: int
    """Its id in the renderer's id buffer (0 is the ground, −1 the sky)."""
    label: str
    two_sided: bool = False
    wrap: bool = False
    """The texture tiles the plane (the ground)."""

    normal: FloatArray = field(init=False, repr=False, compare=False)
    """v × u: the side the surface is seen from."""

    def __post_init__(self) -> None:
        n = np.array(
            [
                self.v[1] * self.u[2] - self.v[2] * self.u[1],
                self.v[2] * self.u[0] - self.v[0] * self.u[2],
                self.v[0] * self.u[1] - self.v[1] * self.u[0],
            ]
        )
        object.__setattr__(self, "normal", n)

    @property
    def has_alpha(self) -> bool:
        return self.levels[0].ndim == 3 and self.levels[0].shape[2] == 4


@dataclass(frozen=True)
class TruthTexture:
    """A target facade wall as it really looks: column c at s = (c + ½)·m along the wall from
    its start, row r at z = height − (r + ½)·m."""

    wall: FacadeWall
    image: Image
    m_per_px: float
    surface: int
    """Its surface id in the renderer's id buffer."""


@dataclass(frozen=True)
class Billboard:
    """A tree or a person: a sprite turned toward the camera."""

    spec: OccluderSpec
    poses: tuple[tuple[Image, ...], ...]
    """Mip levels of each pose (people: standing and striding)."""
    width_m: float
    height_m: float
    m_per_px: float
    ident: int

    def surface(self, t_s: float, camera: FloatArray) -> Surface | None:
        """This billboard at ``t_s``, facing a camera at ``camera``; ``None`` when the camera
        stands on it."""
        x, y = self.spec.position(t_s)
        d = np.array([x - camera[0], y - camera[1]])
        dist = float(np.hypot(*d))
        if dist < 1e-3:
            return None
        d /= dist
        u = np.array([d[1], -d[0], 0.0])  # the viewer's right
        origin = np.array([x, y, self.height_m]) - u * self.width_m / 2
        pose = 0
        if len(self.poses) > 1:
            pose = int(self.spec.walked_m(t_s) / 0.7) % len(self.poses)  # 0.7 m strides
        return Surface(
            origin,
            u,
            DOWN,
            self.width_m,
            self.height_m,
            self.m_per_px,
            self.poses[pose],
            self.ident,
            self.spec.kind,
            two_sided=True,
        )


@dataclass
class Scene:
    world: World
    walls: FacadeWalls
    surfaces: list[Surface]
    """Opaque static surfaces: the buildings' walls."""
    overlays: list[Surface]
    """Static surfaces with alpha: cars and signs."""
    billboards: list[Billboard]
    truth: dict[int, TruthTexture]
    """Target facade wall id → its truth texture."""
    occluders: tuple[OccluderSpec, ...]
    ground: tuple[Image, ...]
    """Mip levels of the ground tile (GROUND_TILE_M square, periodic)."""
    labels: dict[int, str] = field(default_factory=dict)
    """Surface id → what it is (``wall 3``, ``building way/…``, ``near_tree`` …)."""

    def truth_view(
        self,
        wall_id: int,
        s0_m: float,
        s1_m: float,
        z0_m: float = 0.0,
        z1_m: float | None = None,
        m_per_px: float | None = None,
    ) -> Image:
        """The wall span s0…s1 (metres from the wall's start), heights z0…z1 (default the
        whole wall), rectified at ``m_per_px`` (default the truth's): output pixel (i, j) is
        s = s0 + (i + ½)·m, z = z1 − (j + ½)·m."""
        if wall_id not in self.truth:
            raise InputError(f"no facade wall {wall_id} (walls: {sorted(self.truth)})")
        truth = self.truth[wall_id]
        z1 = truth.wall.height_m if z1_m is None else z1_m
        m = truth.m_per_px if m_per_px is None else m_per_px
        if not (s1_m > s0_m and z1 > z0_m and m > 0):
            raise InputError(
                f"truth view of wall {wall_id}: need s0 < s1, z0 < z1 and m_per_px > 0 "
                f"(got s {s0_m:g}…{s1_m:g}, z {z0_m:g}…{z1:g}, {m:g} m/px)"
            )
        levels = pyramid(truth.image)
        level = max(0, min(len(levels) - 1, math.floor(math.log2(max(m / truth.m_per_px, 1.0)))))
        tm = truth.m_per_px * 2**level
        w, h = max(1, round((s1_m - s0_m) / m)), max(1, round((z1 - z0_m) / m))
        # output (i, j) → texel (c, r) of the level: c = s/tm − ½, r = (H − z)/tm − ½.
        a = np.array(
            [
                [m / tm, 0.0, (s0_m + 0.5 * m) / tm - 0.5],
                [0.0, m / tm, (truth.wall.height_m - z1 + 0.5 * m) / tm - 0.5],
            ]
        )
        out = cv2.warpAffine(
            levels[level],
            a,
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )
        return np.asarray(out, np.uint8)


@dataclass(frozen=True)
class SceneParams:
    seed: int = 0
    render_range_m: float = 150.0
    texture_m_per_px: float = 0.02
    context_texture_m_per_px: float = 0.05

    @classmethod
    def from_section(cls, sim: SimSection) -> SceneParams:
        """The scene parameters ``[sim]`` sets (the simulator's, and its scorer's)."""
        return cls(sim.seed, sim.render_range_m, sim.texture_m_per_px, sim.context_texture_m_per_px)


def _sun(seed: int) -> FloatArray:
    rng = np.random.default_rng([seed, 7])
    az = math.radians(float(rng.uniform(120.0, 240.0)))  # compass, a southern sun
    return np.array([math.sin(az), math.cos(az)])


def _shade(normal_xy: FloatArray, sun: FloatArray) -> float:
    return 0.72 + 0.28 * max(0.0, float(normal_xy @ sun))


def _wall_surface(
    start: FloatArray,
    end: FloatArray,
    height: float,
    texture: Image,
    m: float,
    ident: int,
    label: str,
) -> Surface:
    d = np.array([*(end - start), 0.0])
    length = float(np.hypot(d[0], d[1]))
    return Surface(
        np.array([start[0], start[1], height]),
        d / length,
        DOWN,
        length,
        height,
        m,
        pyramid(texture),
        ident,
        label,
    )


def ground_tile(seed: int) -> Image:
    """A periodic paving texture, GROUND_TILE_M square: grey asphalt with low-frequency
    variation and grain (filtered white noise on a torus, so the tile repeats seamlessly)."""
    n = round(GROUND_TILE_M / GROUND_M_PER_PX)
    rng = np.random.default_rng([seed, 3])
    f = np.fft.fftfreq(n)
    radius = np.hypot(f[:, None], f[None, :])
    low = np.real(
        np.fft.ifft2(np.fft.fft2(rng.normal(size=(n, n))) * np.exp(-((radius / 0.01) ** 2)))
    )
    low = low / (low.std() + 1e-9)
    grain = rng.normal(0.0, 1.0, (n, n))
    grey = 112.0 + 9.0 * low + 7.0 * grain
    tint = np.array([1.0, 1.0, 0.97])
    return np.asarray(np.clip(grey[..., None] * tint, 0, 255).astype(np.uint8))


def build_scene(
    world: World,
    chosen: Scenario,
    params: SceneParams = SceneParams(),
    *,
    keep_clear: tuple[tuple[float, float], ...] = (),
) -> Scene:
    """The 3-D scene of ``world`` under scenario ``chosen`` (see the module docstring)."""
    walls = facade_walls(world)
    target = world.target
    sun = _sun(params.seed)
    surfaces: list[Surface] = []
    labels: dict[int, str] = {0: "ground"}
    truth: dict[int, TruthTexture] = {}
    next_id = 1

    style = facade_style(np.random.default_rng([params.seed, target.index]))
    for wall in walls.walls:
        rng = np.random.default_rng([params.seed, target.index, wall.id])
        image = facade_texture(
            wall.length_m,
            wall.height_m,
            params.texture_m_per_px,
            style,
            rng,
            shade=_shade(wall.normal, sun),
        )
        label = f"wall {wall.id}"
        surfaces.append(
            _wall_surface(
                wall.start, wall.end, wall.height_m, image, params.texture_m_per_px, next_id, label
            )
        )
        truth[wall.id] = TruthTexture(wall, image, params.texture_m_per_px, next_id)
        labels[next_id] = label
        next_id += 1

    near = world.neighbours(target, params.render_range_m)
    for b in near:
        style = facade_style(np.random.default_rng([params.seed, b.index]))
        simple = shapely.simplify(b.footprint, 0.02, preserve_topology=True)
        bw = polygon_walls(simple, owner=b.index)
        for k in range(len(bw)):
            length = float(bw.length_m[k])
            if length < 0.2:
                continue
            rng = np.random.default_rng([params.seed, b.index, k])
            m = params.context_texture_m_per_px
            image = facade_texture(
                length, b.height_m, m, style, rng, shade=_shade(bw.normal[k], sun)
            )
            label = f"building {b.ident}"
            surfaces.append(
                _wall_surface(bw.start[k], bw.end[k], b.height_m, image, m, next_id, label)
            )
            labels[next_id] = label
            next_id += 1

    occluders = place_occluders(world, walls, chosen, params.seed, keep_clear=keep_clear)
    overlays: list[Surface] = []
    billboards: list[Billboard] = []
    for spec in occluders:
        rng = np.random.default_rng(spec.seed)
        if spec.kind in ("near_tree", "far_tree"):
            sprite = tree_sprite(rng, spec.height_m)
            billboards.append(_billboard(spec, (sprite,), next_id))
        elif spec.kind == "person":
            billboards.append(_billboard(spec, person_sprites(rng), next_id))
        elif spec.kind == "sign":
            overlays.append(_sign_surface(spec, sign_sprite(rng, spec.height_m), next_id))
        else:
            overlays.extend(_car_surfaces(spec, rng, next_id))
        labels[next_id] = spec.kind
        next_id += 1
    if next_id > np.iinfo(np.int16).max:
        raise InputError(f"{world.source}: too many walls to render ({next_id})")
    return Scene(
        world,
        walls,
        surfaces,
        overlays,
        billboards,
        truth,
        occluders,
        pyramid(ground_tile(params.seed)),
        labels,
    )


def _billboard(spec: OccluderSpec, sprites: tuple[Sprite, ...], ident: int) -> Billboard:
    s = sprites[0]
    scale = spec.height_m / s.height_m
    return Billboard(
        spec,
        tuple(pyramid(p.image) for p in sprites),
        s.width_m * scale,
        spec.height_m,
        s.m_per_px * scale,
        ident,
    )


def _sign_surface(spec: OccluderSpec, sprite: Sprite, ident: int) -> Surface:
    n = np.array([math.cos(spec.yaw_rad), math.sin(spec.yaw_rad)])
    u = np.array([-n[1], n[0], 0.0])  # the right of a viewer facing the panel
    origin = np.array([spec.x_m, spec.y_m, sprite.height_m]) - u * sprite.width_m / 2
    return Surface(
        origin,
        u,
        DOWN,
        sprite.width_m,
        sprite.height_m,
        sprite.m_per_px,
        pyramid(sprite.image),
        ident,
        "sign",
        two_sided=True,
    )


def _car_surfaces(spec: OccluderSpec, rng: np.random.Generator, ident: int) -> list[Surface]:
    tex = car_textures(rng)
    h = np.array([math.cos(spec.yaw_rad), math.sin(spec.yaw_rad), 0.0])
    left = np.array([-h[1], h[0], 0.0])
    c = np.array([spec.x_m, spec.y_m, CAR_HEIGHT_M])
    half_l, half_w = CAR_LENGTH_M / 2, CAR_WIDTH_M / 2
    flipped = np.ascontiguousarray(tex.side.image[:, ::-1])
    faces = [  # (origin, u, v, sprite image, width, height); each seen from outside
        (c + h * half_l + left * half_w, -h, DOWN, tex.side.image, CAR_LENGTH_M, CAR_HEIGHT_M),
        (c - h * half_l - left * half_w, h, DOWN, flipped, CAR_LENGTH_M, CAR_HEIGHT_M),
        (c + h * half_l - left * half_w, left, DOWN, tex.front.image, CAR_WIDTH_M, CAR_HEIGHT_M),
        (c - h * half_l + left * half_w, -left, DOWN, tex.back.image, CAR_WIDTH_M, CAR_HEIGHT_M),
        (c - h * half_l + left * half_w, h, -left, tex.roof.image, CAR_LENGTH_M, CAR_WIDTH_M),
    ]
    return [
        Surface(o, u, v, w, ht, w / img.shape[1], pyramid(img), ident, "car")
        for o, u, v, img, w, ht in faces
    ]
