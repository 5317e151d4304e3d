"""Exposure (gain) compensation of registered frames, before their timelines are compared.

A camera on auto-exposure brightens and darkens from frame to frame; a 4 % change is 5 grey
levels at mid-grey, as large as the sensor noise. Left in, it raises the MAD of every pixel
(the outlier threshold with it), makes the motion residual of clean samples look like motion,
and leaves seams where timeline inpainting copies a patch from a brighter frame.

Each frame gets one gain per channel (as Brown & Lowe's gain compensation, in the log
domain): for every pair of frames up to ``neighbours`` apart that overlap, the median over
their shared canvas pixels (both brighter than :data:`DARK`) of the ratio of their samples
gives log g_i − log g_j — over the pixels where the two samples have the same colour
(:func:`same_colour`), so that an occluder in one frame where the other sees the wall does
not move it, however much of the overlap it covers (a near tree over most of a view gave
the simulated mission's 74 m wall gains of 0.39 / 0.81 / 0.25 by channel: a green mosaic);
the gains are the weighted least-squares solution (weight √pixels), with the reference
frame held at gain 1. Computed on a ``scale``-reduced canvas (cheap).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from .canvas import Canvas, warp_into

DARK = 16.0
SATURATED = 0.98
MAX_GAIN = 4.0
MIN_OVERLAP_PX = 64
COLOUR_TOL = 0.03
"""Two samples of one pixel whose chromaticities (each channel's share of their sum) differ
by more than this show different surfaces and give no ratio (sensor noise moves a mid-grey
sample's by about 0.01; the demo's tree against its wall, by 0.2–0.3)."""


def _small_stack(
    frames: Sequence[npt.NDArray[Any]],
    to_canvas: Sequence[npt.NDArray[np.float64]],
    canvas: Canvas,
    scale: float,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.bool_]]:
    s = np.diag([scale, scale, 1.0])
    w, h = max(1, round(canvas.width * scale)), max(1, round(canvas.height * scale))
    channels = 1 if frames[0].ndim == 2 else frames[0].shape[2]
    stack = np.zeros((len(frames), h, w, channels), np.float32)
    valid = np.zeros((len(frames), h, w), bool)
    for t, (frame, hom) in enumerate(zip(frames, to_canvas, strict=True)):
        small = cv2.resize(frame, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
        warped, valid[t] = warp_into(small, s @ hom @ np.linalg.inv(s), 0, 0, w, h)
        stack[t] = warped.reshape(h, w, channels)
    return stack, valid


def _box(mask: npt.NDArray[np.bool_]) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of ``mask``'s true pixels (an empty box where there are none)."""
    ys, xs = np.nonzero(mask.any(axis=1))[0], np.nonzero(mask.any(axis=0))[0]
    if not len(ys):
        return 0, 0, 0, 0
    return int(ys[0]), int(ys[-1]) + 1, int(xs[0]), int(xs[-1]) + 1


def same_colour(a: npt.NDArray[np.float32], b: npt.NDArray[np.float32]) -> npt.NDArray[np.bool_]:
    """Which of the samples ``a`` and ``b`` (n × channels) of one canvas pixel in two frames
    show the same surface: an exposure change scales every channel alike and leaves the
    colour (chromaticity, each channel's share of the sum) as it was; a tree in one frame
    where the other sees the wall changes it. Those whose chromaticities differ by at most
    :data:`COLOUR_TOL` in every channel."""
    ca = a / np.maximum(a.sum(axis=1, keepdims=True), 1e-6)
    cb = b / np.maximum(b.sum(axis=1, keepdims=True), 1e-6)
    return np.asarray(np.abs(cb - ca).max(axis=1) <= COLOUR_TOL)


def exposure_gains(
    frames: Sequence[npt.NDArray[Any]],
    to_canvas: Sequence[npt.NDArray[np.float64]],
    canvas: Canvas,
    reference: int,
    *,
    scale: float = 0.25,
    neighbours: int = 4,
) -> npt.NDArray[np.float64]:
    """(frames, channels) gains that bring each frame to the reference frame's exposure."""
    stack, valid = _small_stack(frames, to_canvas, canvas, scale)
    n, channels = len(frames), stack.shape[-1]
    rows: list[npt.NDArray[np.float64]] = []
    rhs: list[npt.NDArray[np.float64]] = []
    weights: list[float] = []
    # Per frame: the samples a ratio may use (seen, neither dark nor saturated) and their box.
    usable = valid & (stack.min(axis=-1) > DARK) & (stack.max(axis=-1) < SATURATED * 255)
    boxes = [_box(u) for u in usable]
    for i in range(n):
        for j in range(i + 1, min(n, i + 1 + neighbours)):
            y0, y1 = max(boxes[i][0], boxes[j][0]), min(boxes[i][1], boxes[j][1])
            x0, x1 = max(boxes[i][2], boxes[j][2]), min(boxes[i][3], boxes[j][3])
            if y1 <= y0 or x1 <= x0:
                continue
            ok = usable[i, y0:y1, x0:x1] & usable[j, y0:y1, x0:x1]
            count = int(ok.sum())
            if count < MIN_OVERLAP_PX:
                continue
            a, b = stack[i, y0:y1, x0:x1][ok], stack[j, y0:y1, x0:x1][ok]
            same = same_colour(a, b) if channels > 1 else np.ones(len(a), bool)
            count = int(same.sum())
            if count < MIN_OVERLAP_PX:
                continue
            ratio = np.median(b[same] / a[same], axis=0)  # g_i / g_j, per channel
            row = np.zeros(n)
            row[i], row[j] = 1.0, -1.0
            rows.append(row)
            rhs.append(np.log(np.clip(ratio, 1 / MAX_GAIN, MAX_GAIN)))
            weights.append(float(np.sqrt(count)))
    # The reference keeps its exposure; a weak pull towards gain 1 fixes frames that overlap
    # no other frame (they keep their exposure).
    for k in range(n):
        row = np.zeros(n)
        row[k] = 1.0
        rows.append(row)
        rhs.append(np.zeros(channels))
        weights.append(1e3 if k == reference else 1e-2)
    w = np.asarray(weights)[:, None]
    solution, *_ = np.linalg.lstsq(np.asarray(rows) * w, np.asarray(rhs) * w, rcond=None)
    gains = np.exp(np.clip(solution, -np.log(MAX_GAIN), np.log(MAX_GAIN)))
    return np.asarray(gains / gains[reference][None, :], dtype=np.float64)


def apply_gains(
    frames: Sequence[npt.NDArray[Any]], gains: npt.NDArray[np.float64]
) -> list[npt.NDArray[Any]]:
    """The frames with their gains applied (same dtype, clipped to its range).

    A saturated sample (at the top of the range, :data:`SATURATED` of it) only says "this
    bright or brighter": it stays at the top whatever the gain, so an overexposed sky stays
    one consistent white instead of becoming a different grey in every frame.
    """
    out = []
    for frame, g in zip(frames, gains, strict=True):
        scaled = frame.astype(np.float32) * (g if frame.ndim == 3 else g[0]).astype(np.float32)
        if np.issubdtype(frame.dtype, np.integer):
            info = np.iinfo(frame.dtype)
            top = SATURATED * info.max
            scaled = np.where(frame >= top, info.max, np.clip(np.rint(scaled), info.min, info.max))
        out.append(scaled.astype(frame.dtype))
    return out
