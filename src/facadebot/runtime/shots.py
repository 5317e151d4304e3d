"""Which PTZ positions capture a guard's spans: pure geometry from the pose and the walls.

A guard covers one or more *spans* (a stretch [s0, s1] of one facade wall). Seen from the
camera at the guard, a span spans an angle w between the azimuths of its two ends. One shot
sees the horizontal field of view θ; consecutive shots are ``step = θ (1 − overlap)`` apart,
so a span needs ``n = 1 + ⌈(w − θ) / step⌉`` shots (one when w ≤ θ), centred on the span. The
tilt is the guard's (the goodness assumed the camera tilted up by φ/2). Pans are relative to
the vehicle's yaw at the guard and must lie within the head's range; a shot outside it is
clamped to the limit and says so (the frame then shows part of the span).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from facadebot.camera_geometry import camera_pose
from facadebot.planning.guards import Guard
from facadebot.world import FacadeWall


@dataclass(frozen=True)
class Shot:
    wall_id: int
    span_index: int
    shot: int
    """Index of the shot within its span."""
    n_shots: int
    span_m: tuple[float, float]
    pan_rad: float
    tilt_rad: float
    clamped: bool = False


def wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


def plan_shots(
    guard: Guard,
    walls: tuple[FacadeWall, ...],
    *,
    x_m: float,
    y_m: float,
    yaw_rad: float,
    fov_h_deg: float,
    overlap: float,
    pan_limit_deg: float,
    mount_height_m: float,
    mount_forward_m: float = 0.0,
) -> list[Shot]:
    """Every shot of every span of ``guard`` from the vehicle pose (x, y, yaw)."""
    centre = camera_pose(
        x_m, y_m, yaw_rad, 0.0, 0.0, mount_height_m=mount_height_m, mount_forward_m=mount_forward_m
    ).centre[:2]
    fov = math.radians(fov_h_deg)
    step = fov * (1.0 - overlap)
    limit = math.radians(pan_limit_deg)
    tilt = math.radians(guard.tilt_deg)
    by_id = {w.id: w for w in walls}
    shots: list[Shot] = []
    for k, span in enumerate(guard.spans):
        wall = by_id[span.wall_id]
        ends = [wall.point_at(s)[:2] for s in (span.s0_m, span.s1_m)]
        a0, a1 = (math.atan2(*(p - centre)[::-1]) for p in ends)
        width = wrap(a1 - a0)
        n = 1 if abs(width) <= fov else 1 + math.ceil((abs(width) - fov) / step - 1e-9)
        mid = a0 + width / 2.0
        for j in range(n):
            azimuth = mid + math.copysign(step, width) * (j - (n - 1) / 2.0)
            pan = wrap(azimuth - yaw_rad)
            clamped = abs(pan) > limit
            shots.append(
                Shot(
                    span.wall_id,
                    k,
                    j,
                    n,
                    (span.s0_m, span.s1_m),
                    float(np.clip(pan, -limit, limit)),
                    tilt,
                    clamped,
                )
            )
    return shots
