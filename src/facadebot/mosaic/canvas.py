"""The mosaic canvas, warping frames into it, and per-pixel timelines with robust statistics.

- :func:`canvas_for` takes the frames' homographies to the reference and returns the canvas
  (the bounding box of the warped frames, as an offset homography and a size) — in the
  reference frame's perspective, or, given a rectification (reference pixels → the wall's
  own metric pixels, from the capture geometry) and the wall's bounds in it, on the wall:
  a texture at a known scale, where a frame seen obliquely from the reference's viewpoint
  is not stretched across thousands of pixels; absurd bounds
  (wider or taller than :data:`MAX_SIDE_PX`, OpenCV's warp limit, or more than
  :data:`MAX_PIXELS`) are an error, not an attempt.
- :func:`warp_into` warps one frame into any rectangle of the canvas with bilinear
  interpolation and a validity mask (eroded by one pixel so that edge pixels, which
  interpolate with the black border, never count).
- :func:`median_mad` builds the timelines tile by tile — a pixel's timeline is the samples of
  the frames that saw it — and returns the temporal median per channel, the MAD per channel
  summed over channels, and the timeline length. Tiles are sized so the stack of one tile
  (frames × tile × channels × 4 bytes) stays under a memory budget; 200 frames of 640×480
  into a 6000×800 canvas therefore run in bounded memory whatever the canvas.
- :func:`outlier_mask`: MAD above a threshold — by default a multiple of the sequence's noise
  level plus a multiple of the local gradient (an absolute value or a quantile on request) —
  then a majority filter (a pixel takes the majority of its k × k neighbourhood).
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.config import MosaicSection
from facadebot.errors import InputError

from .parallel import THREADS, parallel_map

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[Any]
MAX_SIDE_PX = 32_000
MAX_PIXELS = 120_000_000


@dataclass(frozen=True)
class Canvas:
    offset: FloatArray
    """Reference-frame pixels → canvas pixels: a translation, or (``m_per_px`` set) the
    rectification onto the wall followed by one."""
    width: int
    height: int
    m_per_px: float | None = None
    """Metres of wall per canvas pixel, where the canvas is rectified onto the wall."""

    def frame_to_canvas(self, to_reference: FloatArray) -> FloatArray:
        h = self.offset @ to_reference
        return np.asarray(h / h[2, 2], dtype=float)


@dataclass(frozen=True)
class Rectification:
    """A wall-rectified canvas: ``from_reference`` maps reference-frame pixels to the wall's
    metric pixels (u = metres along the wall / ``m_per_px``, v = metres down from the top of
    ``bounds`` / ``m_per_px``), ``bounds`` (x0, y0, x1, y1) is the wall with a margin in
    them: the canvas never reaches beyond it."""

    from_reference: FloatArray
    bounds: tuple[float, float, float, float]
    m_per_px: float


def canvas_for(
    to_reference: Sequence[FloatArray],
    frame_shape: tuple[int, ...],
    rectification: Rectification | None = None,
) -> Canvas:
    rows, cols = frame_shape[:2]
    corners = np.array([[0, 0], [cols, 0], [cols, rows], [0, rows]], np.float64).reshape(-1, 1, 2)
    rect = np.eye(3) if rectification is None else rectification.from_reference
    with np.errstate(all="ignore"):
        pts = np.concatenate(
            [cv2.perspectiveTransform(corners, rect @ h).reshape(-1, 2) for h in to_reference]
        )
    if rectification is not None:  # on the wall: only the wall (and its margin) is canvas
        bx0, by0, bx1, by1 = rectification.bounds
        pts = np.clip(pts[np.isfinite(pts).all(axis=1)], [bx0, by0], [bx1, by1])
        if not len(pts):
            raise InputError("no frame reaches the wall's bounds: the canvas would be empty")
    if not np.all(np.isfinite(pts)):
        raise InputError(
            "the registration maps frame corners to infinity: the canvas would be unbounded"
        )
    x0, y0 = np.floor(pts.min(axis=0))
    x1, y1 = np.ceil(pts.max(axis=0))
    width, height = int(x1 - x0), int(y1 - y0)
    if width < 1 or height < 1:
        raise InputError("no frame reaches the wall's bounds: the canvas would be empty")
    if width > MAX_SIDE_PX or height > MAX_SIDE_PX or width * height > MAX_PIXELS:
        raise InputError(
            f"the mosaic canvas would be {width} × {height} px: the registration is "
            f"implausible (limit {MAX_SIDE_PX} px a side, {MAX_PIXELS / 1e6:.0f} Mpx)"
        )
    offset = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ rect
    return Canvas(offset, width, height, None if rectification is None else rectification.m_per_px)


def footprint(
    shape: tuple[int, ...], frame_to_canvas: FloatArray
) -> tuple[float, float, float, float]:
    """The canvas bounding box (x0, y0, x1, y1) of a frame of ``shape``."""
    rows, cols = shape[:2]
    corners = np.array([[0, 0], [cols, 0], [cols, rows], [0, rows]], np.float64).reshape(-1, 1, 2)
    pts = cv2.perspectiveTransform(corners, frame_to_canvas).reshape(-1, 2)
    return (
        float(pts[:, 0].min()),
        float(pts[:, 1].min()),
        float(pts[:, 0].max()),
        float(pts[:, 1].max()),
    )


def overlapping(
    boxes: Sequence[tuple[float, float, float, float]], x0: int, y0: int, width: int, height: int
) -> list[int]:
    """Indices of the boxes that meet the rectangle (x0, y0, width, height)."""
    return [
        k
        for k, (bx0, by0, bx1, by1) in enumerate(boxes)
        if bx0 < x0 + width + 1 and bx1 > x0 - 1 and by0 < y0 + height + 1 and by1 > y0 - 1
    ]


def warp_into(
    frame: Image, frame_to_canvas: FloatArray, x0: int, y0: int, width: int, height: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """``frame`` warped into the canvas rectangle (x0, y0, width, height): pixels and validity.

    Only the part of the frame that lands in the rectangle is converted and warped (the
    rectangle's corners mapped back into the frame, plus a margin), so warping into a small
    window of a large canvas costs little, and a frame that misses the window costs nothing.
    """
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ frame_to_canvas
    rows, cols = frame.shape[:2]
    crop_x0, crop_y0, crop_x1, crop_y1 = 0, 0, cols, rows
    window = np.array([[0, 0], [width, 0], [width, height], [0, height]], np.float64).reshape(
        -1, 1, 2
    )
    back = cv2.perspectiveTransform(window, np.linalg.inv(shift)).reshape(-1, 2)
    if np.all(np.isfinite(back)):
        margin = 4
        crop_x0 = max(0, int(np.floor(back[:, 0].min())) - margin)
        crop_y0 = max(0, int(np.floor(back[:, 1].min())) - margin)
        crop_x1 = min(cols, int(np.ceil(back[:, 0].max())) + margin + 1)
        crop_y1 = min(rows, int(np.ceil(back[:, 1].max())) + margin + 1)
    channels = () if frame.ndim == 2 else (frame.shape[2],)
    if crop_x1 <= crop_x0 or crop_y1 <= crop_y0:
        return np.zeros((height, width, *channels), np.float32), np.zeros((height, width), bool)
    crop = np.asarray(frame[crop_y0:crop_y1, crop_x0:crop_x1], dtype=np.float32)
    shift = shift @ np.array([[1.0, 0.0, crop_x0], [0.0, 1.0, crop_y0], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(
        crop, shift, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )
    # The crop's own edges lie outside the window's preimage (the margin), so inside the
    # window the only edges of the warped crop are the frame's: its validity is the frame's.
    # Validity is warped one pixel wider all round before the erosion, so that a frame edge
    # just outside the window still erodes the pixel inside it: the same pixels are valid
    # whatever window (tile, patch, whole canvas) the frame is warped into.
    ones = np.ones(crop.shape[:2], np.uint8)
    grown = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 1.0], [0.0, 0.0, 1.0]]) @ shift
    valid8 = cv2.warpPerspective(ones, grown, (width + 2, height + 2), flags=cv2.INTER_NEAREST)
    valid = cv2.erode(valid8, np.ones((3, 3), np.uint8))[1:-1, 1:-1] > 0
    if warped.ndim == 2 and channels:
        warped = warped[..., None]
    return warped, valid


@dataclass
class Robust:
    median: npt.NDArray[np.float32]
    """(H, W, C) temporal median; 0 where no frame saw the pixel."""
    mad: npt.NDArray[np.float32]
    """(H, W) MAD summed over channels."""
    count: npt.NDArray[np.int32]
    """(H, W) timeline length."""


def tile_size(n_frames: int, channels: int, budget_mb: float, tile_px: int) -> int:
    """The largest square tile ≤ ``tile_px`` whose stack fits a quarter of ``budget_mb``
    shared by the :data:`~.parallel.THREADS` tiles built at once."""
    per_px = n_frames * channels * 4 * 3  # stack, |x − median|, NaN-aware temporaries
    side = int(np.sqrt(budget_mb * 1024**2 / 4 / THREADS / per_px))
    return max(16, min(tile_px, side))


def median_mad(
    frames: Sequence[Image],
    to_canvas: Sequence[FloatArray],
    canvas: Canvas,
    *,
    tile_px: int = 512,
    budget_mb: float = 2048.0,
    progress: Callable[[int, int], None] | None = None,
) -> Robust:
    """Temporal median, summed MAD and timeline length over the canvas, tile by tile."""
    channels = 1 if frames[0].ndim == 2 else frames[0].shape[2]
    tile = tile_size(len(frames), channels, budget_mb, tile_px)
    median = np.zeros((canvas.height, canvas.width, channels), np.float32)
    mad = np.zeros((canvas.height, canvas.width), np.float32)
    count = np.zeros((canvas.height, canvas.width), np.int32)
    tiles = [(x, y) for y in range(0, canvas.height, tile) for x in range(0, canvas.width, tile)]
    boxes = [footprint(frame.shape, hom) for frame, hom in zip(frames, to_canvas, strict=True)]
    done = [0]
    lock = threading.Lock()

    def one(x0y0: tuple[int, int]) -> None:  # a tile: its own part of the three maps
        x0, y0 = x0y0
        w, h = min(tile, canvas.width - x0), min(tile, canvas.height - y0)
        inside = overlapping(boxes, x0, y0, w, h)  # only the frames that reach this tile
        stack = np.full((len(inside), h, w, channels), np.nan, np.float32)
        for t, index in enumerate(inside):
            warped, valid = warp_into(frames[index], to_canvas[index], x0, y0, w, h)
            if not valid.any():
                continue
            warped = warped.reshape(h, w, channels)
            stack[t][valid] = warped[valid]
        seen = np.isfinite(stack[..., 0])
        n = seen.sum(axis=0)
        count[y0 : y0 + h, x0 : x0 + w] = n
        if n.max() > 0:
            samples = np.ascontiguousarray(np.moveaxis(stack, 0, -1))  # timelines last
            del stack
            med = nan_median_last(samples)
            with np.errstate(invalid="ignore"):
                dev = nan_median_last(np.abs(samples - med[..., None]))
            median[y0 : y0 + h, x0 : x0 + w] = np.nan_to_num(med)
            mad[y0 : y0 + h, x0 : x0 + w] = np.nan_to_num(dev).sum(axis=2)
        with lock:
            done[0] += 1
            if progress is not None:
                progress(done[0], len(tiles))

    parallel_map(one, tiles)
    return Robust(median, mad, count)


def nan_median_last(samples: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """The median along the last axis ignoring NaNs (NaN where all are NaN) — what
    ``np.nanmedian(…, axis=-1)`` gives, by one sort (NaNs sort last), several times faster."""
    ordered = np.sort(samples, axis=-1)
    n = np.isfinite(samples).sum(axis=-1)
    lo = np.maximum((n - 1) // 2, 0)[..., None]
    hi = np.maximum(n // 2, 0)[..., None]
    mid = 0.5 * (
        np.take_along_axis(ordered, lo, axis=-1)[..., 0]
        + np.take_along_axis(ordered, hi, axis=-1)[..., 0]
    )
    return np.asarray(np.where(n > 0, mid, np.nan), dtype=np.float32)


_SHIPPED = MosaicSection()
"""The config's defaults, which :func:`outlier_mask`'s own defaults are."""


def outlier_mask(
    robust: Robust,
    *,
    threshold: float | None = None,
    quantile: float | None = None,
    noise_factor: float = _SHIPPED.mad_noise_factor,
    gradient_px: float = _SHIPPED.mad_gradient_px,
    majority_px: int = _SHIPPED.majority_px,
    min_count: int = 1,
) -> npt.NDArray[np.bool_]:
    """MAD outliers, majority-smoothed: summed MAD above ``threshold`` when given, else above
    the ``quantile`` of the MAD when given, else above ``noise_factor`` × the median summed MAD
    (the noise level of the sequence, as long as less than half of the canvas is occluded —
    a quantile flags a fixed share of pixels even where nothing is occluded), plus
    ``gradient_px`` × the median's local gradient. The defaults are ``[mosaic]``'s."""
    seen = robust.count >= min_count
    limit = mad_limit(
        robust,
        threshold=threshold,
        quantile=quantile,
        noise_factor=noise_factor,
        gradient_px=gradient_px,
        min_count=min_count,
    )
    raw = seen & (robust.mad > limit)
    return majority_filter(raw, majority_px) & seen


def mad_limit(
    robust: Robust,
    *,
    threshold: float | None = None,
    quantile: float | None = None,
    noise_factor: float = _SHIPPED.mad_noise_factor,
    gradient_px: float = _SHIPPED.mad_gradient_px,
    min_count: int = 1,
) -> npt.NDArray[np.float32] | float:
    """The summed-MAD limit above which :func:`outlier_mask` flags a pixel (its rules): a
    number, or per pixel with the gradient term."""
    if threshold is None:
        values = robust.mad[robust.count >= min_count]
        if quantile is not None:
            if not 0.0 < quantile < 1.0:
                raise InputError(f"the MAD quantile must be in (0, 1) (got {quantile})")
            threshold = float(np.quantile(values, quantile)) if values.size else 0.0
        else:
            if not noise_factor > 0.0:
                raise InputError(f"the MAD noise factor must be positive (got {noise_factor})")
            threshold = noise_factor * float(np.median(values)) if values.size else 0.0
    if gradient_px > 0:
        return threshold + gradient_px * gradient_magnitude(robust.median)
    return threshold


def gradient_magnitude(image: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """|∇I| summed over channels (grey levels per pixel; 3 × 3 Sobel / 8)."""
    img = image if image.ndim == 3 else image[..., None]
    total = np.zeros(img.shape[:2], np.float32)
    for c in range(img.shape[2]):
        ch = np.ascontiguousarray(img[..., c], dtype=np.float32)
        gx = cv2.Sobel(ch, cv2.CV_32F, 1, 0, ksize=3) / 8.0
        gy = cv2.Sobel(ch, cv2.CV_32F, 0, 1, ksize=3) / 8.0
        total += np.sqrt(gx * gx + gy * gy)
    return total


def majority_filter(mask: npt.NDArray[np.bool_], size: int) -> npt.NDArray[np.bool_]:
    """Each pixel becomes the majority of its size × size neighbourhood (size odd)."""
    if size <= 1:
        return mask.copy()
    if size % 2 == 0:
        raise InputError(f"the majority filter needs an odd size (got {size})")
    frac = cv2.boxFilter(
        mask.astype(np.float32), -1, (size, size), normalize=True, borderType=cv2.BORDER_REPLICATE
    )
    return np.asarray(frac > 0.5)
