"""``facadebot mosaic``: a clean facade mosaic from a folder of overlapping frames."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.config import MosaicSection, load_config
from facadebot.errors import InputError

from .common import EXIT_OK, HelpFormatter, output_dir, print_json

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def register(commands: Any) -> None:
    mosaic = commands.add_parser(
        "mosaic",
        help="build a clean facade mosaic from overlapping frames",
        formatter_class=HelpFormatter,
        description="Register the frames (KLT, SIFT fallback, ECC refinement), build the temporal median "
        "and MAD, mark MAD outliers, and fill them by timeline inpainting then CPT.",
        epilog="examples:\n  facadebot sim sequence -o out/seq\n  facadebot mosaic out/seq/frames -o out/mosaic\n"
        "  facadebot mosaic photos/ -o out/wall --config config/worker.toml --json\n\n"
        "outputs in OUT/: median.png, mad.png, outliers.png, stage1.png, mosaic.png, mosaic.json",
    )
    mosaic.add_argument(
        "frames",
        type=Path,
        help="folder of frames: PNG or JPEG, sorted by name — or, when it holds a frames.json "
        '({"frames": [{"file": …}, …], "reference": i}), the frames it lists, in its order',
    )
    mosaic.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    mosaic.add_argument(
        "--config", type=Path, help="a worker or tools config; its [mosaic] section is used"
    )
    mosaic.add_argument("--json", action="store_true", help="print mosaic.json's summary as JSON")
    mosaic.set_defaults(run=_mosaic)


@dataclass
class FrameSet:
    """The frames of a folder, in order, with what its ``frames.json`` says about them."""

    frames: list[np.ndarray]
    names: list[str]
    meta: list[dict[str, Any]]
    """Per frame, the keys of its ``frames.json`` entry other than ``file`` ({} without one)."""
    reference: int | None = None
    """The 0-based reference frame ``frames.json`` names, if it names one."""
    meta_path: Path | None = None


def _frames_json(path: Path) -> tuple[list[dict[str, Any]], int | None]:
    """``frames.json``'s entries (each with a ``file``) and its ``reference``, checked."""
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise InputError(
            f"{path}: not JSON ({err.msg} at line {err.lineno} column {err.colno})"
        ) from None
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable ({err})") from None
    entries = doc.get("frames") if isinstance(doc, dict) else None
    if not isinstance(entries, list) or not entries:
        raise InputError(f'{path}: needs an object with a non-empty "frames" list')
    seen: set[str] = set()
    for k, entry in enumerate(entries):
        name = entry.get("file") if isinstance(entry, dict) else None
        if not isinstance(name, str) or not name or Path(name).name != name:
            raise InputError(
                f'{path}: frames[{k}] needs "file", the name of an image in this folder'
            )
        if name in seen:
            raise InputError(f"{path}: frames[{k}]: {name} is listed twice")
        seen.add(name)
        if "to_reference" in entry:
            h = np.asarray(entry["to_reference"], dtype=object)
            if h.shape != (3, 3) or not all(
                isinstance(v, int | float) and np.isfinite(v) for v in h.ravel()
            ):
                raise InputError(
                    f"{path}: frames[{k}].to_reference must be a 3 × 3 matrix of numbers"
                )
    reference = doc.get("reference")
    if reference is not None and (
        isinstance(reference, bool)
        or not isinstance(reference, int)
        or not 0 <= reference < len(entries)
    ):
        raise InputError(
            f"{path}: reference must be the index of one of its {len(entries)} frames (got {reference!r})"
        )
    return entries, reference


def read_frames(folder: Path) -> FrameSet:
    """The readable images of ``folder``: those ``frames.json`` lists, in its order, when there
    is one, else all images in name order; unreadable ones are skipped with a warning."""
    import cv2

    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of frames")
    meta_path = folder / "frames.json" if (folder / "frames.json").exists() else None
    reference = None
    if meta_path is not None:
        entries, reference = _frames_json(meta_path)
        for k, entry in enumerate(entries):
            if not (folder / entry["file"]).is_file():
                raise InputError(
                    f"{meta_path}: frames[{k}]: {folder / entry['file']} does not exist"
                )
        listed = {e["file"] for e in entries}
        unlisted = [p.name for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES]
        unlisted = sorted(n for n in unlisted if n not in listed)
        if unlisted:
            log.info(
                "%d image(s) not listed in %s left out: %s",
                len(unlisted),
                meta_path,
                ", ".join(unlisted[:5]),
            )
        paths = [folder / e["file"] for e in entries]
        metas = [{k: v for k, v in e.items() if k != "file"} for e in entries]
    else:
        paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        metas = [{} for _ in paths]
    frames, names, kept_meta = [], [], []
    ref_name = paths[reference].name if reference is not None else None
    for p, meta in zip(paths, metas, strict=True):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if img is None:
            if p.name == ref_name:
                raise InputError(
                    f"{p}: the reference frame named in {meta_path} is unreadable or corrupt"
                )
            log.warning("%s: unreadable or corrupt image; skipped", p)
            continue
        frames.append(img)
        names.append(p.name)
        kept_meta.append(meta)
    if len(frames) < 2:
        raise InputError(
            f"{folder}: {len(frames)} readable frame(s) ({len(paths)} image files); a mosaic needs at least 2"
        )
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        sizes = ", ".join(
            f"{n} {f.shape[1]}×{f.shape[0]}"
            for n, f in zip(names, frames, strict=True)
            if f.shape != frames[0].shape
        )
        raise InputError(
            f"{folder}: frames differ in size ({names[0]} is {frames[0].shape[1]}×{frames[0].shape[0]}; {sizes})"
        )
    ref = names.index(ref_name) if ref_name is not None else None
    return FrameSet(frames, names, kept_meta, ref, meta_path)


