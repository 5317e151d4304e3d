"""The mosaic pipeline: frames in, a clean facade texture out.

register → canvas → exposure compensation → timelines (median, MAD) → MAD outliers → background likelihood →
timeline inpainting stage 1 → stage 2 (with ``lattice``: the facade's lattice, :mod:`.lattice`,
detected on the median's known pixels — copies from its repeats, CPT on its offsets — then
CPT) → the rebuild check (:mod:`.regions`: a stage-2
region with no evidence of an occluder gets its median back) → provenance and confidence
(:mod:`.provenance`). Each stage's output and time is kept in the :class:`MosaicResult`.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.config import MosaicSection

from .background import BackgroundModel, extend_with_appearance
from .calibrated import CameraPrior
from .canvas import (
    Canvas,
    Rectification,
    Robust,
    canvas_for,
    mad_limit,
    median_mad,
    outlier_mask,
)
from .exposure import apply_gains, exposure_gains
from .inpaint import InpaintResult, timeline_inpaint
from .lattice import Lattice, detect_lattice
from .parallax import InFront, WallGeometry, WithoutOccluded, occluded_in_every_view
from .provenance import Provenance, confidence_map
from .regions import Evidence, RegionVerdict, keep_plausible_rebuilds, noise_level
from .registration import Registration, keep_in_scale, register

log = logging.getLogger(__name__)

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
    image: npt.NDArray[np.float32]
    """The final mosaic (float): stage 2's result with the refused regions back to the median."""
    provenance: npt.NDArray[np.uint8]
    """(H, W) :class:`~.provenance.Provenance` code of every canvas pixel."""
    confidence: npt.NDArray[np.float32]
    """(H, W) confidence in [0, 1] (:func:`~.provenance.confidence_map`)."""
    regions: list[RegionVerdict] = field(default_factory=list)
    """The rebuild check's verdict on every stage-2 region (empty without the check)."""
    timings_s: dict[str, float] = field(default_factory=dict)
    lattice: Lattice | None = None
    """The facade's lattice stage 2 used (None: ``lattice`` off, or nothing to fill)."""
    in_front: InFront | None = None
    """What an occluder in front of the wall hides in every view (:mod:`.parallax`; None:
    ``parallax_occluders`` off or no capture geometry)."""

    @property
    def mosaic(self) -> npt.NDArray[np.uint8]:
        return np.clip(self.image, 0, 255).astype(np.uint8)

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
    priors: Sequence[npt.NDArray[Any] | None] | None = None,
    prior_covariances: Sequence[npt.NDArray[Any] | None] | None = None,
    rectification: Rectification | None = None,
    viewpoints: Sequence[Sequence[float] | None] | None = None,
    geometry: WallGeometry | None = None,
    cameras: Sequence[CameraPrior | None] | None = None,
    progress: Progress | None = None,
) -> MosaicResult:
    """The whole pipeline; ``reference``: the 0-based reference frame (default ⌈N/2⌉). Frames
    that cannot be registered are dropped where the rest still chain (``drop_unregistrable``
    in the config); ``priors`` (per frame, a predicted H to a common reference, or None) stand
    in for a pair the images cannot register, ``prior_covariances`` (per frame, 2 × 2 px², or
    None) say how far each is trusted; everything after registration — and every
    per-frame list of the result — is over the frames used, ``result.registration.frames``.
    ``rectification`` (of ``reference``'s pixels onto its wall) puts the canvas on the wall:
    the mosaic is then the wall's texture at ``rectification.m_per_px``. ``viewpoints`` (per
    frame, where it was seen from in metres, or None) give the background model its parallax:
    each frame's motion cue is taken against frames from ``parallax_baseline_m`` away.
    ``geometry`` (the wall and each frame's camera, with ``rectification``) lets
    ``parallax_occluders`` find what stands in front of the wall in every view. ``cameras``
    (per frame, its intrinsics and prior pose, or None) let ``calibrated_registration`` fit
    one camera pose per frame."""
    cfg = config or MosaicSection()
    report = progress or (lambda stage, done, total: None)
    lap = _Laps()
    report("registration", 0, 1)
    reg = register(
        list(frames),
        method=cfg.registration,
        ecc=cfg.ecc_refine,
        reference=reference,
        drop_unregistrable=cfg.drop_unregistrable,
        priors=priors,
        prior_gate_px=cfg.prior_gate_px,
        prior_cov_px2=prior_covariances,
        prior_gate_confidence=cfg.prior_gate_confidence,
        joint=cfg.joint_registration,
        same_view_px=cfg.same_view_px,
        guided_matching=cfg.guided_matching,
        cameras=cameras if cfg.calibrated_registration else None,
        repeat_check=cfg.repeat_check,
        progress=lambda d, n: report("registration", d, n),
    )
    rect = _rebased(rectification, reg, reference, priors)
    reg = keep_in_scale(reg, frames[0].shape, None if rect is None else rect.from_reference)
    used = [frames[i] for i in reg.frames]
    canvas = canvas_for(reg.to_reference, used[0].shape, rect)
    to_canvas = [canvas.frame_to_canvas(h) for h in reg.to_reference]
    lap("registration")
    report("exposure", 0, 1)
    gains = np.ones((len(used), 1 if used[0].ndim == 2 else used[0].shape[2]))
    if cfg.exposure_compensation:
        gains = exposure_gains(used, to_canvas, canvas, reg.reference)
        used = apply_gains(used, gains)
    lap("exposure")
    robust = median_mad(
        used,
        to_canvas,
        canvas,
        tile_px=cfg.tile_px,
        budget_mb=cfg.max_memory_mb,
        progress=lambda d, n: report("median", d, n),
    )
    lap("median_mad")
    report("outliers", 0, 1)
    outliers = _outliers(robust, cfg)
    lap("outliers")
    in_front = None
    if cfg.parallax_occluders and geometry is not None and cfg.parallax_baseline_m > 0:
        report("occluders in front", 0, 1)
        in_front = occluded_in_every_view(
            used, to_canvas, canvas, rect, geometry.subset(reg.frames), cfg.parallax_baseline_m
        )
        if in_front.flagged_px:
            outliers = outliers | (in_front.mask & (robust.count > 0))
            log.info(
                "in front of the wall in every view: %d px (%d views paired)",
                in_front.flagged_px,
                in_front.views_paired,
            )
        lap("in_front")
    hidden = in_front.mask if in_front is not None and in_front.flagged_px else None
    report("background likelihood", 0, 1)
    model = BackgroundModel(
        used,
        to_canvas,
        canvas,
        robust,
        outliers,
        tile_px=cfg.tile_px,
        budget_mb=cfg.max_memory_mb,
        viewpoints=None if viewpoints is None else [viewpoints[i] for i in reg.frames],
        baseline_m=cfg.parallax_baseline_m,
    )
    if cfg.appearance_extend:
        evidence = Evidence(model, noise_level(robust), cfg.tau_back)
        outliers = extend_with_appearance(
            model,
            robust,
            outliers,
            seen_past=lambda where, box: evidence.seen_past(robust.median, where, box),
        )
    lap("background_likelihood")
    seen = robust.count > 0
    lattice = None
    if cfg.lattice and outliers.any():
        lattice = detect_lattice(
            robust.median,
            seen & ~outliers,
            min_period_px=cfg.lattice_min_period_px,
            min_score=cfg.lattice_min_score,
        )
        log.info("lattice: %s", lattice.to_dict())
    lap("lattice")
    filled = timeline_inpaint(
        robust.median,
        outliers,
        model if hidden is None else WithoutOccluded(model, hidden),
        tau_back=cfg.tau_back,
        patch=cfg.patch_size_px,
        radius=cfg.search_radius_px,
        source=(robust.count > 0) & ~outliers,
        keep=(
            model.looks_like_background(robust.median, cfg.keep_background_p_app)
            & (True if hidden is None else ~hidden)
            if cfg.keep_background_median
            else None
        ),
        max_steps=cfg.max_inpaint_steps,
        lattice=lattice,
        lattice_repeats=cfg.lattice_repeats,
        lattice_tau=float(mad_limit(robust, noise_factor=cfg.mad_noise_factor, gradient_px=0.0)),
        progress=lambda d, n: report("inpainting", d, n),
    )
    lap("inpainting")
    image, how, regions = _checked_rebuilds(filled, robust, model, cfg, hidden)
    # τ of the confidence map: the noise rule's limit, whichever rule flagged the outliers.
    tau = mad_limit(robust, noise_factor=cfg.mad_noise_factor, gradient_px=cfg.mad_gradient_px)
    confidence = confidence_map(how, robust.count, robust.mad, tau, filled.confidence)
    lap("rebuild_check")
    timings = {**lap.timings, "total": sum(lap.timings.values())}
    return MosaicResult(
        reg,
        canvas,
        to_canvas,
        robust,
        outliers,
        filled,
        gains,
        image,
        how,
        confidence,
        regions,
        timings,
        lattice,
        in_front,
    )


