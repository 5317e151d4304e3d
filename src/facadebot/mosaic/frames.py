"""The input of a mosaic: a folder of frames, optionally with a ``frames.json`` that orders
them, names the reference and carries per-frame metadata (a simulator's true homographies, a
robot's pose prediction as ``to_reference``). Used by ``facadebot mosaic`` and the worker."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.errors import InputError

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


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


def read_frames_json(path: Path) -> tuple[list[dict[str, Any]], int | None]:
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
        entries, reference = read_frames_json(meta_path)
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