def metadata_error_px(
    to_reference: list[np.ndarray],
    meta: list[dict[str, Any]],
    reference: int,
    shape: tuple[int, ...],
) -> list[float | None]:
    """Per frame, the median distance over a grid of the frame between our H_{t→ref} and the
    ``to_reference`` its metadata gives (a simulator's truth, a robot's pose prediction);
    ``None`` where there is none, or where the metadata's reference frame is not ours (its own
    ``to_reference`` is not the identity)."""
    from facadebot.mosaic.registration import grid_error

    given = meta[reference].get("to_reference")
    if given is None or not np.allclose(np.asarray(given, float), np.eye(3), atol=1e-6):
        return [None] * len(meta)
    out: list[float | None] = []
    for h, m in zip(to_reference, meta, strict=True):
        truth = m.get("to_reference")
        out.append(
            None
            if truth is None
            else round(grid_error(h, np.asarray(truth, float), shape, shape), 4)
        )
    return out


def _mosaic(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from facadebot.mosaic.pipeline import build_mosaic

    cfg = MosaicSection()
    if args.config is not None:
        cfg = getattr(load_config(args.config), "mosaic", cfg)
    frame_set = read_frames(args.frames)
    frames, names = frame_set.frames, frame_set.names
    bar = tqdm(total=1, desc="mosaic", file=sys.stderr, disable=None, leave=False)

    def progress(stage: str, done: int, total: int) -> None:
        bar.set_description_str(stage)
        bar.total, bar.n = total, done
        bar.refresh()

    try:
        result = build_mosaic(frames, cfg, reference=frame_set.reference, progress=progress)
    finally:
        bar.close()
    out = output_dir(args.output)
    cv2.imwrite(str(out / "median.png"), np.clip(result.robust.median, 0, 255).astype(np.uint8))
    mad = result.robust.mad
    scale = (
        float(np.quantile(mad[result.robust.count > 0], 0.99))
        if (result.robust.count > 0).any()
        else 1.0
    )
    mad8 = np.clip(mad / max(scale, 1e-6) * 255, 0, 255).astype(np.uint8)
    cv2.imwrite(str(out / "mad.png"), cv2.applyColorMap(mad8, cv2.COLORMAP_INFERNO))
    cv2.imwrite(str(out / "outliers.png"), result.outliers.astype(np.uint8) * 255)
    cv2.imwrite(str(out / "stage1.png"), result.stage1)
    cv2.imwrite(str(out / "mosaic.png"), result.mosaic)
    reg = result.registration
    used_names = [names[i] for i in reg.frames]
    used_meta = [frame_set.meta[i] for i in reg.frames]
    truth_px = metadata_error_px(reg.to_reference, used_meta, reg.reference, frames[0].shape)
    dropped = [{"file": names[i], "reason": reason} for i, reason in sorted(reg.dropped.items())]
    summary: dict[str, Any] = {
        "canvas": {"width": result.canvas.width, "height": result.canvas.height},
        "reference": {"index": reg.reference, "file": used_names[reg.reference]},
        "frames": [
            {
                "file": n,
                "to_canvas": np.round(h, 10).tolist(),
                "direct": d,
                "exposure_gain": np.round(g, 5).tolist(),
                "metadata_error_px": e,
                "meta": m,
            }
            for n, h, d, g, e, m in zip(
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
        "outlier_fraction": round(result.outlier_fraction, 5),
        "inpainting": {
            "timeline_steps": result.inpaint.timeline_steps,
            "cpt_steps": result.inpaint.steps,
            "left_for_stage2_px": result.inpaint.waiting,
            "kept_median_px": result.inpaint.kept,
        },
        "timings_s": {k: round(v, 4) for k, v in result.timings_s.items()},
        "warnings": [
            f"{d['file']}: left out of the mosaic, it could not be registered ({d['reason']})"
            for d in dropped
        ]
        + mosaic_warnings(result),
        "config": cfg.model_dump(mode="json"),
        "frames_json": str(frame_set.meta_path) if frame_set.meta_path else None,
    }
    (out / "mosaic.json").write_text(json.dumps(summary, indent=1) + "\n")
    for warning in summary["warnings"]:
        log.warning("%s", warning)
    if args.json:
        print_json(
            {
                k: summary[k]
                for k in (
                    "canvas",
                    "reference",
                    "outlier_fraction",
                    "inpainting",
                    "timings_s",
                    "dropped_frames",
                    "warnings",
                )
            }
        )
        return EXIT_OK
    print(
        f"{len(reg.frames)} frames"
        + (f" (of {len(frames)})" if dropped else "")
        + f" → {result.canvas.width} × {result.canvas.height} canvas (reference "
        f"{used_names[reg.reference]}), {100 * result.outlier_fraction:.1f} % MAD outliers, "
        f"{result.timings_s['total']:.2f} s; wrote {out}/mosaic.png and median, mad, outliers, stage1, mosaic.json"
    )
    known = [e for e in truth_px if e is not None]
    if known:
        print(
            f"registration against frames.json's to_reference homographies: median "
            f"{float(np.median(known)):.2f} px, worst {max(known):.2f} px over {len(known)} frames"
        )
    return EXIT_OK


REBUILT_WARN = 0.05
"""Warn when exemplar inpainting (stage 2) rebuilt more than this share of the canvas."""
MISALIGNED_WARN_PX = 1.0
"""Warn when a registered pair still disagrees by more than this on the images."""


def mosaic_warnings(result: Any) -> list[str]:
    """What a person should look at before trusting ``mosaic.png``."""
    seen = int((result.robust.count > 0).sum())
    rebuilt = result.inpaint.waiting - result.inpaint.kept if result.inpaint.steps else 0
    out = []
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
