"""The mosaic canvas, warping frames into it, and per-pixel timelines with robust statistics.

- :func:`canvas_for` takes the frames' homographies to the reference and returns the canvas
  (the bounding box of the warped frames, as an offset homography and a size); absurd bounds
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
- :func:`outlier_mask`: MAD above a threshold (absolute, or a quantile of the MAD over the
  pixels with a timeline), then a majority filter (a pixel takes the majority of its k × k
  neighbourhood).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[Any]
MAX_SIDE_PX = 32_000
MAX_PIXELS = 120_000_000


@dataclass(frozen=True)
class Canvas:
    offset: FloatArray
    """Translation taking reference-frame pixels to canvas pixels."""
    width: int
    height: int

    def frame_to_canvas(self, to_reference: FloatArray) -> FloatArray:
        h = self.offset @ to_reference
        return np.asarray(h / h[2, 2], dtype=float)


def canvas_for(to_reference: Sequence[FloatArray], frame_shape: tuple[int, ...]) -> Canvas:
    rows, cols = frame_shape[:2]
    corners = np.array([[0, 0], [cols, 0], [cols, rows], [0, rows]], np.float64).reshape(-1, 1, 2)
    pts = np.concatenate(
        [cv2.perspectiveTransform(corners, h).reshape(-1, 2) for h in to_reference]
    )
    if not np.all(np.isfinite(pts)):
        raise InputError(
            "the registration maps frame corners to infinity: the canvas would be unbounded"
        )
    x0, y0 = np.floor(pts.min(axis=0))
    x1, y1 = np.ceil(pts.max(axis=0))
    width, height = int(x1 - x0), int(y1 - y0)
    if width > MAX_SIDE_PX or height > MAX_SIDE_PX or width * height > MAX_PIXELS:
        raise InputError(
            f"the mosaic canvas would be {width} × {height} px: the registration is "
            f"implausible (limit {MAX_SIDE_PX} px a side, {MAX_PIXELS / 1e6:.0f} Mpx)"
        )
    offset = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    return Canvas(offset, width, height)


def warp_into(
    frame: Image, frame_to_canvas: FloatArray, x0: int, y0: int, width: int, height: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    """``frame`` warped into the canvas rectangle (x0, y0, width, height): pixels and validity."""
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ frame_to_canvas
    warped = cv2.warpPerspective(
        frame.astype(np.float32),
        shift,
        (width, height),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_CONSTANT,
    )
    ones = np.ones(frame.shape[:2], np.uint8)
    valid = cv2.warpPerspective(ones, shift, (width, height), flags=cv2.INTER_NEAREST)
    valid = cv2.erode(valid, np.ones((3, 3), np.uint8)) > 0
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
    """The largest square tile ≤ ``tile_px`` whose stack fits a quarter of ``budget_mb``."""
    per_px = n_frames * channels * 4 * 3  # stack, |x − median|, NaN-aware temporaries
    side = int(np.sqrt(budget_mb * 1024**2 / 4 / per_px))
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
    for k, (x0, y0) in enumerate(tiles):
        w, h = min(tile, canvas.width - x0), min(tile, canvas.height - y0)
        stack = np.full((len(frames), h, w, channels), np.nan, np.float32)
        for t, (frame, hom) in enumerate(zip(frames, to_canvas, strict=True)):
            warped, valid = warp_into(frame, hom, x0, y0, w, h)
            if not valid.any():
                continue
            warped = warped.reshape(h, w, channels)
            stack[t][valid] = warped[valid]
        seen = np.isfinite(stack[..., 0])
        n = seen.sum(axis=0)
        count[y0 : y0 + h, x0 : x0 + w] = n
        if n.max() == 0:
            continue
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no frame saw them
            med = np.nanmedian(stack, axis=0)
            dev = np.nanmedian(np.abs(stack - med[None]), axis=0)
        median[y0 : y0 + h, x0 : x0 + w] = np.nan_to_num(med)
        mad[y0 : y0 + h, x0 : x0 + w] = np.nan_to_num(dev).sum(axis=2)
        if progress is not None:
            progress(k + 1, len(tiles))
    return Robust(median, mad, count)


def outlier_mask(
    robust: Robust,
    *,
    threshold: float | None = None,
    quantile: float | None = 0.8,
    majority_px: int = 5,
    min_count: int = 1,
) -> npt.NDArray[np.bool_]:
    """MAD outliers: MAD > threshold (or above the ``quantile`` of MAD), majority-smoothed."""
    seen = robust.count >= min_count
    if threshold is None:
        if quantile is None or not 0.0 < quantile < 1.0:
            raise InputError(
                f"give an absolute MAD threshold or a quantile in (0, 1) (got {quantile})"
            )
        threshold = float(np.quantile(robust.mad[seen], quantile)) if seen.any() else 0.0
    raw = seen & (robust.mad > threshold)
    return majority_filter(raw, majority_px) & seen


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
