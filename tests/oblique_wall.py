"""A long wall seen obliquely from cameras along it, for the calibrated fit's tests and
bench/mosaic.py's comparison of the calibrated fit with the free one: the true cameras, priors
off by what a compass and a GPS fix are off by, and frames rendered of a textured plane."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from facadebot.camera_geometry import CameraPose, Intrinsics, camera_pose, wall_to_image
from facadebot.mosaic.calibrated import CameraPrior

START, END = (0.0, 0.0), (40.0, 0.0)
LENGTH_M, HEIGHT_M, M_PER_PX = 40.0, 12.0, 0.02
K = Intrinsics.from_fov(60.0, 46.8, 320, 240)
SHAPE = (240, 320)


def cameras(
    n: int = 9, *, pans_deg: tuple[float, float] = (-20.0, 20.0), step_m: float = 3.0
) -> list[CameraPose]:
    """A truck 7 m out from the wall's face (the wall along +x, the truck at y = −7), every
    ``step_m``, its head turned to the wall and alternately ``pans_deg`` off square, tilted
    up 20° — oblique views, as the robot takes them."""
    out = []
    for t in range(n):
        pan = math.radians(pans_deg[t % 2])
        out.append(
            camera_pose(
                8.0 + step_m * t,
                -7.0,
                math.pi / 2,
                pan,
                math.radians(20.0),
                mount_height_m=0.5,
            )
        )
    return out


def off_by(pose: CameraPose, t: int, *, yaw_deg: float, shift_m: float) -> CameraPose:
    """``pose`` turned ``yaw_deg`` about the vertical and moved ``shift_m`` along the wall and
    away from it, alternately one way and the other: a compass and a GPS fix."""
    a = math.radians(yaw_deg) * (1 if t % 2 else -1)
    turn = np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0, 0, 1]])
    sign = 1.0 if t % 3 else -1.0
    return CameraPose(
        pose.centre + sign * shift_m * np.array([0.7, 0.7, 0.0]), pose.rotation @ turn
    )


def walls_of(poses: list[CameraPose]) -> list[np.ndarray]:
    return [wall_to_image(K, p, START, END) for p in poses]


def error_px(h: np.ndarray, wall_t: np.ndarray, wall_ref: np.ndarray) -> float:
    """How far ``h`` (frame t → reference) puts frame t's pixels that see the wall (a 9 × 7
    grid, those on the wall's face) from where the true cameras (wall → image ``wall_t``,
    ``wall_ref``) do, taken back into frame t: its own pixels, the largest."""
    u, v = np.meshgrid(np.linspace(0, SHAPE[1] - 1, 9), np.linspace(0, SHAPE[0] - 1, 7))
    pts = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    on = np.linalg.inv(wall_t) @ pts
    s, z = on[:2] / on[2]
    seen = (on[2] > 0) & (s >= 0) & (s <= LENGTH_M)  # ahead of the camera, on the face
    seen &= (z >= 0) & (z <= HEIGHT_M)
    assert seen.sum() >= 10
    back = np.linalg.inv(h) @ wall_ref @ np.linalg.inv(wall_t) @ pts[:, seen]
    return float(np.linalg.norm(back[:2] / back[2] - pts[:2, seen], axis=0).max())


def render(texture: np.ndarray, wall: np.ndarray) -> np.ndarray:
    """The frame a camera with wall → image ``wall`` sees of the textured wall."""
    texture_to_wall = np.array([[M_PER_PX, 0.0, 0.0], [0.0, -M_PER_PX, HEIGHT_M], [0.0, 0.0, 1.0]])
    return cv2.warpPerspective(
        texture,
        wall @ texture_to_wall,
        (SHAPE[1], SHAPE[0]),
        flags=cv2.INTER_LINEAR,
        borderValue=(200, 170, 120),
    )


def rendered_wall(
    seed: int,
) -> tuple[list[np.ndarray], list[np.ndarray], list[CameraPrior], list[Any]]:
    """Nine frames of a 40 m wall of smoothed random texture (nothing repeats: no alias to
    find) from oblique views along it, with noise; the true walls → images, the cameras'
    priors 2° and 0.3 m off, and those priors' walls → images."""
    rng = np.random.default_rng(seed)
    size = (round(HEIGHT_M / M_PER_PX), round(LENGTH_M / M_PER_PX), 3)
    texture = cv2.GaussianBlur(rng.integers(0, 256, size).astype(np.uint8), (0, 0), 2.0)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX)
    poses = cameras(pans_deg=(-25.0, -15.0), step_m=2.5)
    true = walls_of(poses)
    frames = [render(texture, w) for w in true]
    frames = [np.clip(f + rng.normal(0, 2.0, f.shape), 0, 255).astype(np.uint8) for f in frames]
    off = walls_of([off_by(p, t, yaw_deg=2.0, shift_m=0.3) for t, p in enumerate(poses)])
    return frames, true, [CameraPrior(K.matrix, w) for w in off], off
