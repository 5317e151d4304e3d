"""Textures of the things that stand in front of facades: trees, signs, people, parked cars.

Each is a BGRA image (alpha 0 where the thing is not) with its size in metres. Trees and signs
are drawn as the facade sequence renderer draws them (:mod:`facadebot.sim.sequence`); people
have two walking poses (legs together, legs apart) that alternate with their stride; a parked
car is a box whose sides, ends and roof get their own textures (wheels, windows, lights).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from .sequence import _sign, _tree

Image = npt.NDArray[np.uint8]

CAR_LENGTH_M, CAR_WIDTH_M, CAR_HEIGHT_M = 4.3, 1.8, 1.45
PERSON_WIDTH_M, PERSON_HEIGHT_M = 0.6, 1.75
CAR_BGR = ((40, 40, 170), (150, 150, 150), (30, 30, 30), (200, 200, 200), (120, 70, 30))


@dataclass(frozen=True)
class Sprite:
    """A BGRA texture ``width_m`` × ``height_m``."""

    image: Image
    width_m: float
    height_m: float

    @property
    def m_per_px(self) -> float:
        return self.width_m / int(self.image.shape[1])


def _colour(values: npt.ArrayLike) -> tuple[int, int, int]:
    v = np.clip(np.asarray(values, float), 0, 255).astype(int)
    return (int(v[0]), int(v[1]), int(v[2]))


def _bgra(tex: Image, alpha: npt.NDArray[np.float32]) -> Image:
    out = np.dstack([tex, np.clip(alpha * 255.0, 0, 255).astype(np.uint8)])
    return np.asarray(out, np.uint8)


def tree_sprite(rng: np.random.Generator, height_m: float, size_px: int = 256) -> Sprite:
    """A tree (trunk and crown), as wide as it is tall."""
    tex, alpha = _tree(rng, size_px)
    return Sprite(_bgra(tex, alpha), height_m, height_m)


def sign_sprite(rng: np.random.Generator, height_m: float = 2.4, size_px: int = 128) -> Sprite:
    """A sign on a post."""
    tex, alpha = _sign(rng, size_px)
    return Sprite(_bgra(tex, alpha), height_m, height_m)


def person_sprites(rng: np.random.Generator, px_per_m: float = 120.0) -> tuple[Sprite, Sprite]:
    """One person in two walking poses (legs together, legs apart), same clothes."""
    w, h = round(PERSON_WIDTH_M * px_per_m), round(PERSON_HEIGHT_M * px_per_m)
    skin = _colour(np.array([110, 150, 200]) * rng.uniform(0.5, 1.1))
    shirt = _colour(rng.integers(30, 230, 3))
    trousers = _colour(rng.integers(20, 120, 3))
    hair = _colour(rng.integers(10, 90, 1).repeat(3))

    def pose(stride: float) -> Sprite:
        img = np.zeros((h, w, 4), np.uint8)  # drawn straight into BGRA: alpha 255 where painted
        cx = w // 2
        head_r, head_y = round(0.11 * px_per_m), round(0.13 * px_per_m)
        shoulder_y, hip_y = round(0.30 * px_per_m), round(0.85 * px_per_m)
        half = round(0.17 * px_per_m)
        leg, arm = max(2, round(0.11 * px_per_m)), max(2, round(0.07 * px_per_m))
        spread = round(stride * 0.22 * px_per_m)
        for foot in (cx - spread, cx + spread):
            cv2.line(img, (cx, hip_y), (foot, h - 4), (*trousers, 255), leg)
        cv2.rectangle(img, (cx - half, shoulder_y), (cx + half, hip_y), (*shirt, 255), -1)
        for side in (-1, 1):
            hand = (cx + side * (half + spread // 2), hip_y)
            cv2.line(img, (cx + side * half, shoulder_y + arm), hand, (*shirt, 255), arm)
        cv2.circle(img, (cx, head_y), head_r, (*skin, 255), -1)
        cv2.ellipse(img, (cx, head_y - 2), (head_r, head_r // 2), 0, 180, 360, (*hair, 255), -1)
        return Sprite(img, PERSON_WIDTH_M, PERSON_HEIGHT_M)

    return pose(0.15), pose(1.0)


@dataclass(frozen=True)
class CarTextures:
    """A parked car's box faces: left and right sides, front, back, roof."""

    side: Sprite
    front: Sprite
    back: Sprite
    roof: Sprite


