"""Occluders in front of the wall found by their parallax between viewpoints.

The temporal median removes what moves over the wall from frame to frame; a tree a metre or
two in front of it, seen from two or three guards, sits over the same part of the wall in
every frame — no frame sees behind its crown, the median shows the tree, and nothing is
flagged there (the simulated mission's walls 4 and 6: a tree 1.5–4 m from the wall, the
same 30 m² of wall behind it from every viewpoint). Its parallax gives it away: registered
on the wall's plane, the wall stays put between two frames taken from places metres apart,
while whatever stands in front of it moves — against the cameras' motion, by an amount the
capture geometry predicts for each depth.

The frames are grouped into views (taken from one place: a burst, panned or not — its frames
merged on the canvas, :func:`_composite`); each view is paired
with up to :data:`PARTNERS` views seen from at least ``baseline_m`` away that share most of
the wall with it, and the dense optical flow (DIS) between the two views warped onto the
wall-rectified canvas is compared, pixel by pixel, with the flow a point
:data:`MIN_IN_FRONT_M` in front of the wall on that pixel's ray would have
(:func:`expected_flow`): a pixel whose flow reaches at least that far in that direction,
where the flow is trustworthy (the backward flow undoes it, or it maps one view onto the
other), shows something in front of the wall in that view. Where the two views are so far
apart that such a point moves :data:`SWEEP_FROM_PX` or more, further than dense flow follows
(50 px: DIS finds nothing), a plane sweep along the motion the geometry allows also looks
(:func:`_swept`: the other view moved back as each plane from 1 to 6 m in front of the wall
would move, a pixel matched by one of them and not by the wall). A canvas pixel of the wall where
at least :data:`SHARE` of the frames seeing it (among those paired: a view whose flow cannot
confirm an occluder there votes against it) show an occluder is one the timelines cannot
recover: the pipeline flags it, keeps stage 1 from copying a sample there and lets stage 2
rebuild it, and the rebuild check keeps what stage 2 made there. Behind the wall (a set-back roof) moves with the cameras:
not flagged; a balcony deeper than :data:`MIN_IN_FRONT_M` would be. Only the wall's own
extent is searched (the ground in front of it is in front too). On the simulated mission's
demo this finds the trees of walls 4 and 5 (31 and 27 m², their majority-occluded regions 31
and 32 m²) and nothing on the walls without one. Wall 6's majority-occluded region (19 m², the
edge of a tree at the wall's end) is seen by one view only, from 18 m: no pair judges it, and
no cue here can. On NE49's wall 0 it found 41 m² (the majority-occluded region: 94 m²).

Needs the capture geometry (frames.json with measured captures: each camera's position, the
wall's line and height, the canvas on the wall); without it nothing is flagged.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from .canvas import Canvas, Rectification, warp_into
from .inpaint import TimelinePatches

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
FlowArray = npt.NDArray[np.float32]

MIN_IN_FRONT_M = 1.0
"""A pixel shows an occluder where its flow is at least that of a point this far in front of
the wall (a facade's ledges and sills are shallower; a tree, a car or a person stands
further out)."""
MIN_EXPECTED_PX = 2.0
"""Pairs whose expected flow at a pixel is below this (too short a baseline there) do not
judge it: DIS's flow on a registered wall is 0 ± 0.4 px (99th percentile 0.7)."""
FB_TOL_PX = 1.0
"""The flow is trusted where the backward flow undoes it within this (px) …"""
PATCH_PX = 7
MATCH_GREY = 8.0
"""… or where it maps view s_k onto view k within this (mean absolute grey difference over
PATCH_PX × PATCH_PX): DIS tracks a small textured patch moving over a textured wall one way
and not always the other."""
SHARE = 0.75
"""A canvas pixel is occluded in every view when at least this share of the frames seeing it
(among those paired) show an occluder there."""
MIN_AREA_M2 = 2.0
"""Smaller patches of such pixels are flow noise (a roof's edge: 1.3 m² on the demo's wall 7),
not an occluder hiding the wall in every view (a tree, a parked car; a person walks on)."""
MAX_SIDE_PX = 1024
"""Flow is computed on the canvas scaled down to at most this on its longer side."""
SWEEP_FROM_PX = 12.0
"""Pairs whose expected flow (a point :data:`MIN_IN_FRONT_M` in front) is at least this on
most of what they judge are also swept (:func:`_swept`): dense flow loses such motion."""
SWEEP_RATIO = 0.5
"""A pixel shows an occluder in the sweep where a depth in front matches it within this share
of the wall's own mismatch and of its patch's texture …"""
SWEEP_MIN_GREY = 2.0
"""… where the wall's mismatch is at least this (a bare, untextured wall matches anything)."""
SWEEP_MAX_M = 6.0
SWEEP_MAX_SHARE = 0.75
"""The sweep tries depths up to :data:`SWEEP_MAX_M` in front of the wall and at most this
share of the nearer camera's distance from it."""
SWEEP_SCALE = 0.5
"""The sweep runs on the flow's canvas scaled by this …"""
SWEEP_STEP_PX = 0.5
"""… with depths this far apart in motion (its pixels) …"""
SWEEP_MAX_STEPS = 320
"""… and at most this many, the nearest the wall first: what moves more than 160 px (at the
sweep's scale) beyond a point :data:`MIN_IN_FRONT_M` in front is not searched (a tree by the
wall moves far less; on the bench's 0.02 m/px canvas, 8 m out, views 4 m apart: up to 4.5 m
in front) …"""
SWEEP_CANDIDATES = 2000
"""… chosen among this many evenly spaced ones."""
SAME_PLACE_M = 0.3
"""Frames taken within this of each other are one view."""
PARTNERS = 3
"""Each view is compared with at most this many views from elsewhere …"""
MIN_SHARED = 0.05
"""… each sharing at least this share of the wall it sees."""


