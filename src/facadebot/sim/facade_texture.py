"""Procedural facades: plaster or brick walls with a regular grid of windows, doors and ledges.

Real facades are regular — every storey the same height, windows on a grid of bays — but no
two windows are identical: blinds are down to different heights, some panes reflect more sky,
dirt runs down from the sills, the render is stained. So a style is drawn once per building
(:func:`facade_style`: material and colour, storey height, bay width, window size and frame,
mullions, string courses, plinth, cornice, door type) and every wall of that building is drawn
from it with its own seeded variations (:func:`facade_texture`): where its doors are, each
window's blind and glass, the weathering.

Texture coordinates: column ``c`` covers ``s ∈ [c, c+1)·m_per_px`` metres along the wall from
its start, row ``r`` covers ``z ∈ (H − (r+1)·m_per_px, H − r·m_per_px]`` above the ground (row
0 is the top of the wall). Images are BGR uint8, as OpenCV writes them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

Image = npt.NDArray[np.uint8]
FloatImage = npt.NDArray[np.float32]

MAX_TEXTURE_PX = 20_000
"""Longest side of one wall texture (a 400 m wall at 2 cm/px); longer walls need a coarser
``m_per_px``."""

PLASTER_BGR = ((198, 214, 226), (175, 182, 186), (118, 172, 212), (178, 186, 214), (214, 222, 226))
"""Cream, grey, ochre, pale pink and off-white render."""
BRICK_BGR = ((52, 72, 142), (44, 56, 98), (104, 160, 196), (60, 88, 150))
"""Red, brown, yellow and orange brick."""
FRAME_BGR = ((232, 234, 236), (60, 62, 66), (40, 62, 92), (150, 150, 146))
"""White, anthracite, brown and grey window frames."""
DOOR_BGR = ((40, 62, 92), (52, 82, 40), (70, 56, 48), (90, 90, 92))


@dataclass(frozen=True)
class FacadeStyle:
    """What every wall of one building shares."""

    material: Literal["plaster", "brick"]
    base_bgr: tuple[int, int, int]
    storey_m: float
    ground_storey_m: float
    bay_m: float
    window_w_m: float
    window_h_m: float
    sill_m: float
    """Height of the window's bottom above its storey's floor."""
    frame_bgr: tuple[int, int, int]
    frame_m: float
    mullions: int
    transom: bool
    string_courses: bool
    """A ledge at every floor line."""
    surrounds: bool
    """Plaster: a lighter band around each window; brick: a soldier course above it."""
    plinth_m: float
    cornice_m: float
    door_bgr: tuple[int, int, int]
    shopfront: bool
    """Ground floor of large shop windows instead of the storey's windows."""
    glass_bgr: tuple[int, int, int]


def facade_style(rng: np.random.Generator) -> FacadeStyle:
    """One building's style, drawn from ``rng``."""
    material: Literal["plaster", "brick"] = "brick" if rng.random() < 0.45 else "plaster"
    palette = BRICK_BGR if material == "brick" else PLASTER_BGR
    base = np.array(palette[int(rng.integers(len(palette)))], float) + rng.uniform(-10, 10, 3)
    storey = float(rng.uniform(3.0, 3.7))
    bay = float(rng.uniform(2.5, 3.6))
    glass = np.array([92, 74, 58], float) + rng.uniform(-14, 14, 3)
    return FacadeStyle(
        material=material,
        base_bgr=_bgr(base),
        storey_m=storey,
        ground_storey_m=storey * float(rng.uniform(1.05, 1.3)),
        bay_m=bay,
        window_w_m=bay * float(rng.uniform(0.38, 0.58)),
        window_h_m=storey * float(rng.uniform(0.42, 0.58)),
        sill_m=float(rng.uniform(0.8, 1.0)),
        frame_bgr=FRAME_BGR[int(rng.integers(len(FRAME_BGR)))],
        frame_m=float(rng.uniform(0.05, 0.09)),
        mullions=int(rng.integers(0, 3)),
        transom=bool(rng.random() < 0.5),
        string_courses=bool(rng.random() < 0.6),
        surrounds=bool(rng.random() < 0.6),
        plinth_m=float(rng.uniform(0.4, 1.0)),
        cornice_m=float(rng.uniform(0.35, 0.8)),
        door_bgr=DOOR_BGR[int(rng.integers(len(DOOR_BGR)))],
        shopfront=bool(rng.random() < 0.2),
        glass_bgr=_bgr(glass),
    )


