"""Whether the images alone place a frame, or a facade's repeats would place it as well one
repeat off.

A facade of identical windows moving near its period between frames matches itself a period
off: every pair can alias alike, and then no loop check and no joint fit can see it (the loops
close, the pairs agree). What the images can still say is whether they *decide*. Shift one
frame of a registered pair against the other and correlate them at every shift — the masked
normalised cross-correlation over the two frames' footprints (Padfield, "Masked object
registration in the Fourier domain", IEEE TIP 2012), so a shift changes the overlap as moving
the frame would; a second peak, apart from the registered one and nearly as high, is a
candidate placement. At the frames' own size each candidate is then asked what the
correlation of shrunk frames cannot tell — bricks, plaster, a sill that differs: how far
apart the two frames are there (the mean |difference| over the better-agreeing half of the
overlap) against the registered placement. Where the two agree at
least as well a repeat off, the images do not decide the pair (on the bench's window grid,
registered a period off, they agree better there: the truth is the alias); where the facade
is not periodic to the pixel the aliases agree measurably worse.

:func:`undecided_frames` then walks the pairs that decide, out from the reference and from
every frame a pose prior places: a frame they do not reach is one the images could place a
repeat off, and without a prior nothing says which."""

from __future__ import annotations

import dataclasses
import heapq
import math
from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt
from scipy import fft

from .graph import corners_of, overlap_fraction
from .registration import FloatArray, Image, brightness_matched

# The longer side the two frames are compared at: repeats are windows, tens of pixels apart at
# this size; the shifts are searched at every pixel of it.
COMPARE_SIDE_PX = 160
# A shift whose overlap is under this fraction of the registered one's is not compared: a thin
# strip matches anything.
MIN_OVERLAP_RATIO = 0.5
# The candidates: other peaks of the shrunk frames' correlation within COARSE_MARGIN (NCC) of
# the registered placement's, the best MAX_PEAKS of them (a window grid's vertical repeats can
# outscore the horizontal one it is registered a period off from).
COARSE_MARGIN = 0.2
MAX_PEAKS = 8
# A pair decides only where every candidate leaves the frames AGREE_RATIO × further apart than
# the registered placement (:func:`_difference`, at least DIFF_FLOOR_GREY grey levels: noise-free
# renders). Measured (bench/mosaic.py's sequences, each pair against the truth): pairs
# registered a period off, their candidates 0.41–1.02 × (below 1: the truth, a period away,
# agrees better); consecutive pairs registered right, 1.19–4.2 × (pairs two or three apart
# down to 0.83 ×: those do not decide, the nearer pairs do).
AGREE_RATIO = 1.1
DIFF_FLOOR_GREY = 0.5
# Pairs overlapping less than this (a fraction of a frame, in the registered placement) are
# not asked.
MIN_PAIR_OVERLAP = 0.2


@dataclasses.dataclass(frozen=True)
class Repeat:
    """How well a pair agrees where it is registered and at its best other candidate."""

    registered_grey: float  # :func:`_difference` where registered, grey levels
    other_grey: float  # the same at the best candidate; inf where there is none
    shift_px: tuple[float, float]  # that candidate's shift of frame a, in frame b's pixels

    @property
    def decides(self) -> bool:
        return self.other_grey > AGREE_RATIO * max(self.registered_grey, DIFF_FLOOR_GREY)

    @property
    def ratio(self) -> float:
        return self.other_grey / max(self.registered_grey, DIFF_FLOOR_GREY)


def _corr(
    a: npt.NDArray[np.complex64], b: npt.NDArray[np.complex64], shape: tuple[int, int]
) -> FloatArray:
    return np.asarray(fft.irfft2(a * np.conj(b), s=shape, workers=-1))


def _padded(shape: tuple[int, ...]) -> tuple[int, int]:
    rows, cols = shape[:2]
    return fft.next_fast_len(2 * rows - 1, real=True), fft.next_fast_len(2 * cols - 1, real=True)


