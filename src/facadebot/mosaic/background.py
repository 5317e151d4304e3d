"""Background likelihood of each timeline sample, from motion and appearance.

Korah & Rasmussen (IEEE TIP 2007) combine "appearance and motion cues", training
appearance classifiers "from a coarse motion-based segmentation"; only the abstract is
available to us, so this is our definition, in that spirit:

- **motion**: after registration the facade (the dominant plane) is stationary in the canvas,
  while anything off the plane moves with its own parallax. A sample's motion residual
  r_t(x) is the smaller, over its aligned temporal neighbours s = t ± 1, of the 5 × 5 mean of
  |W_t − W_s| (grey levels, mean over channels); p_motion = exp(−r² / 2σ_r²).
- **appearance**: colour histograms (8 bins per channel) of the background — median-mosaic
  pixels outside the MAD outlier mask — and of the foreground — samples inside the outlier
  mask whose motion residual exceeds :data:`MOVING_GREY` (the coarse motion segmentation);
  p_app(c) = (h_b(c) + ε) / (h_b(c) + h_f(c) + 2ε) with both histograms normalised. Where
  the frames say where they were seen from (a robot's captures: bursts from one place, pans
  about one centre — no parallax between neighbours in order), that segmentation compares
  each frame with the frames seen from elsewhere instead (:func:`parallax_neighbours`): a
  tree in front of the wall moves between two guards, not within a burst.
- p_back = p_app · p_motion.

The motion cue alone fails exactly where timeline inpainting is needed — inside a far, flat
occluder that barely moves — and the appearance cue, trained where motion is reliable,
carries it there.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from .canvas import Canvas, Robust, footprint, overlapping, tile_size, warp_into

FloatArray = npt.NDArray[np.float32]
IntArray = npt.NDArray[np.int64]
BINS = 8
MOVING_GREY = 12.0
SIGMA_R = 10.0
EPS = 1e-4
CACHE_TILES = 6
CACHE_OVERLAP_PX = 32
FOREGROUND_P = 0.25
"""A colour with p_app below this is foreground enough to join the target region
(:func:`extend_with_appearance`): three times likelier foreground than background."""
SEEN_PAST_SHARE = 0.25
"""A foreground-looking region larger than the outliers it touches still joins the target
region where two frames saw past the median over at least this share of it
(:func:`extend_with_appearance`'s ``seen_past``)."""

SeenPast = Callable[[npt.NDArray[np.bool_], tuple[int, int, int, int]], npt.NDArray[np.bool_]]
"""``(where, (y0, y1, x0, x1)) → hits``: the pixels of ``where`` inside the box at which two
frames saw past the median (:meth:`.regions.Evidence.seen_past`), the box's size."""


def _bin(colors: npt.NDArray[Any]) -> npt.NDArray[np.int64]:
    q = np.clip((colors.astype(np.float32) * BINS / 256.0).astype(np.int64), 0, BINS - 1)
    if q.shape[-1] == 1:
        return np.asarray(q[..., 0], dtype=np.int64)
    return np.asarray(q[..., 0] * BINS * BINS + q[..., 1] * BINS + q[..., 2], dtype=np.int64)


def _residual(
    stack: FloatArray,
    valid: npt.NDArray[np.bool_],
    index: Sequence[int] | None = None,
    parallax: Sequence[Sequence[int]] | None = None,
) -> FloatArray:
    """Per sample, the 5 × 5 mean |W_t − W_s| to its nearer-agreeing valid neighbour s
    (``index``: the frame number of each stack entry, when the stack holds a subset).

    The neighbours are t ± 1 — in a video, the next frames see the scene from a little
    further on, so anything off the facade's plane has moved — unless ``parallax`` (per frame
    number, the frames seen from another viewpoint: :func:`parallax_neighbours`) names some
    that are valid there: a robot's burst of frames from one place (and a pan about one
    centre) shows no parallax at all, and against t ± 1 a tree in front of the wall looks as
    still as the wall. (Only the foreground's colours are learnt so: against frames from
    elsewhere the wall behind the tree disagrees as much as the tree does.)"""
    n = len(stack)
    frame = list(range(n)) if index is None else list(index)
    pos = {f: i for i, f in enumerate(frame)}
    pairs: dict[tuple[int, int], FloatArray] = {}

    def residual(t: int, s: int) -> FloatArray:
        key = (min(t, s), max(t, s))  # symmetric: computed once per pair
        if key not in pairs:
            both = (valid[t] & valid[s]).astype(np.float32)
            diff = np.abs(stack[t] - stack[s]).mean(axis=2) * both
            num = cv2.boxFilter(diff, -1, (5, 5), normalize=False)
            den = cv2.boxFilter(both, -1, (5, 5), normalize=False)
            pairs[key] = np.where(den > 0, num / np.maximum(den, 1), np.inf).astype(np.float32)
        return pairs[key]

    out = np.full(stack.shape[:3], np.inf, np.float32)
    for t in range(n):
        for f in (frame[t] - 1, frame[t] + 1):
            if f in pos:
                out[t] = np.minimum(out[t], residual(t, pos[f]))
        if parallax is None:
            continue
        far = np.full(stack.shape[1:3], np.inf, np.float32)
        for f in parallax[frame[t]]:
            if f in pos:
                far = np.minimum(far, residual(t, pos[f]))
        out[t] = np.where(np.isfinite(far), far, out[t])
    return np.where(valid, out, np.inf).astype(np.float32)


def parallax_neighbours(
    viewpoints: Sequence[Sequence[float] | None],
    boxes: Sequence[tuple[float, float, float, float]],
    baseline_m: float,
    count: int = 2,
) -> list[tuple[int, ...]]:
    """Per frame, the ``count`` frames seen from at least ``baseline_m`` away (its
    ``viewpoint``, e.g. the robot's position at the capture) that overlap it most on the
    canvas (``boxes``: x0, y0, x1, y1); () for a frame without a viewpoint."""
    out: list[tuple[int, ...]] = []
    for k, here in enumerate(viewpoints):
        if here is None:
            out.append(())
            continue
        bx0, by0, bx1, by1 = boxes[k]
        scored = []
        for s, there in enumerate(viewpoints):
            if s == k or there is None:
                continue
            if float(np.hypot(*(np.asarray(there[:2]) - np.asarray(here[:2])))) < baseline_m:
                continue
            sx0, sy0, sx1, sy1 = boxes[s]
            area = max(0.0, min(bx1, sx1) - max(bx0, sx0)) * max(0.0, min(by1, sy1) - max(by0, sy0))
            if area > 0:
                scored.append((-area, s))
        out.append(tuple(s for _, s in sorted(scored)[:count]))
    return out


@dataclass(frozen=True, slots=True)
class _Window:
    """A cached canvas window's timelines, its top left at (y0, x0), and each sample's frame."""

    y0: int
    x0: int
    stack: FloatArray
    valid: npt.NDArray[np.bool_]
    p: FloatArray
    frames: IntArray


def _seen_from(
    viewpoints: Sequence[Sequence[float] | None] | None, n: int
) -> npt.NDArray[np.float64]:
    """(n, 2): each frame's viewpoint in metres (x, y), NaN where it has none."""
    out = np.full((n, 2), np.nan)
    for k, here in enumerate(viewpoints or ()):
        if here is not None:
            out[k] = np.asarray(here[:2], dtype=float)
    return out


@dataclass(frozen=True, slots=True)
class _Plane:
    """One frame's samples over its canvas footprint, whose top left is (y0, x0)."""

    y0: int
    x0: int
    stack: FloatArray
    valid: npt.NDArray[np.bool_]
    p: FloatArray


class BackgroundModel:
    """Timelines of a registered sequence with each sample's background likelihood."""

    def __init__(
        self,
        frames: Sequence[npt.NDArray[Any]],
        to_canvas: Sequence[npt.NDArray[np.float64]],
        canvas: Canvas,
        robust: Robust,
        outliers: npt.NDArray[np.bool_],
        *,
        tile_px: int = 512,
        budget_mb: float = 2048.0,
        viewpoints: Sequence[Sequence[float] | None] | None = None,
        baseline_m: float = 0.5,
    ) -> None:
        self.frames = list(frames)
        self.to_canvas = list(to_canvas)
        self.canvas = canvas
        channels = 1 if self.frames[0].ndim == 2 else self.frames[0].shape[2]
        self.channels = channels
        self.boxes = [
            footprint(f.shape, h) for f, h in zip(self.frames, self.to_canvas, strict=True)
        ]
        self.parallax: list[tuple[int, ...]] | None = None
        """Per frame, the frames its motion residual is taken against (seen from elsewhere)."""
        self._seen_from = _seen_from(viewpoints, len(self.frames))
        self.baseline_m = baseline_m
        if viewpoints is not None and baseline_m > 0:
            self.parallax = parallax_neighbours(viewpoints, self.boxes, baseline_m)
            if not any(self.parallax):
                self.parallax = None
        seen = robust.count > 0
        hb = np.bincount(_bin(robust.median[seen & ~outliers]).ravel(), minlength=BINS**3).astype(
            np.float64
        )
        hf = np.zeros(BINS**3)
        tile = tile_size(len(self.frames), channels, budget_mb, tile_px)
        for y0 in range(0, canvas.height, tile):
            for x0 in range(0, canvas.width, tile):
                h, w = min(tile, canvas.height - y0), min(tile, canvas.width - x0)
                if not outliers[y0 : y0 + h, x0 : x0 + w].any():
                    continue
                stack, valid, r, _ = self._window(y0, y0 + h, x0, x0 + w, parallax=True)
                fg = (
                    valid
                    & (r > MOVING_GREY)
                    & np.isfinite(r)
                    & outliers[None, y0 : y0 + h, x0 : x0 + w]
                )
                if fg.any():
                    hf += np.bincount(_bin(stack[fg]).ravel(), minlength=BINS**3)
        hb /= max(hb.sum(), 1.0)
        hf /= max(hf.sum(), 1.0)
        self.p_app = ((hb + EPS) / (hb + hf + 2 * EPS)).astype(np.float32)
        self.foreground_samples = int(hf.sum() > 0)
        # The whole canvas's timelines at once when they fit half the budget (the usual case);
        # else each frame's samples over its own footprint only, when those fit (a long wall
        # seen from several guards: each frame covers a small part of the canvas); otherwise
        # every call warps its own window.
        need_mb = len(self.frames) * canvas.height * canvas.width * (channels + 2) * 4 / 1024**2
        self._all: tuple[FloatArray, npt.NDArray[np.bool_], FloatArray] | None = None
        self._planes: list[_Plane | None] | None = None
        self._plane_list: list[_Plane] = []
        self._plane_frames = np.zeros(0, np.int64)
        self._plane_boxes = np.zeros((0, 4), np.int64)
        """The planes there are, and their (y0, y1, x0, x1): a patch looks its planes up."""
        if need_mb <= budget_mb / 2:
            stack, valid = self._stack(0, canvas.height, 0, canvas.width)
            self._all = (stack, valid, self.likelihood(stack, valid))
        else:
            boxes = [self._pixel_box(b) for b in self.boxes]
            areas = sum((y1 - y0) * (x1 - x0) for y0, y1, x0, x1 in boxes)
            if areas * (4 * channels + 5) / 1024**2 <= budget_mb / 2:
                self._planes = [self._plane(k, box) for k, box in enumerate(boxes)]
                self._plane_list = [pl for pl in self._planes if pl is not None]
                self._plane_frames = np.array(
                    [k for k, pl in enumerate(self._planes) if pl is not None], np.int64
                )
                self._plane_boxes = np.array(
                    [
                        (pl.y0, pl.y0 + pl.valid.shape[0], pl.x0, pl.x0 + pl.valid.shape[1])
                        for pl in self._plane_list
                    ],
                    np.int64,
                ).reshape(-1, 4)
        # Otherwise windows of the canvas, overlapping by CACHE_OVERLAP_PX so that any patch up
        # to that size lies inside one, are built when first asked for and the last
        # CACHE_TILES of them kept: the fill front moves a few pixels at a time, so most
        # look-ups slice a window already built instead of warping every frame again.
        per_px_mb = len(self.frames) * (4 * channels + 5) / 1024**2
        side = int(np.sqrt(budget_mb / 2 / CACHE_TILES / per_px_mb))
        self._cache_side = max(2 * CACHE_OVERLAP_PX, min(512, side))
        self._cache: OrderedDict[tuple[int, int], _Window] = OrderedDict()

    def _stack(
        self, y0: int, y1: int, x0: int, x1: int, index: Sequence[int] | None = None
    ) -> tuple[FloatArray, npt.NDArray[np.bool_]]:
        """Samples and validity of the frames ``index`` (all by default) in a canvas window."""
        h, w = y1 - y0, x1 - x0
        which = range(len(self.frames)) if index is None else index
        stack = np.zeros((len(which), h, w, self.channels), np.float32)
        valid = np.zeros((len(which), h, w), bool)
        for t, k in enumerate(which):
            warped, ok = warp_into(self.frames[k], self.to_canvas[k], x0, y0, w, h)
            stack[t] = warped.reshape(h, w, self.channels)
            valid[t] = ok
        return stack, valid

    def looks_like_background(
        self, image: npt.NDArray[np.float32], p_min: float
    ) -> npt.NDArray[np.bool_]:
        """Pixels whose colour is not distinctly foreground (p_app ≥ ``p_min``)."""
        return np.asarray(self.p_app[_bin(image)] >= p_min, dtype=bool)

    def likelihood(
        self, stack: FloatArray, valid: npt.NDArray[np.bool_], index: Sequence[int] | None = None
    ) -> FloatArray:
        return self._p_back(stack, valid, _residual(stack, valid, index))

    def _p_back(self, stack: FloatArray, valid: npt.NDArray[np.bool_], r: FloatArray) -> FloatArray:
        p_motion = np.exp(-np.square(np.where(np.isfinite(r), r, 1e3)) / (2 * SIGMA_R**2))
        p_app = self.p_app[_bin(stack)]
        return np.where(valid, p_app * p_motion, 0.0).astype(np.float32)

    def _window(
        self, y0: int, y1: int, x0: int, x1: int, parallax: bool = False
    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray, IntArray]:
        """Samples, validity and motion residual of the frames that reach a canvas window,
        the residual computed with the 5 × 5 support it needs beyond the window — so that
        it is the same whatever windows (tiles, patches) the canvas is cut into. With
        ``parallax``, each frame's residual is against frames seen from elsewhere where there
        are some (:attr:`parallax`): the cue that trains the foreground's colours. Last: the
        frame number of each sample."""
        m = 2
        rows, cols = self.canvas.height, self.canvas.width
        ya, yb, xa, xb = max(0, y0 - m), min(rows, y1 + m), max(0, x0 - m), min(cols, x1 + m)
        inside = overlapping(self.boxes, xa, ya, xb - xa, yb - ya)
        stack, valid = self._stack(ya, yb, xa, xb, inside)
        r = _residual(stack, valid, inside, self.parallax if parallax else None)
        sl = (slice(None), slice(y0 - ya, y0 - ya + (y1 - y0)), slice(x0 - xa, x0 - xa + (x1 - x0)))
        return stack[sl], valid[sl], r[sl], np.asarray(inside, np.int64)

    def _pixel_box(self, box: tuple[float, float, float, float]) -> tuple[int, int, int, int]:
        """A frame's footprint as canvas rows and columns (y0, y1, x0, x1), a pixel beyond it
        each side, clipped to the canvas (empty where it misses the canvas)."""
        bx0, by0, bx1, by1 = box
        rows, cols = self.canvas.height, self.canvas.width
        y0, x0 = max(0, int(np.floor(by0)) - 1), max(0, int(np.floor(bx0)) - 1)
        y1, x1 = min(rows, int(np.ceil(by1)) + 2), min(cols, int(np.ceil(bx1)) + 2)
        return y0, max(y0, y1), x0, max(x0, x1)

    def _plane(self, k: int, box: tuple[int, int, int, int]) -> _Plane | None:
        """Frame ``k``'s samples, validity and likelihood over its footprint ``box``: its
        residual from its neighbours k ± 1 warped into the box with the 5 × 5 support's margin
        (so equal to the whole-canvas residual there)."""
        y0, y1, x0, x1 = box
        if y1 <= y0 or x1 <= x0:
            return None
        m = 2
        rows, cols = self.canvas.height, self.canvas.width
        ya, yb, xa, xb = max(0, y0 - m), min(rows, y1 + m), max(0, x0 - m), min(cols, x1 + m)
        near = [s for s in (k - 1, k, k + 1) if 0 <= s < len(self.frames)]
        stack, valid = self._stack(ya, yb, xa, xb, near)
        r = _residual(stack, valid, near)
        t = near.index(k)
        sl = (slice(t, t + 1), slice(y0 - ya, y1 - ya), slice(x0 - xa, x1 - xa))
        p = self._p_back(stack[sl], valid[sl], r[sl])
        return _Plane(y0, x0, stack[sl][0].copy(), valid[sl][0].copy(), p[0])

    def _from_planes(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray, IntArray]:
        """The rectangle's timelines assembled from the frames' footprint planes."""
        assert self._planes is not None
        b = self._plane_boxes
        at = np.flatnonzero((b[:, 0] < y1) & (b[:, 1] > y0) & (b[:, 2] < x1) & (b[:, 3] > x0))
        hits = [self._plane_list[i] for i in at]
        h, w = y1 - y0, x1 - x0
        stack = np.zeros((len(hits), h, w, self.channels), np.float32)
        valid = np.zeros((len(hits), h, w), bool)
        p = np.zeros((len(hits), h, w), np.float32)
        for i, pl in enumerate(hits):
            ya, yb = max(y0, pl.y0), min(y1, pl.y0 + pl.valid.shape[0])
            xa, xb = max(x0, pl.x0), min(x1, pl.x0 + pl.valid.shape[1])
            dst = (i, slice(ya - y0, yb - y0), slice(xa - x0, xb - x0))
            src = (slice(ya - pl.y0, yb - pl.y0), slice(xa - pl.x0, xb - pl.x0))
            stack[dst], valid[dst], p[dst] = pl.stack[src], pl.valid[src], pl.p[src]
        keep = valid.any(axis=(1, 2))
        return stack[keep], valid[keep], p[keep], self._plane_frames[at][keep]

    def __call__(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray]:
        """Timeline patches of the canvas rectangle: samples, validity, background likelihood."""
        return self.timelines(y0, y1, x0, x1)[:3]

    def timelines(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[FloatArray, npt.NDArray[np.bool_], FloatArray, IntArray]:
        """As a call, and last the frame number of each sample (for :meth:`apart`)."""
        if self._planes is not None:
            return self._from_planes(y0, y1, x0, x1)
        if self._all is not None:
            stack_all, valid_all, p_all = self._all
            v = valid_all[:, y0:y1, x0:x1]
            keep = v.any(axis=(1, 2))
            return (
                stack_all[keep, y0:y1, x0:x1],
                v[keep],
                p_all[keep, y0:y1, x0:x1],
                np.flatnonzero(keep),
            )
        if y1 - y0 <= CACHE_OVERLAP_PX and x1 - x0 <= CACHE_OVERLAP_PX:
            win = self._cached(y0, x0)
            sl = (slice(None), slice(y0 - win.y0, y1 - win.y0), slice(x0 - win.x0, x1 - win.x0))
            v = win.valid[sl]
            keep = v.any(axis=(1, 2))
            return win.stack[sl][keep], v[keep], win.p[sl][keep], win.frames[keep]
        stack, valid, r, frames = self._window(y0, y1, x0, x1)
        keep = valid.any(axis=(1, 2))
        p = self._p_back(stack[keep], valid[keep], r[keep])
        return stack[keep], valid[keep], p, frames[keep]

    def apart(self, frames: IntArray) -> npt.NDArray[np.bool_]:
        """(len(frames), len(frames)): whether two of the frames were seen from places at least
        the parallax baseline apart — two witnesses of what is behind an occluder, not one.
        Frames of one standpoint (a burst; a pan about one centre) see the same occluder over
        the same part of the wall, so their agreement there says no more than one frame's. A
        frame without a viewpoint (a video's) is apart from every other frame."""
        where = self._seen_from[np.asarray(frames, np.int64)]
        d = np.hypot(*(where[:, None, :] - where[None, :, :]).transpose(2, 0, 1))
        out = ~(d < self.baseline_m)  # NaN (no viewpoint) compares False: apart
        np.fill_diagonal(out, False)
        return np.asarray(out, dtype=bool)

    def _cached(self, y0: int, x0: int) -> _Window:
        """The cached window holding a patch whose top left corner is (y0, x0)."""
        stride = self._cache_side - CACHE_OVERLAP_PX
        key = (y0 // stride, x0 // stride)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        ty0, tx0 = key[0] * stride, key[1] * stride
        ty1 = min(self.canvas.height, ty0 + self._cache_side)
        tx1 = min(self.canvas.width, tx0 + self._cache_side)
        stack, valid, r, frames = self._window(ty0, ty1, tx0, tx1)
        entry = _Window(ty0, tx0, stack, valid, self._p_back(stack, valid, r), frames)
        self._cache[key] = entry
        if len(self._cache) > CACHE_TILES:
            self._cache.popitem(last=False)
        return entry


def extend_with_appearance(
    model: BackgroundModel,
    robust: Robust,
    outliers: npt.NDArray[np.bool_],
    p_min: float = FOREGROUND_P,
    max_ratio: float = 1.0,
    *,
    seen_past: SeenPast | None = None,
    min_seen_past: float = SEEN_PAST_SHARE,
) -> npt.NDArray[np.bool_]:
    """MAD outliers plus the median pixels that look like foreground and touch them.

    A large, evenly coloured occluder seen in most frames (the far tree's crown) has a low MAD
    inside: its timeline is consistently wrong. Its colour is, however, the foreground's; the
    connected regions of median pixels with p_app < ``p_min`` that touch the MAD outliers join
    the target region — when they are at most ``max_ratio`` times the size of the MAD-outlier
    regions they touch (a crown inside its ring of outliers), not a whole bright roof that a
    few raindrops happen to touch.

    With ``seen_past`` (the frames' word on what lies behind the median), a larger region
    joins too where two frames saw past its median over at least ``min_seen_past`` of it: a
    crown that one standpoint sees behind while two others each see a part of the tree over
    it (no ring of outliers inside: the tree's samples agree with each other as the crown's
    green does) is an occluder; a roof that every frame sees is the scene, and nothing is seen
    past it. On NE49's wall 1 (the simulated mission on a real building) a tree 3.6 m from
    the wall, seen from 2 m behind it by two guards and past it by a third, is such a crown:
    24.6 k px, 1.65 × the outliers it touches, seen past over 0.34 of it; the sky's strips
    and roof edges that touch outliers there are seen past over none.
    """
    seen = robust.count > 0
    p_med = model.p_app[_bin(robust.median)]
    looks_fg = seen & (p_med < p_min) & ~outliers
    if not looks_fg.any() or not outliers.any():
        return outliers.copy()
    n_fg, fg_labels = cv2.connectedComponents(looks_fg.astype(np.uint8), connectivity=8)
    n_out, out_labels = cv2.connectedComponents(outliers.astype(np.uint8), connectivity=8)
    out_area = np.bincount(out_labels.ravel(), minlength=n_out)
    fg_area = np.bincount(fg_labels.ravel(), minlength=n_fg)
    # Which outlier regions each foreground-looking region touches (8-neighbours).
    grown = cv2.dilate(fg_labels.astype(np.float32), np.ones((3, 3), np.uint8)).astype(np.int64)
    touch = (grown > 0) & (out_labels > 0)
    pairs = np.unique(np.stack([grown[touch], out_labels[touch]], axis=1), axis=0)
    touched = np.zeros(n_fg, np.int64)
    for fg_id, out_id in pairs:
        touched[fg_id] += out_area[out_id]
    accept = (touched > 0) & (fg_area <= max_ratio * touched)
    accept[0] = False
    if seen_past is not None:
        _accept_seen_past(accept, touched, fg_area, fg_labels, seen_past, min_seen_past)
    return np.asarray(outliers | accept[fg_labels], dtype=bool)


def _accept_seen_past(
    accept: npt.NDArray[np.bool_],
    touched: npt.NDArray[np.int64],
    area: npt.NDArray[np.int64],
    labels: npt.NDArray[np.int32],
    seen_past: SeenPast,
    share: float,
) -> None:
    """Accept (in place) each region touching outliers but refused for its size where the
    frames saw past it over at least ``share`` of it (:func:`extend_with_appearance`): one
    test over all of them (it is per pixel; tiles without one are skipped)."""
    asked = (touched > 0) & ~accept
    asked[0] = False
    if not asked.any():
        return
    where = asked[labels]
    hits = seen_past(where, (0, labels.shape[0], 0, labels.shape[1]))
    past = np.bincount(labels[hits & where].ravel(), minlength=len(accept))
    accept |= asked & (past >= share * area)
