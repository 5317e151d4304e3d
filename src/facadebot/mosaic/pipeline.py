"""The mosaic pipeline: frames in, a clean facade texture out.

register → canvas → exposure compensation → timelines (median, MAD) → MAD outliers → background likelihood →
timeline inpainting stage 1 → CPT stage 2. Each stage's output and time is kept in the
:class:`MosaicResult`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.config import MosaicSection

from .background import BackgroundModel, extend_with_appearance
from .canvas import Canvas, Robust, canvas_for, median_mad, outlier_mask
from .exposure import apply_gains, exposure_gains
from .inpaint import InpaintResult, timeline_inpaint
from .registration import Registration, register

Progress = Callable[[str, int, int], None]


@dataclass
class MosaicResult:
    registration: Registration
    canvas: Canvas
    to_canvas: list[npt.NDArray[np.float64]]
    robust: Robust
    outliers: npt.NDArray[np.bool_]
    inpaint: InpaintResult
    exposure_gains: npt.NDArray[np.float64]
    """(frames, channels): the gain applied to each frame (1 without exposure compensation)."""
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def mosaic(self) -> npt.NDArray[np.uint8]:
        return np.clip(self.inpaint.image, 0, 255).astype(np.uint8)

    @property
    def stage1(self) -> npt.NDArray[np.uint8]:
        img = self.inpaint.stage1 if self.inpaint.stage1 is not None else self.inpaint.image
        return np.clip(img, 0, 255).astype(np.uint8)

    @property
    def outlier_fraction(self) -> float:
        seen = self.robust.count > 0
        return float(self.outliers[seen].mean()) if seen.any() else 0.0


def build_mosaic(
    frames: Sequence[npt.NDArray[Any]],
    config: MosaicSection | None = None,
    *,
    reference: int | None = None,
    progress: Progress | None = None,
) -> MosaicResult:
    """The whole pipeline; ``reference``: the 0-based reference frame (default ⌈N/2⌉). Frames
    that cannot be registered are dropped where the rest still chain (``drop_unregistrable``
    in the config); everything after registration — and every per-frame list of the result —
    is over the frames used, ``result.registration.frames``."""
    cfg = config or MosaicSection()
    report = progress or (lambda stage, done, total: None)
    timings: dict[str, float] = {}
    clock = time.perf_counter
    t0 = clock()
    report("registration", 0, 1)
    reg = register(
        list(frames),
        method=cfg.registration,
        ecc=cfg.ecc_refine,
        reference=reference,
        drop_unregistrable=cfg.drop_unregistrable,
    )
    frames = [frames[i] for i in reg.frames]
    canvas = canvas_for(reg.to_reference, frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in reg.to_reference]
    timings["registration"] = clock() - t0
    t0 = clock()
    gains = np.ones((len(frames), 1 if frames[0].ndim == 2 else frames[0].shape[2]))
    if cfg.exposure_compensation:
        gains = exposure_gains(frames, to_canvas, canvas, reg.reference)
        frames = apply_gains(frames, gains)
    timings["exposure"] = clock() - t0
    t0 = clock()
    robust = median_mad(
        frames,
        to_canvas,
        canvas,
        tile_px=cfg.tile_px,
        budget_mb=cfg.max_memory_mb,
        progress=lambda d, n: report("median", d, n),
    )
    timings["median_mad"] = clock() - t0
    t0 = clock()
    outliers = outlier_mask(
        robust,
        threshold=cfg.mad_threshold,
        quantile=cfg.outlier_quantile,
        noise_factor=cfg.mad_noise_factor,
        gradient_px=(
            cfg.mad_gradient_px
            if cfg.mad_threshold is None and cfg.outlier_quantile is None
            else 0.0
        ),
        majority_px=cfg.majority_px,
    )
    timings["outliers"] = clock() - t0
    t0 = clock()
    model = BackgroundModel(
        frames,
        to_canvas,
        canvas,
        robust,
        outliers,
        tile_px=cfg.tile_px,
        budget_mb=cfg.max_memory_mb,
    )
    if cfg.appearance_extend:
        outliers = extend_with_appearance(model, robust, outliers)
    timings["background_likelihood"] = clock() - t0
    t0 = clock()
    seen = robust.count > 0
    result = timeline_inpaint(
        robust.median,
        outliers,
        model,
        tau_back=cfg.tau_back,
        patch=cfg.patch_size_px,
        radius=cfg.search_radius_px,
        source=seen & ~outliers,
        keep=model.looks_like_background(robust.median) if cfg.keep_background_median else None,
        progress=lambda d, n: report("inpainting", d, n),
    )
    timings["inpainting"] = clock() - t0
    timings["total"] = sum(timings.values())
    return MosaicResult(reg, canvas, to_canvas, robust, outliers, result, gains, timings)