def masked_ncc(
    fixed: FloatArray, fixed_mask: FloatArray, moving: FloatArray, moving_mask: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """The normalised cross-correlation of ``moving`` shifted by every (dy, dx) against
    ``fixed`` over the pixels both masks hold, and that overlap's pixel count — two arrays
    indexed by the shift modulo their size (shift (0, 0) at [0, 0]); both images the same
    size, zero-padded here so that no shift wraps. In float32: the images are centred on their
    mean first, so the sums do not cancel."""
    shape = _padded(fixed.shape)
    mf, mg = fixed_mask.astype(np.float32), moving_mask.astype(np.float32)
    f = ((fixed - fixed[mf > 0].mean()) / 128.0 * mf).astype(np.float32)
    g = ((moving - moving[mg > 0].mean()) / 128.0 * mg).astype(np.float32)
    ff, ff2, fmf, fg, fg2, fmg = (
        fft.rfft2(x, s=shape, workers=-1) for x in (f, f * f, mf, g, g * g, mg)
    )
    count = np.round(_corr(fmf, fmg, shape))
    sf, sg = _corr(ff, fmg, shape), _corr(fmf, fg, shape)
    sff, sgg, sfg = _corr(ff2, fmg, shape), _corr(fmf, fg2, shape), _corr(ff, fg, shape)
    n = np.maximum(count, 1.0)
    num = sfg - sf * sg / n
    var = np.maximum(sff - sf * sf / n, 0.0) * np.maximum(sgg - sg * sg / n, 0.0)
    ncc = np.where(var > (1e-4 * n) ** 2, num / np.sqrt(np.maximum(var, 1e-30)), 0.0)
    return ncc, count


def pair_repeat(a: Image, b: Image, h: FloatArray) -> Repeat:
    """How well frame ``a`` (grey, brightness-matched to ``b``), placed in frame ``b``'s pixels
    by ``h``, agrees with ``b`` there and at the best of its other candidate placements
    (:func:`coarse_peaks`): :func:`_difference` over each overlap, at the frames' size."""
    registered = _difference(a, b, h)
    best, shift = math.inf, (0.0, 0.0)
    for _score, dx, dy in coarse_peaks(a, b, h, margin=COARSE_MARGIN)[:MAX_PEAKS]:
        there = _difference(a, b, _translation(dx, dy) @ h)
        if there < best:
            best, shift = there, (dx, dy)
    return Repeat(registered, best, shift)


def coarse_peaks(
    a: Image, b: Image, h: FloatArray, *, margin: float
) -> list[tuple[float, float, float]]:
    """The other peaks of the masked cross-correlation of ``a`` placed by ``h`` against ``b``
    (at :data:`COMPARE_SIDE_PX`, over shifts that keep :data:`MIN_OVERLAP_RATIO` of the
    overlap): each component of the shifts within ``margin`` of the registered placement's
    score not joined to it, as (its best score, the shift of ``a`` in ``b``'s pixels dx, dy),
    best first."""
    rows, cols = b.shape[:2]
    scale = min(1.0, COMPARE_SIDE_PX / max(rows, cols))
    s = np.diag([scale, scale, 1.0])
    hs = s @ h @ np.linalg.inv(s)
    small_b = cv2.resize(b, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    small_a = cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    size_b = (small_b.shape[1], small_b.shape[0])
    # a's footprint in b's pixels may reach beyond b: compare on a canvas holding both (at
    # most a frame beyond b on each side, for an oblique footprint)
    corners = corners_of(small_a.shape).astype(np.float64)
    mapped = cv2.perspectiveTransform(corners[None], hs)[0]
    lo = np.clip(np.floor(mapped.min(axis=0)), [-size_b[0], -size_b[1]], [0, 0])
    hi = np.clip(np.ceil(mapped.max(axis=0)), size_b, [2 * size_b[0], 2 * size_b[1]])
    canvas = (int(hi[0] - lo[0]), int(hi[1] - lo[1]))
    shift = np.array([[1.0, 0.0, -lo[0]], [0.0, 1.0, -lo[1]], [0.0, 0.0, 1.0]])

    def placed(img: Image, m: FloatArray) -> tuple[FloatArray, FloatArray]:
        ones = np.ones(img.shape[:2], np.float32)
        return (
            cv2.warpPerspective(img.astype(np.float32), m, canvas, flags=cv2.INTER_LINEAR),
            cv2.warpPerspective(ones, m, canvas, flags=cv2.INTER_NEAREST),
        )

    fixed, fixed_mask = placed(small_b, shift)
    moving, moving_mask = placed(small_a, shift @ hs)
    ncc, count = masked_ncc(fixed, fixed_mask, moving, moving_mask)
    # shift (0, 0) to the middle
    cy, cx = ncc.shape[0] // 2, ncc.shape[1] // 2
    ncc = np.roll(ncc, (cy, cx), axis=(0, 1))
    count = np.roll(count, (cy, cx), axis=(0, 1))
    near = ncc[cy - 1 : cy + 2, cx - 1 : cx + 2]  # the registered peak, to a pixel of this size
    py, px = np.unravel_index(int(np.argmax(near)), near.shape)
    registered = float(near[py, px])
    enough = count >= MIN_OVERLAP_RATIO * max(float(count[cy, cx]), 1.0)
    level = (ncc >= registered - margin) & enough
    n, labels = cv2.connectedComponents(level.astype(np.uint8), connectivity=8)
    own = labels[cy - 1 + py, cx - 1 + px]
    peaks = []
    for label in range(1, n):
        if label != own:
            ys, xs = np.nonzero(labels == label)
            k = int(np.argmax(ncc[ys, xs]))
            peaks.append((float(ncc[ys[k], xs[k]]), int(xs[k]) - cx, int(ys[k]) - cy))
    return sorted(((v, dx / scale, dy / scale) for v, dx, dy in peaks), key=lambda p: -p[0])


def _translation(dx: float, dy: float) -> FloatArray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _difference(a: Image, b: Image, h: FloatArray) -> float:
    """How far ``a``, placed in ``b``'s pixels by ``h``, is from ``b``: the mean |a − b| over
    the better-agreeing half of the overlap (less a 3 px border) — the median's robustness to
    an occluder, without its steps of whole grey levels; inf where the overlap is under
    :data:`MIN_PAIR_OVERLAP` / 4 of b."""
    rows, cols = b.shape[:2]
    placed = cv2.warpPerspective(a.astype(np.float32), h, (cols, rows), flags=cv2.INTER_LINEAR)
    ones = np.ones(a.shape[:2], np.uint8)
    inside = cv2.warpPerspective(ones, h, (cols, rows), flags=cv2.INTER_NEAREST)
    inside = cv2.erode(inside, np.ones((7, 7), np.uint8)) > 0
    if inside.sum() < MIN_PAIR_OVERLAP / 4 * rows * cols:
        return math.inf
    diff = np.abs(placed[inside] - b[inside].astype(np.float32))
    half = len(diff) // 2
    return float(np.partition(diff, half)[: half + 1].mean())


def undecided_frames(
    greys: Sequence[Image],
    frames: Sequence[int],
    ref: int,
    to_ref: Sequence[FloatArray],
    anchored: set[int],
    *,
    neighbours: int = 4,
) -> dict[int, str]:
    """The frames (input indices, of ``frames`` placed by ``to_ref``, ``ref`` an index into
    them) that no chain of deciding pairs joins to the reference or to an ``anchored`` frame
    (one a trusted pose prior places), each with why. A pair decides where it overlaps by
    :data:`MIN_PAIR_OVERLAP` and agrees worse at every other candidate placement than where
    it is registered (:func:`pair_repeat`); frames are paired with their ``neighbours``
    before and after in ``frames``' order, the most-overlapping pairs asked first, each pair
    at most once."""
    m = len(frames)
    reached = {t for t in range(m) if t == ref or frames[t] in anchored}
    if len(reached) == m:
        return {}
    shape = greys[frames[0]].shape

    def between(a: int, b: int) -> FloatArray:
        h = np.linalg.inv(to_ref[b]) @ to_ref[a]
        return np.asarray(h / h[2, 2], np.float64)

    heap: list[tuple[float, int, int]] = []

    def offer(a: int) -> None:
        for b in range(max(0, a - neighbours), min(m, a + neighbours + 1)):
            if b not in reached:
                share = overlap_fraction(between(a, b), shape)
                if share >= MIN_PAIR_OVERLAP:
                    heapq.heappush(heap, (-share, a, b))

    for a in sorted(reached):
        offer(a)
    why: dict[int, str] = {}
    while heap:
        _share, a, b = heapq.heappop(heap)
        if b in reached:
            continue
        fa, fb = greys[frames[a]], greys[frames[b]]
        rep = pair_repeat(brightness_matched(fa, fb), fb, between(a, b))
        if rep.decides:
            reached.add(b)
            why.pop(b, None)
            offer(b)
        elif b not in why:
            dx, dy = rep.shift_px
            why[b] = (
                f"the images do not decide where it goes: against frame {frames[a]} it agrees "
                f"{'better' if rep.ratio < 1.0 else 'as well'} {dx:+.0f}, {dy:+.0f} px off as "
                f"where it was registered ({rep.other_grey:.1f} grey levels apart there, "
                f"{rep.registered_grey:.1f} where registered: the facade repeats by that "
                "much), and no pose prior says which"
            )
    return {
        frames[t]: why.get(
            t, "no frame placed by the images overlaps it enough to decide where it goes"
        )
        for t in range(m)
        if t not in reached
    }
