"""Which PTZ positions capture a guard's spans: pure geometry from the pose and the walls.

A guard covers one or more *spans* (a stretch [s0, s1] of one facade wall). Seen from the
camera at the guard, a span spans an angle w between the azimuths of its two ends. One shot
sees the horizontal field of view θ; consecutive shots are ``step = θ (1 − overlap)`` apart,
so a span needs ``n = 1 + ⌈(w − θ) / step⌉`` shots (one when w ≤ θ), centred on the span. The
tilt is the guard's (the goodness assumed the camera tilted up by φ/2), and where the wall's
top is not in view at that tilt — a tall wall close by, a guard in an alley — further rows
are tilted up by ``φ (1 − overlap)`` each (at most ``max_rows``) until the top row frames
the top of the wall as seen from the span's nearest point. Pans are relative to
the vehicle's yaw at the guard and must lie within the head's range; a shot outside it is
clamped to the limit and says so (the frame then shows part of the span).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from shapely.geometry import LineString, Point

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
    row: int = 0
    """Which row of tilts (0: the guard's)."""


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
    fov_v_deg: float | None = None,
    max_rows: int = 1,
    tilt_max_deg: float = 90.0,
    min_seen: float = 0.0,
) -> list[Shot]:
    """Every shot of every span of ``guard`` from the vehicle pose (x, y, yaw): its pans, in
    rows of tilts where the wall is taller than one row sees (``fov_v_deg``, ``max_rows``;
    no row above ``tilt_max_deg``, the head's limit; none where one row sees ``min_seen`` of
    the wall's height)."""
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
        rows = tilt_rows(
            tilt,
            LineString(ends).distance(Point(centre)),
            wall.height_m,
            mount_height_m,
            fov_v_deg,
            overlap,
            max_rows,
            tilt_max_deg,
            min_seen,
        )
        for r, row_tilt in enumerate(rows):
            for j in range(n):
                azimuth = mid + math.copysign(step, width) * (j - (n - 1) / 2.0)
                pan = wrap(azimuth - yaw_rad)
                clamped = abs(pan) > limit
                shots.append(
                    Shot(
                        span.wall_id,
                        k,
                        r * n + j,
                        n * len(rows),
                        (span.s0_m, span.s1_m),
                        float(np.clip(pan, -limit, limit)),
                        row_tilt,
                        clamped,
                        r,
                    )
                )
    return shots


def widen_at_joints(
    guard: Guard, others: Iterable[Guard], walls: tuple[FacadeWall, ...], overlap_m: float
) -> Guard:
    """``guard`` with its spans widened where they meet another guard's span on the same wall
    with less than ``overlap_m`` of wall in common (``[scan] joint_overlap_m``).

    At each end of a span, the wall it shares with the other spans that reach beyond that
    end is measured (one that also reaches past the span's other end shares all of it);
    where the most any shares is less than ``overlap_m`` (or they leave a gap), the end
    moves out by half the shortfall — the neighbour, computing the same from its side, moves
    its own end by the other half, so that the two share exactly ``overlap_m``. Ends at the
    wall's ends and ends with no span beyond them stay; widening stops at the wall's ends.
    Pure: the daemon derives it again from the same guards after a restart (the frames'
    ``span_m``).
    """
    if overlap_m <= 0:
        return guard
    by_id = {w.id: w for w in walls}
    pool = list(others)
    spans = []
    for span in guard.spans:
        length = by_id[span.wall_id].length_m
        same = [o for g in pool for o in g.spans if o.wall_id == span.wall_id]
        s0, s1 = span.s0_m, span.s1_m
        below = [
            math.inf if o.s1_m >= span.s1_m else o.s1_m - span.s0_m
            for o in same
            if o.s0_m < span.s0_m
        ]
        if below and max(below) < overlap_m:
            s0 = max(0.0, span.s0_m - (overlap_m - max(below)) / 2.0)
        above = [
            math.inf if o.s0_m <= span.s0_m else span.s1_m - o.s0_m
            for o in same
            if o.s1_m > span.s1_m
        ]
        if above and max(above) < overlap_m:
            s1 = min(length, span.s1_m + (overlap_m - max(above)) / 2.0)
        spans.append(
            span if (s0, s1) == (span.s0_m, span.s1_m) else replace(span, s0_m=s0, s1_m=s1)
        )
    return replace(guard, spans=tuple(spans))


def tilt_rows(
    tilt_rad: float,
    distance_m: float,
    height_m: float,
    camera_m: float,
    fov_v_deg: float | None,
    overlap: float,
    max_rows: int,
    tilt_max_deg: float = 90.0,
    min_seen: float = 0.0,
) -> list[float]:
    """The tilts of a span's rows, seen from ``distance_m`` by a camera ``camera_m`` above
    the ground: the guard's, then up by ``φ (1 − overlap)`` each until the top row's upper
    edge reaches the wall's top (``height_m``), at most ``max_rows``, evenly spaced, none
    above ``tilt_max_deg`` — unless the guard's row already sees ``min_seen`` of the wall's
    height (every row costs a head move, a settle and a burst, and each frame the worker's
    registration)."""
    if fov_v_deg is None or max_rows <= 1:
        return [tilt_rad]
    half = math.radians(fov_v_deg) / 2.0
    d = max(distance_m, 0.1)
    seen_m = camera_m + d * math.tan(min(tilt_rad + half, math.pi / 2 - 1e-3))
    if min_seen > 0 and seen_m >= min_seen * height_m:
        return [tilt_rad]
    top_edge = math.atan2(height_m - camera_m, d)
    step = 2.0 * half * (1.0 - overlap)
    highest = min(top_edge - half, tilt_rad + (max_rows - 1) * step, math.radians(tilt_max_deg))
    if highest <= tilt_rad + 1e-9:
        return [tilt_rad]
    n = 1 + math.ceil((highest - tilt_rad) / step - 1e-9)
    return [float(t) for t in np.linspace(tilt_rad, highest, n)]