def facade_texture(
    length_m: float,
    height_m: float,
    m_per_px: float,
    style: FacadeStyle,
    rng: np.random.Generator,
    *,
    shade: float = 1.0,
) -> Image:
    """One wall of ``style``, ``length_m`` × ``height_m`` at ``m_per_px`` (BGR), its variations
    drawn from ``rng``; ``shade`` scales its brightness (the wall's share of sunlight)."""
    if not (length_m > 0 and height_m > 0 and m_per_px > 0):
        raise InputError(
            f"a facade needs a positive length, height and scale (got {length_m:g} m × "
            f"{height_m:g} m at {m_per_px:g} m/px)"
        )
    w = max(2, math.ceil(length_m / m_per_px))
    h = max(2, math.ceil(height_m / m_per_px))
    if max(w, h) > MAX_TEXTURE_PX:
        raise InputError(
            f"a {length_m:.0f} m × {height_m:.0f} m wall at {m_per_px:g} m/px is "
            f"{w} × {h} px, over {MAX_TEXTURE_PX} px: use a coarser texture scale"
        )
    painter = _Painter(w, h, m_per_px, height_m)
    img = _material(w, h, m_per_px, style, rng)
    painter.img = img
    base = np.array(style.base_bgr, np.float32)
    light = np.clip(base * 1.18 + 18, 0, 255)
    dark = base * 0.62

    # Floor lines: the ground storey is taller; the storeys above share what is left under
    # the cornice (at least one).
    top = height_m - style.cornice_m
    floors = [0.0]
    if top > style.ground_storey_m + 0.5 * style.storey_m:
        upper = max(1, round((top - style.ground_storey_m) / style.storey_m))
        step = (top - style.ground_storey_m) / upper
        floors += [style.ground_storey_m + k * step for k in range(upper)]
    storey_heights = [
        (floors[i + 1] if i + 1 < len(floors) else top) - floors[i] for i in range(len(floors))
    ]

    # Bays: centred on the wall, at least half a bay of blank wall at each end.
    n_bays = int((length_m - 0.6 * style.bay_m) // style.bay_m)
    if n_bays < 1 and length_m > style.window_w_m + 1.0:
        n_bays = 1
    first = (length_m - n_bays * style.bay_m) / 2 + style.bay_m / 2
    bays = [first + k * style.bay_m for k in range(n_bays)]

    painter.band(0.0, style.plinth_m, dark * 0.9 + 20)
    if style.string_courses:
        for z in floors[1:]:
            painter.band(z - 0.08, z + 0.12, light)

    doors = set()
    if bays:
        n_doors = 1 + int(length_m > 24) + int(length_m > 60) if length_m > 6 else 0
        n_doors = min(n_doors, len(bays))
        doors = {int(i) for i in rng.choice(len(bays), size=n_doors, replace=False)}

    for fi, (z0, sh) in enumerate(zip(floors, storey_heights, strict=True)):
        for bi, s in enumerate(bays):
            if fi == 0 and bi in doors:
                _door(painter, s, style, rng)
            elif fi == 0 and style.shopfront:
                _window(painter, s, 0.6, style.bay_m * 0.8, min(sh - 0.9, 2.6), style, rng, light)
            else:
                wh = min(style.window_h_m * sh / style.storey_m, sh - style.sill_m - 0.3)
                _window(painter, s, z0 + style.sill_m, style.window_w_m, wh, style, rng, light)

    # Cornice and parapet: a projecting band, lit on top, shadowed below.
    painter.band(top, top + 0.12, dark)
    painter.band(top + 0.12, height_m, light * 0.96)
    painter.band(height_m - 0.08, height_m, light)

    out = _weather(painter.img, rng) * shade
    return np.asarray(np.clip(out, 0, 255).astype(np.uint8))


def _bgr(values: npt.ArrayLike) -> tuple[int, int, int]:
    v = np.clip(np.asarray(values, float), 0, 255).round().astype(int)
    return (int(v[0]), int(v[1]), int(v[2]))


class _Painter:
    """Draws in wall metres (s along, z up) onto the float image."""

    def __init__(self, w: int, h: int, m_per_px: float, height_m: float) -> None:
        self.w, self.h, self.m, self.height_m = w, h, m_per_px, height_m
        self.img: FloatImage = np.zeros((h, w, 3), np.float32)

    def cols(self, s0: float, s1: float) -> tuple[int, int]:
        return max(0, round(s0 / self.m)), min(self.w, round(s1 / self.m))

    def rows(self, z0: float, z1: float) -> tuple[int, int]:
        """Image rows of heights z0 < z1 (row 0 is the top)."""
        return max(0, round((self.height_m - z1) / self.m)), min(
            self.h, round((self.height_m - z0) / self.m)
        )

    def rect(self, s0: float, s1: float, z0: float, z1: float, bgr: npt.ArrayLike) -> None:
        c0, c1 = self.cols(s0, s1)
        r0, r1 = self.rows(z0, z1)
        if c1 > c0 and r1 > r0:
            self.img[r0:r1, c0:c1] = np.asarray(bgr, np.float32)

    def scale(self, s0: float, s1: float, z0: float, z1: float, factor: float) -> None:
        c0, c1 = self.cols(s0, s1)
        r0, r1 = self.rows(z0, z1)
        if c1 > c0 and r1 > r0:
            self.img[r0:r1, c0:c1] *= factor

    def band(self, z0: float, z1: float, bgr: npt.ArrayLike) -> None:
        self.rect(0.0, self.w * self.m, z0, z1, bgr)


def _material(w: int, h: int, m: float, style: FacadeStyle, rng: np.random.Generator) -> FloatImage:
    base = np.array(style.base_bgr, np.float32)
    if style.material == "plaster":
        img = np.empty((h, w, 3), np.float32)
        img[:] = base
        grain = np.empty((h, w), np.float32)
        cv2.randn(grain, 0.0, 4.0)
        img += grain[..., None]
        return img
    # Brick: running bond, 215 × 65 mm bricks in 10 mm joints; a tone per brick; a pixel that
    # a joint crosses is blended with mortar by the share of it the joint covers.
    course, brick, joint = 0.075, 0.225, 0.010
    z = (np.arange(h, dtype=np.float64) + 0.5) * m
    s = (np.arange(w, dtype=np.float64) + 0.5) * m
    row = np.floor(z / course).astype(np.int64)
    offset = (row % 2) * (brick / 2)
    col = np.floor((s[None, :] + offset[:, None]) / brick).astype(np.int64)
    key = (row[:, None] * 7919 + col * 104729) % 4093
    tones = rng.normal(0.0, 0.09, (4093, 3)).astype(np.float32)
    img = base[None, None, :] * (1.0 + tones[key])
    frac_z = (z % course) / m  # px from the joint below this pixel's centre
    frac_s = ((s[None, :] + offset[:, None]) % brick) / m
    joint_px = joint / m
    cover_z = np.clip(joint_px + 0.5 - frac_z, 0.0, 1.0)
    cover_s = np.clip(joint_px + 0.5 - frac_s, 0.0, 1.0)
    cover = np.maximum(cover_z[:, None], cover_s).astype(np.float32)[..., None]
    mortar = np.array([168, 176, 182], np.float32)
    return np.asarray(img * (1 - cover) + mortar * cover, np.float32)


def _window(
    p: _Painter,
    s: float,
    z0: float,
    width: float,
    height: float,
    style: FacadeStyle,
    rng: np.random.Generator,
    light: npt.NDArray[np.float32],
) -> None:
    if height <= 0.3 or width <= 0.3:
        return
    s0, s1, z1 = s - width / 2, s + width / 2, z0 + height
    f = style.frame_m
    if style.surrounds:
        if style.material == "plaster":
            p.rect(s0 - 0.15, s1 + 0.15, z0 - 0.15, z1 + 0.15, light)
        else:
            p.rect(s0 - 0.05, s1 + 0.05, z1, z1 + 0.22, np.array(style.base_bgr) * 0.8)
    p.rect(s0 - 0.12, s1 + 0.12, z0 - 0.1, z0, light * 0.97)  # sill
    p.scale(s0 - 0.1, s1 + 0.1, z0 - 0.16, z0 - 0.1, 0.7)  # its shadow
    p.rect(s0, s1, z0, z1, style.frame_bgr)
    # Glass: darker at the bottom, sky reflected at the top, a little different per pane.
    c0, c1 = p.cols(s0 + f, s1 - f)
    r0, r1 = p.rows(z0 + f, z1 - f)
    if c1 <= c0 or r1 <= r0:
        return
    glass = np.array(style.glass_bgr, np.float32) * float(rng.uniform(0.8, 1.2))
    sky = np.array([210, 190, 170], np.float32)
    reflect = float(rng.uniform(0.1, 0.55))
    t = np.linspace(reflect, 0.0, r1 - r0, dtype=np.float32)[:, None, None]
    pane = glass * (1 - t) + sky * t
    if rng.random() < 0.06:  # a lit room
        pane = pane * 0.5 + np.array([120, 190, 235], np.float32) * 0.5
    p.img[r0:r1, c0:c1] = pane
    if rng.random() < 0.45:  # a blind, down to its own height
        drop = float(rng.uniform(0.1, 0.85)) * (z1 - z0 - 2 * f)
        tone = np.array([200, 206, 210], np.float32) * float(rng.uniform(0.8, 1.05))
        p.rect(s0 + f, s1 - f, z1 - f - drop, z1 - f, tone)
    bars = [s0 + (k + 1) * width / (style.mullions + 1) for k in range(style.mullions)]
    for b in bars:
        p.rect(b - f / 2, b + f / 2, z0, z1, style.frame_bgr)
    if style.transom and height > 1.2:
        zt = z1 - 0.3 * height
        p.rect(s0, s1, zt - f / 2, zt + f / 2, style.frame_bgr)
    # Dirt runs down from the sill's ends.
    streak = float(rng.uniform(0.9, 0.97))
    p.scale(s0 - 0.1, s0, z0 - 1.0, z0 - 0.16, streak)
    p.scale(s1, s1 + 0.1, z0 - 1.0, z0 - 0.16, streak)


def _door(p: _Painter, s: float, style: FacadeStyle, rng: np.random.Generator) -> None:
    width = float(rng.uniform(1.1, 2.0))
    height = float(min(style.ground_storey_m - 0.4, rng.uniform(2.3, 2.8)))
    s0, s1 = s - width / 2, s + width / 2
    p.rect(s0 - 0.15, s1 + 0.15, 0.0, height + 0.15, np.array(style.frame_bgr) * 0.9)
    p.rect(s0, s1, 0.0, height, style.door_bgr)
    if width > 1.5:  # double door
        p.rect(s - 0.03, s + 0.03, 0.0, height, np.array(style.door_bgr) * 0.6)
    glass = np.array(style.glass_bgr, np.float32)
    leaves = [(s0, s), (s, s1)] if width > 1.5 else [(s0, s1)]
    for a, b in leaves:
        p.rect(a + 0.15, b - 0.15, height * 0.55, height - 0.15, glass)
    p.rect(s0 - 0.3, s1 + 0.3, height + 0.15, height + 0.3, np.array(style.base_bgr) * 0.55)
    p.rect(s0 - 0.2, s1 + 0.2, 0.0, 0.12, (150, 150, 150))  # step


def _weather(img: FloatImage, rng: np.random.Generator) -> FloatImage:
    """Low-frequency stains and a slightly darker base: no wall is evenly clean."""
    h, w = img.shape[:2]
    small = rng.normal(1.0, 0.05, (max(2, h // 48), max(2, w // 48))).astype(np.float32)
    stains = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    ramp = np.linspace(1.0, 0.92, h, dtype=np.float32)[:, None]  # dirtier near the ground
    return np.asarray(img * (stains * ramp)[..., None], np.float32)