@dataclass(frozen=True)
class WallGeometry:
    """Where the wall and the cameras were: the wall's line (x, y metres, from start to end),
    its height, and each frame's camera centre (x, y, z metres; None where unknown)."""

    start: tuple[float, float]
    end: tuple[float, float]
    height_m: float
    cameras: Sequence[tuple[float, float, float] | None]

    def subset(self, frames: Sequence[int]) -> WallGeometry:
        return WallGeometry(self.start, self.end, self.height_m, [self.cameras[i] for i in frames])


@dataclass(frozen=True)
class _Frame:
    """Canvas pixels → wall points: u = (s + margin) / m − x0, v = (height + margin − z) / m − y0."""

    origin: FloatArray
    along: FloatArray
    normal: FloatArray
    m: float
    margin: float
    x0: float
    y0: float
    height: float
    length: float

    def wall_points(
        self, u: FloatArray, v: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        s = (u + self.x0) * self.m - self.margin
        z = self.height + self.margin - (v + self.y0) * self.m
        pts = self.origin + s[..., None] * self.along + z[..., None] * np.array([0.0, 0.0, 1.0])
        return pts, s, z

    def to_canvas(self, pts: FloatArray) -> tuple[FloatArray, FloatArray]:
        s = (pts - self.origin) @ self.along
        z = pts[..., 2]
        return (s + self.margin) / self.m - self.x0, (
            self.height + self.margin - z
        ) / self.m - self.y0


def _wall_frame(geometry: WallGeometry, canvas: Canvas, rect: Rectification) -> _Frame | None:
    start = np.array([*geometry.start, 0.0])
    end = np.array([*geometry.end, 0.0])
    length = float(np.linalg.norm(end - start))
    if length <= 0 or canvas.m_per_px is None:
        return None
    along = (end - start) / length
    normal = np.array([-along[1], along[0], 0.0])
    m = rect.m_per_px
    margin = ((rect.bounds[2] - rect.bounds[0]) * m - length) / 2.0
    shift = canvas.offset @ np.linalg.inv(rect.from_reference)
    shift = shift / shift[2, 2]
    x0, y0 = -float(shift[0, 2]), -float(shift[1, 2])
    return _Frame(start, along, normal, m, margin, x0, y0, geometry.height_m, length)


def expected_flow(
    wall: _Frame,
    here: FloatArray,
    there: FloatArray,
    u: FloatArray,
    v: FloatArray,
    in_front_m: float = MIN_IN_FRONT_M,
) -> tuple[FloatArray, FloatArray]:
    """The canvas flow (du, dv) from the camera at ``here`` to the one at ``there`` of a point
    ``in_front_m`` in front of the wall on the ray of ``here`` through canvas pixel (u, v):
    where that point falls on the wall seen from ``there``, less where it falls from
    ``here``."""
    pts, _s, _z = wall.wall_points(u, v)
    d_here = float((here - wall.origin) @ wall.normal)
    d_there = float((there - wall.origin) @ wall.normal)
    side = math.copysign(1.0, d_here)
    d_here, d_there = abs(d_here), d_there * side
    if d_here <= in_front_m or d_there <= in_front_m:
        return np.zeros_like(u), np.zeros_like(v)
    point = here + (1.0 - in_front_m / d_here) * (pts - here)
    seen = there + (d_there / (d_there - in_front_m)) * (point - there)
    pu, pv = wall.to_canvas(seen)
    return pu - u, pv - v


def _swept(
    wall: _Frame,
    here: FloatArray,
    there: FloatArray,
    scale: float,
    grey: npt.NDArray[np.uint8],
    other: npt.NDArray[np.uint8],
    where: BoolArray,
) -> BoolArray:
    """Where view ``grey`` (camera ``here``) shows something in front of the wall, by a plane
    sweep against view ``other`` (camera ``there``), both on the canvas scaled by ``scale``,
    searched within ``where``: ``other`` is moved back as a plane ``e`` in front of the wall
    would move (:func:`expected_flow`; between two planes parallel to the wall that is an
    affine map of the canvas), for ``e`` from :data:`MIN_IN_FRONT_M` to :data:`SWEEP_MAX_M`
    in steps of at most :data:`SWEEP_STEP_PX` of motion, and a pixel shows an occluder where
    the wall itself (e = 0) does not match it (a patch's mean absolute grey difference, each
    patch less its mean — an exposure step between the views does not count — of at least
    :data:`SWEEP_MIN_GREY`) and one of those depths does, within :data:`SWEEP_RATIO` of the
    wall's mismatch and of the patch's own texture (two unrelated patches of a texture differ
    by about as much as it varies: the best of a hundred wrong depths is no match). Dense flow
    loses a match more than a few tens of pixels away (two views of a wall from either side
    of a building's corner); the sweep searches only along the line the geometry allows, as
    far as it allows."""
    nothing = np.zeros(grey.shape, bool)
    d_here = abs(float((here - wall.origin) @ wall.normal))
    d_there = abs(float((there - wall.origin) @ wall.normal))
    e_max = min(SWEEP_MAX_M, SWEEP_MAX_SHARE * min(d_here, d_there))
    h, w = grey.shape
    hs, ws = max(1, round(h * SWEEP_SCALE)), max(1, round(w * SWEEP_SCALE))
    inside = cv2.resize(where.astype(np.uint8), (ws, hs), interpolation=cv2.INTER_NEAREST) > 0
    if e_max <= MIN_IN_FRONT_M or not inside.any():
        return nothing
    at = scale * ws / w  # canvas pixels → sweep pixels
    patch = (PATCH_PX, PATCH_PX)

    def sized(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
        return np.asarray(cv2.resize(image, (ws, hs), interpolation=cv2.INTER_AREA), np.float32)

    def cost(moved: npt.NDArray[np.float32], base: npt.NDArray[np.float32]) -> FloatArray:
        return np.asarray(
            cv2.boxFilter(np.abs(base - moved + cv2.boxFilter(moved, -1, patch)), -1, patch)
        )

    this, other_f = sized(grey), sized(other)
    base = this - cv2.boxFilter(this, -1, patch)
    at_wall = cost(other_f, base)
    texture = cv2.boxFilter(np.abs(base), -1, patch)
    # Only where the wall does not match may something stand in front: the depths are tried
    # on that part's bounding box (with a patch's margin), its corners setting their steps.
    asked = inside & (at_wall >= SWEEP_MIN_GREY)
    rows, cols = np.nonzero(asked)
    if rows.size == 0:
        return nothing
    pad = PATCH_PX
    r0, r1 = max(0, int(rows.min()) - pad), min(hs, int(rows.max()) + pad + 1)
    c0, c1 = max(0, int(cols.min()) - pad), min(ws, int(cols.max()) + pad + 1)
    corners = np.array([[c0, r0], [c1, r0], [c1, r1], [c0, r1]], np.float64)

    def moved_to(e: float, pts: FloatArray) -> FloatArray:
        u, v = pts[:, 0] / at, pts[:, 1] / at
        du, dv = expected_flow(wall, here, there, u, v, e)
        return np.stack([(u + du) * at, (v + dv) * at], axis=1)

    # An affine map moves a point of the box at most as far as it moves one of its corners.
    last = moved_to(MIN_IN_FRONT_M, corners)
    depths = [MIN_IN_FRONT_M]
    for e in np.linspace(MIN_IN_FRONT_M, e_max, SWEEP_CANDIDATES)[1:]:
        now = moved_to(float(e), corners)
        if np.abs(now - last).max() >= SWEEP_STEP_PX:
            if len(depths) >= SWEEP_MAX_STEPS:
                break
            depths.append(float(e))
            last = now
    crop = base[r0:r1, c0:c1]
    tri = corners[:3].astype(np.float32)
    best = np.full(crop.shape, np.inf)
    for e in depths:
        affine = cv2.getAffineTransform(tri, moved_to(e, corners[:3]).astype(np.float32))
        affine[:, 2] += affine[:, :2] @ np.array([c0, r0], np.float64)  # crop → its place
        moved = cv2.warpAffine(
            other_f,
            affine,
            (c1 - c0, r1 - r0),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        best = np.minimum(best, cost(moved, crop))
    matched = np.zeros((hs, ws), bool)
    matched[r0:r1, c0:c1] = best <= SWEEP_RATIO * np.minimum(at_wall, texture)[r0:r1, c0:c1]
    shown = asked & matched
    full = cv2.resize(shown.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
    return np.asarray(full & where)


def _composite(
    frames: Sequence[npt.NDArray[np.uint8]],
    to_canvas: Sequence[FloatArray],
    view: Sequence[int],
    small: FloatArray,
    w: int,
    h: int,
) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.int32]]:
    """One view's frames on the (scaled) canvas, grey: per pixel the median of the frames
    that see it, and how many do. Frames taken from one place agree on everything they see,
    whatever its depth (they differ only by the camera's turn: a homography for every point
    whatever its depth), so a burst that panned over the wall is one wide view, not only its
    first frame's part."""
    stack = np.full((len(view), h, w), np.nan, np.float32)
    for n, i in enumerate(view):
        frame = frames[i]
        grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        warped, ok = warp_into(grey, small @ to_canvas[i], 0, 0, w, h)
        seen = ok.reshape(h, w)
        stack[n][seen] = warped.reshape(h, w)[seen]
    count = np.isfinite(stack).sum(axis=0).astype(np.int32)
    if len(view) == 1:
        merged = np.nan_to_num(stack[0])
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # pixels no frame sees
            merged = np.nan_to_num(np.nanmedian(stack, axis=0))
    return np.clip(merged, 0, 255).astype(np.uint8), count


def _views(cameras: Sequence[FloatArray | None]) -> list[list[int]]:
    """The frames grouped by where they were taken from (within :data:`SAME_PLACE_M`): a
    burst is one view, and its frames would only repeat each other's flow."""
    views: list[list[int]] = []
    where: list[FloatArray] = []
    for k, c in enumerate(cameras):
        if c is None:
            continue
        for v, w in enumerate(where):
            if np.hypot(*(c - w)[:2]) < SAME_PLACE_M:
                views[v].append(k)
                break
        else:
            views.append([k])
            where.append(c)
    return views


def _partners(
    cameras: Sequence[FloatArray], valids: Sequence[BoolArray], baseline_m: float
) -> list[list[int]]:
    """Per view (``cameras``, ``valids``: its camera and where it sees the wall), the views
    from at least ``baseline_m`` away that share most of the wall with it — at most
    :data:`PARTNERS`, each sharing at least :data:`MIN_SHARED` of it."""
    out: list[list[int]] = []
    for k, here in enumerate(cameras):
        own = int(valids[k].sum())
        scored = []
        for s, there in enumerate(cameras):
            if s == k or np.hypot(*(there - here)[:2]) < baseline_m:
                continue
            shared = int((valids[k] & valids[s]).sum())
            if own and shared >= MIN_SHARED * own:
                scored.append((-shared, s))
        out.append([s for _n, s in sorted(scored)[:PARTNERS]])
    return out


@dataclass(frozen=True)
class InFront:
    """What :func:`occluded_in_every_view` found."""

    mask: BoolArray
    """Canvas pixels of the wall an occluder in front of it hides in (nearly) every view."""
    views_paired: int
    """Views (frames taken from one place) compared with at least one from elsewhere."""
    flagged_px: int


def occluded_in_every_view(
    frames: Sequence[npt.NDArray[np.uint8]],
    to_canvas: Sequence[FloatArray],
    canvas: Canvas,
    rect: Rectification | None,
    geometry: WallGeometry | None,
    baseline_m: float,
    *,
    sweep_from_px: float = SWEEP_FROM_PX,
) -> InFront:
    """The module docstring's mask (all False without the geometry or any pair of frames from
    ``baseline_m`` apart); pairs whose expected flow reaches ``sweep_from_px`` are also swept
    (``math.inf``: dense flow alone)."""
    empty = InFront(np.zeros((canvas.height, canvas.width), bool), 0, 0)
    if rect is None or geometry is None or canvas.m_per_px is None:
        return empty
    wall = _wall_frame(geometry, canvas, rect)
    if wall is None:
        return empty
    scale = min(1.0, MAX_SIDE_PX / max(canvas.width, canvas.height))
    w, h = max(1, round(canvas.width * scale)), max(1, round(canvas.height * scale))
    small = np.diag([scale, scale, 1.0])
    cameras = [None if c is None else np.asarray(c, float) for c in geometry.cameras]
    views = _views(cameras)
    uu, vv = np.meshgrid(
        np.arange(w, dtype=np.float64) / scale, np.arange(h, dtype=np.float64) / scale
    )
    _pts, s, z = wall.wall_points(uu, vv)
    on_wall = (s >= 0) & (s <= wall.length) & (z >= 0) & (z <= wall.height)
    greys, valids, counts = [], [], []
    for view in views:
        grey, covered = _composite(frames, to_canvas, view, small, w, h)
        greys.append(grey)
        valids.append((covered > 0) & on_wall)
        counts.append(covered)
    centres = [cameras[view[0]] for view in views]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)  # type: ignore[attr-defined]
    gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    partners = _partners(centres, valids, baseline_m)  # type: ignore[arg-type]
    judged_by = [np.zeros((h, w), bool) for _ in views]  # a view that cannot confirm an
    shown_by = [np.zeros((h, w), bool) for _ in views]  # occluder there votes against it

    def judge(k: int, s_k: int, forward: FlowArray, backward: FlowArray) -> None:
        """View k against view s_k, with the flows k → s_k and s_k → k."""
        here, there = centres[k], centres[s_k]
        assert here is not None
        assert there is not None
        gu, gv = expected_flow(wall, here, there, uu, vv)
        gu, gv = gu * scale, gv * scale
        g2 = gu * gu + gv * gv
        judged = valids[k] & valids[s_k] & (g2 >= MIN_EXPECTED_PX**2)
        if not judged.any():
            return
        # The flow is taken where it explains the two views: view s_k moved back by it
        # matches view k (a patch's mean grey difference), or the backward flow undoes it —
        # not at occlusion edges.
        moved = cv2.remap(
            greys[s_k].astype(np.float32),
            gx + forward[..., 0],
            gy + forward[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=-1e4,
        )
        diff = cv2.boxFilter(np.abs(greys[k].astype(np.float32) - moved), -1, (PATCH_PX, PATCH_PX))
        back = cv2.remap(
            backward,
            gx + forward[..., 0],
            gy + forward[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=(1e3, 1e3),
        )
        consistent = np.hypot(*(forward + back).transpose(2, 0, 1)) <= FB_TOL_PX
        agree = consistent | (diff <= MATCH_GREY)
        reach = (forward[..., 0] * gu + forward[..., 1] * gv) / np.maximum(g2, 1e-9)
        judged_by[k] |= judged
        shown_by[k] |= judged & agree & (reach >= 1.0)
        if float(np.median(g2[judged])) >= sweep_from_px**2:
            shown_by[k] |= _swept(wall, here, there, scale, greys[k], greys[s_k], judged)

    # Each pair of views once: its two flows serve both directions it is judged in.
    pairs = sorted({(min(k, s_k), max(k, s_k)) for k, ss in enumerate(partners) for s_k in ss})
    for a, b in pairs:
        ab = dis.calc(greys[a], greys[b], None)
        ba = dis.calc(greys[b], greys[a], None)
        if b in partners[a]:
            judge(a, b, ab, ba)
        if a in partners[b]:
            judge(b, a, ba, ab)
    seen = np.zeros((h, w), np.int32)
    hidden = np.zeros((h, w), np.int32)
    paired = 0
    for k in range(len(views)):
        if judged_by[k].any():
            paired += 1
            seen += judged_by[k] * counts[k]
            hidden += shown_by[k] * counts[k]
    if not paired:
        return empty
    mask = (seen > 0) & (hidden >= SHARE * seen)
    mask = cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    count, labels, stats, _c = cv2.connectedComponentsWithStats(mask, connectivity=8)
    min_px = MIN_AREA_M2 / (wall.m / scale) ** 2
    keep = np.zeros(count, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_px
    small_mask = keep[labels].astype(np.uint8)
    full = (
        cv2.resize(small_mask, (canvas.width, canvas.height), interpolation=cv2.INTER_NEAREST) > 0
    )
    return InFront(full, paired, int(full.sum()))


class WithoutOccluded:
    """A timeline (:class:`.inpaint.TimelinePatches`) whose samples at the ``mask``'s pixels
    are never background: stage 1 copies no sample there (every view shows the occluder), and
    stage 2 rebuilds them."""

    def __init__(self, timeline: TimelinePatches, mask: BoolArray) -> None:
        self.timeline = timeline
        self.mask = mask

    def __call__(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[npt.NDArray[np.float32], BoolArray, npt.NDArray[np.float32]]:
        samples, valid, p_back = self.timeline(y0, y1, x0, x1)
        hidden = self.mask[None, y0:y1, x0:x1]
        return samples, valid, np.where(hidden, 0.0, p_back).astype(np.float32)
