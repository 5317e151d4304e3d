"""What a mosaic leaves in its output folder: ``median.png``, ``mad.png`` (colour-mapped, scaled
to its 99th percentile, with a scale strip below the canvas), ``outliers.png``, ``stage1.png``,
``mosaic.png``, ``provenance.png`` (each pixel's class colour-coded, with a legend below the
canvas), ``provenance_codes.png`` (8-bit grey: each pixel's class code, see
:mod:`.provenance`), ``confidence.png`` (8-bit grey: confidence × 255) and ``mosaic.json``
(canvas, reference, every frame's homography, exposure gain, error against its metadata and
metadata, dropped frames, pairs, inpainting counts, the lattice, provenance class counts and the rebuild
check's verdict on every region, timings, warnings, the config). Used by ``facadebot mosaic``
and the worker."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facadebot.config import MosaicSection
from facadebot.errors import InputError

from .frames import FrameSet
from .graph import PLACEMENT_WARN_PX
from .pipeline import MosaicResult
from .provenance import SYNTHESISED, class_counts, provenance_picture
from .registration import prior_offset_px

REBUILT_WARN = 0.05
"""Warn when stage 2 (exemplar inpainting, the lattice) rebuilt more than this share of the
canvas."""
MISALIGNED_WARN_PX = 1.0
"""Warn when a registered pair still disagrees by more than this on the images."""


def mosaic_warnings(result: MosaicResult) -> list[str]:
    """What a person should look at before trusting ``mosaic.png``."""
    seen = int((result.robust.count > 0).sum())
    rebuilt = int(np.isin(result.provenance, SYNTHESISED).sum())
    out = []
    if result.inpaint.unfilled:
        out.append(
            f"{result.inpaint.unfilled} px kept the median: stage 2 reached its budget of "
            "[mosaic] max_inpaint_steps patches (raise it for a full rebuild)"
        )
    if seen and rebuilt / seen > REBUILT_WARN:
        out.append(
            f"{100 * rebuilt / seen:.1f} % of the canvas was rebuilt from other parts of the "
            "wall (stage 2: no frame saw it clearly); where the scene is not one plane this can "
            "be parallax rather than occlusion — compare mosaic.png with median.png"
        )
    for pair in result.registration.pairs:
        if pair.misalignment_px > MISALIGNED_WARN_PX:  # NaN (nothing to measure) compares False
            out.append(
                f"frames {pair.i} and {pair.j} still disagree by {pair.misalignment_px:.1f} px "
                f"after registration (median over {pair.misalignment_patches} windows): the "
                "scene is not one plane there, or the registration is off — look at mad.png"
            )
    return out


def metadata_error_px(
    to_reference: list[np.ndarray],
    meta: list[dict[str, Any]],
    reference: int,
    shape: tuple[int, ...],
) -> list[float | None]:
    """Per frame, how far our H_{t→ref} places it from where the ``to_reference`` its
    metadata gives does (a simulator's truth, a robot's pose prediction): the median over a
    grid of the frame, in its own pixels (:func:`~.registration.prior_offset_px`: finite too
    for a frame that does not overlap the reference); ``None`` where there is none, where
    it cannot be measured, or where the metadata's reference frame is not ours (its own
    ``to_reference`` is not the identity)."""
    given = meta[reference].get("to_reference")
    if given is None or not np.allclose(np.asarray(given, float), np.eye(3), atol=1e-6):
        return [None] * len(meta)
    out: list[float | None] = []
    for h, m in zip(to_reference, meta, strict=True):
        truth = m.get("to_reference")
        off = None if truth is None else prior_offset_px(h, np.asarray(truth, float), shape)
        out.append(None if off is None or not math.isfinite(off) else round(off, 4))
    return out


def write_outputs(
    result: MosaicResult, frame_set: FrameSet, cfg: MosaicSection, out: Path
) -> dict[str, Any]:
    """Write the images and ``mosaic.json`` into ``out`` (which exists); return the summary."""
    frames, names = frame_set.frames, frame_set.names
    _write_image(str(out / "median.png"), np.clip(result.robust.median, 0, 255).astype(np.uint8))
    mad = result.robust.mad
    scale = (
        float(np.quantile(mad[result.robust.count > 0], 0.99))
        if (result.robust.count > 0).any()
        else 1.0
    )
    mad8 = np.clip(mad / max(scale, 1e-6) * 255, 0, 255).astype(np.uint8)
    coloured = cv2.applyColorMap(mad8, cv2.COLORMAP_INFERNO)
    _write_image(
        str(out / "mad.png"), np.vstack([coloured, mad_scale_strip(coloured.shape[1], scale)])
    )
    _write_image(str(out / "outliers.png"), result.outliers.astype(np.uint8) * 255)
    _write_image(str(out / "stage1.png"), result.stage1)
    _write_image(str(out / "mosaic.png"), result.mosaic)
    picture = provenance_picture(result.provenance)
    _write_image(str(out / "provenance.png"), picture)
    _write_image(str(out / "provenance_codes.png"), result.provenance)
    confidence8 = np.round(np.clip(result.confidence, 0.0, 1.0) * 255).astype(np.uint8)
    _write_image(str(out / "confidence.png"), confidence8)
    seen = result.robust.count > 0
    reg = result.registration
    used_names = [names[i] for i in reg.frames]
    used_meta = [frame_set.meta[i] for i in reg.frames]
    truth_px = metadata_error_px(reg.to_reference, used_meta, reg.reference, frames[0].shape)
    dropped = [{"file": names[i], "reason": reason} for i, reason in sorted(reg.dropped.items())]
    summary: dict[str, Any] = {
        "canvas": {
            "width": result.canvas.width,
            "height": result.canvas.height,
            # On the wall (frames.json's canvas): the texture's scale; else the reference's
            # perspective (null).
            "m_per_px": result.canvas.m_per_px,
            "from_reference": np.round(result.canvas.offset, 10).tolist(),
        },
        "reference": {"index": reg.reference, "file": used_names[reg.reference]},
        "frames": [
            {
                "file": n,
                "to_canvas": np.round(h, 10).tolist(),
                "direct": d,
                "exposure_gain": np.round(g, 5).tolist(),
                "metadata_error_px": e,
                "placed_by_prior": reg.placed_by_prior.get(i),
                "prior_refused": reg.prior_refused.get(i),
                # 1 σ of its placement relative to the reference, its own px (joint fit)
                "placement_sigma_px": (
                    round(reg.placement_sigma_px[i], 3) if i in reg.placement_sigma_px else None
                ),
                "meta": m,
            }
            for i, n, h, d, g, e, m in zip(
                reg.frames,
                used_names,
                result.to_canvas,
                reg.direct,
                result.exposure_gains,
                truth_px,
                used_meta,
                strict=True,
            )
        ],
        "dropped_frames": dropped,
        "pairs": [{**p.to_dict(), "files": [names[p.i], names[p.j]]} for p in reg.pairs],
        "registration_graph": {
            # With [mosaic] joint_registration: every pair measured (consecutive, direct to
            # the reference, overlapping), its loop checks, rejection and joint-fit residual.
            "pairs": [
                {**e.to_dict(), "files": [names[e.pair.i], names[e.pair.j]]} for e in reg.graph
            ],
            "rejected": sum(e.rejected is not None for e in reg.graph),
            # With the cameras (frames.json's captures): the calibrated fit, or why not.
            "calibrated": reg.calibrated or None,
        },
        "outlier_fraction": round(result.outlier_fraction, 5),
        "mad_png": {
            "full_scale": round(scale, 3),
            "unit": "grey levels, summed over channels",
            "scale_strip_px": SCALE_STRIP_PX,
        },
        "inpainting": {
            "timeline_steps": result.inpaint.timeline_steps,
            "cpt_steps": result.inpaint.steps,
            "left_for_stage2_px": result.inpaint.waiting,
            "kept_median_px": result.inpaint.kept,
            "unfilled_px": result.inpaint.unfilled,
            "lattice_copied_px": result.inpaint.lattice_copied,
            "lattice_cpt_steps": result.inpaint.lattice_steps,
        },
        # [mosaic] parallax_occluders: what stands in front of the wall in every view (null:
        # off, or no capture geometry in frames.json).
        "in_front": None
        if result.in_front is None
        else {
            "views_paired": result.in_front.views_paired,
            "px": result.in_front.flagged_px,
            "m2": None
            if result.canvas.m_per_px is None
            else round(result.in_front.flagged_px * result.canvas.m_per_px**2, 3),
        },
        # [mosaic] lattice: the facade's periods stage 2 used (null: off, or nothing to fill).
        "lattice": None if result.lattice is None else result.lattice.to_dict(),
        "provenance": {
            "codes_png": "provenance_codes.png",
            "legend_px": picture.shape[0] - result.canvas.height,
            "classes": class_counts(result.provenance),
            "regions": [v.to_dict() for v in result.regions],
            "regions_kept_median": sum(not v.rebuilt for v in result.regions),
        },
        "confidence": {
            "png": "confidence.png",
            "scale": "grey level / 255",
            "mean_over_seen": round(float(result.confidence[seen].mean()), 4)
            if seen.any()
            else 0.0,
        },
        "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()},
        "warnings": [
            f"{d['file']}: left out of the mosaic, it could not be registered ({d['reason']})"
            for d in dropped
        ]
        + [f"{names[i]}: {why}" for i, why in sorted(reg.placed_by_prior.items())]
        + [f"{names[i]}: {why}" for i, why in sorted(reg.prior_refused.items())]
        + _placement_warnings(reg.placement_sigma_px, names)
        + ([f"calibrated fit {reg.calibrated}"] if reg.calibrated.startswith("not used") else [])
        + [
            f"pair {names[e.pair.i]} → {names[e.pair.j]} left out of the joint fit: {e.rejected}"
            for e in reg.graph
            if e.rejected is not None
        ]
        + mosaic_warnings(result),
        "config": cfg.model_dump(mode="json"),
        "frames_json": str(frame_set.meta_path) if frame_set.meta_path else None,
    }
    (out / "mosaic.json").write_text(json.dumps(summary, indent=1) + "\n")
    return summary


def _placement_warnings(sigma_px: dict[int, float], names: Sequence[str]) -> list[str]:
    """One warning per σ beyond :data:`PLACEMENT_WARN_PX`: the frames of a burst (one view)
    share their view's σ and are named together, not a warning each (a 74 m wall's 66
    frames gave 60 near-identical lines)."""
    by_sigma: dict[float, list[int]] = {}
    for i, px in sorted(sigma_px.items()):
        if px > PLACEMENT_WARN_PX:
            by_sigma.setdefault(px, []).append(i)
    return [
        f"{', '.join(names[i] for i in frames)}: placed only to within ±{_px(px)} (1 σ of the "
        f"joint fit, beyond {PLACEMENT_WARN_PX:g} px): a long chain of pairs joins "
        f"{'it' if len(frames) == 1 else 'them'} to the reference, each a little uncertain — "
        "expect that far from the true place relative to the reference frame"
        for px, frames in sorted(by_sigma.items(), key=lambda item: min(item[1]))
    ]


SCALE_STRIP_PX = 28
"""Height of the colour scale under ``mad.png``'s canvas."""