def _checked_rebuilds(
    filled: InpaintResult,
    robust: Robust,
    model: BackgroundModel,
    cfg: MosaicSection,
    in_front: npt.NDArray[np.bool_] | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8], list[RegionVerdict]]:
    """The final image and provenance: stage 2's regions through the rebuild check
    (``rebuild_check``), what no frame saw marked ``OUTSIDE``."""
    assert filled.how is not None
    how = np.where(robust.count > 0, filled.how, Provenance.OUTSIDE).astype(np.uint8)
    if not cfg.rebuild_check:
        return filled.image, how, []
    return keep_plausible_rebuilds(
        filled.image,
        how,
        robust.median,
        robust.count,
        robust.mad,
        model,
        tau_back=cfg.tau_back,
        min_evidence=cfg.rebuild_min_evidence,
        ring_px=cfg.patch_size_px // 2,
        in_front=in_front,
    )


def _rebased(
    rect: Rectification | None,
    reg: Registration,
    reference: int | None,
    priors: Sequence[npt.NDArray[Any] | None] | None,
) -> Rectification | None:
    """``rect`` for the reference the registration ended with: as given when that is the
    requested one, else through the new reference's prior to the requested one; None (the
    reference's perspective, with a warning) when neither holds."""
    if rect is None:
        return None
    used_ref = reg.frames[reg.reference]
    if used_ref == reference:
        return rect
    prior = priors[used_ref] if priors is not None and reference is not None else None
    if prior is None:
        log.warning(
            "the mosaic's reference is frame %d, not %s, with no prior between them: the "
            "canvas stays in its perspective, not on the wall",
            used_ref,
            reference,
        )
        return None
    h = rect.from_reference @ np.asarray(prior, dtype=float)
    return Rectification(h / h[2, 2], rect.bounds, rect.m_per_px)


class _Laps:
    """Stage times: each call records the time since the previous one under its name."""

    def __init__(self) -> None:
        self.timings: dict[str, float] = {}
        self._last = time.perf_counter()

    def __call__(self, stage: str) -> None:
        now = time.perf_counter()
        self.timings[stage] = now - self._last
        self._last = now


def _outliers(robust: Robust, cfg: MosaicSection) -> npt.NDArray[np.bool_]:
    """The MAD outlier mask by the config's rule: the noise-level rule with its gradient term,
    or (without the gradient term) a quantile or an absolute threshold."""
    noise_rule = cfg.mad_threshold is None and cfg.outlier_quantile is None
    return outlier_mask(
        robust,
        threshold=cfg.mad_threshold,
        quantile=cfg.outlier_quantile,
        noise_factor=cfg.mad_noise_factor,
        gradient_px=cfg.mad_gradient_px if noise_rule else 0.0,
        majority_px=cfg.majority_px,
    )