def car_textures(rng: np.random.Generator, px_per_m: float = 50.0) -> CarTextures:
    """The faces of one car (BGRA): a body colour, dark glass, wheels, lights."""
    body_c = _colour(np.array(CAR_BGR[int(rng.integers(len(CAR_BGR)))]) * rng.uniform(0.85, 1.1))
    glass = (70, 55, 45)

    def px(m: float) -> int:
        return round(m * px_per_m)

    lw, hh, ww = px(CAR_LENGTH_M), px(CAR_HEIGHT_M), px(CAR_WIDTH_M)

    def zrow(z_m: float) -> int:
        return hh - 1 - px(z_m)

    # Side: the body from 0.25 m to 0.85 m, the cabin above it with slanted pillars, wheels.
    side = np.zeros((hh, lw, 4), np.uint8)
    cabin = np.array(
        [
            [px(0.9), zrow(0.85)],
            [px(1.5), zrow(1.43)],
            [px(3.2), zrow(1.43)],
            [px(3.6), zrow(0.85)],
        ],
        np.int32,
    )
    cv2.rectangle(side, (0, zrow(0.85)), (lw - 1, zrow(0.22)), (*body_c, 255), -1)
    cv2.fillConvexPoly(side, cabin, (*body_c, 255))
    inner = cabin + np.array([[6, 4], [4, 4], [-4, 4], [-6, 4]], np.int32)
    cv2.fillConvexPoly(side, inner, (*glass, 255))
    cv2.line(side, (px(2.35), zrow(0.88)), (px(2.35), zrow(1.4)), (*body_c, 255), max(1, px(0.06)))
    for x in (px(0.8), px(3.5)):
        cv2.circle(side, (x, zrow(0.33)), px(0.33), (25, 25, 25, 255), -1)
        cv2.circle(side, (x, zrow(0.33)), px(0.17), (150, 150, 150, 255), -1)

    def end(lights: tuple[int, int, int]) -> Image:
        img = np.zeros((hh, ww, 4), np.uint8)
        cv2.rectangle(img, (0, zrow(0.85)), (ww - 1, zrow(0.22)), (*body_c, 255), -1)
        top = np.array(
            [
                [px(0.1), zrow(0.85)],
                [px(0.3), zrow(1.43)],
                [ww - px(0.3), zrow(1.43)],
                [ww - px(0.1), zrow(0.85)],
            ],
            np.int32,
        )
        cv2.fillConvexPoly(img, top, (*glass, 255))
        for x in (px(0.25), ww - px(0.25)):
            cv2.circle(img, (x, zrow(0.65)), px(0.09), (*lights, 255), -1)
        for x in (px(0.1), ww - px(0.3)):
            cv2.rectangle(img, (x, zrow(0.22)), (x + px(0.2), hh - 1), (25, 25, 25, 255), -1)
        return np.asarray(img, np.uint8)

    roof = np.zeros((ww, lw, 4), np.uint8)
    roof[:] = (*body_c, 255)
    return CarTextures(
        Sprite(side, CAR_LENGTH_M, CAR_HEIGHT_M),
        Sprite(end((230, 240, 250)), CAR_WIDTH_M, CAR_HEIGHT_M),
        Sprite(end((40, 40, 220)), CAR_WIDTH_M, CAR_HEIGHT_M),
        Sprite(roof, CAR_LENGTH_M, CAR_WIDTH_M),
    )