def mad_scale_strip(width: int, full_scale: float) -> np.ndarray:
    """A strip as wide as the canvas: the colour ramp from 0 to ``full_scale`` (the 99th
    percentile of the summed MAD) over its left part, labelled at both ends."""
    strip = np.full((SCALE_STRIP_PX, width, 3), 255, np.uint8)
    ramp_w = max(2, min(width // 2, 256))
    ramp = np.linspace(0, 255, ramp_w).astype(np.uint8)[None, :].repeat(10, axis=0)
    strip[4:14, 4 : 4 + ramp_w] = cv2.applyColorMap(ramp, cv2.COLORMAP_INFERNO)[:, : width - 4]
    font, size = cv2.FONT_HERSHEY_SIMPLEX, 0.35
    cv2.putText(strip, "0", (4, 25), font, size, (0, 0, 0), 1, cv2.LINE_AA)
    label = f"{full_scale:.1f} (summed MAD, grey levels; p99)"
    cv2.putText(strip, label, (max(14, 4 + ramp_w - 40), 25), font, size, (0, 0, 0), 1, cv2.LINE_AA)
    return strip


def _write_image(path: str, image: np.ndarray) -> None:
    if not cv2.imwrite(path, image):
        raise InputError(f"{path}: cannot write the image")


def _px(sigma: float) -> str:
    return f"{sigma:.1f} px" if sigma < 1000 else "more than 1000 px (the images hardly place it)"
