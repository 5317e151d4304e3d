"""The input of a mosaic: a folder of frames, optionally with a ``frames.json`` that orders
them, names the reference and carries per-frame metadata (a simulator's true homographies, a
robot's pose prediction as ``to_reference``, with its uncertainty as ``to_reference_cov_px2``:
the 2 × 2 covariance, px², of where the prediction puts the frame, in its own pixels, x right
and y down) — or a video file. Used by ``facadebot mosaic``
and the worker.

- :func:`read_frames`: a folder; ``pattern`` (a glob on the file name) keeps only the files
  that match it, ``every`` keeps every n-th of those.
- :func:`read_video`: every ``every``-th frame of a video file, each named ``FILE#INDEX``.
"""

from __future__ import annotations

import fnmatch
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.errors import InputError

from .calibrated import CameraPrior
from .canvas import Rectification
from .parallax import WallGeometry

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}
VIDEO_SUFFIXES = {".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v"}
Progress = Callable[[int, int], None]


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
    rectification: Rectification | None = None
    """``frames.json``'s ``canvas``: the mosaic on the wall rather than in the reference's
    perspective (with the reference it names)."""

    def priors(self) -> list[np.ndarray | None] | None:
        """Each frame's ``to_reference`` from frames.json (None where it has none); None
        when no frame has one."""
        found = [
            np.asarray(m["to_reference"], dtype=float) if "to_reference" in m else None
            for m in self.meta
        ]
        return found if any(h is not None for h in found) else None

    def viewpoints(self) -> list[tuple[float, float] | None] | None:
        """Where each frame was seen from, metres (frames.json's ``viewpoint_m``, else the
        robot's position in its ``capture.pose``; None where neither is given); None when no
        frame says. Frames from elsewhere show parallax: the background model's motion cue."""
        found: list[tuple[float, float] | None] = []
        for m in self.meta:
            if "viewpoint_m" in m:
                found.append((float(m["viewpoint_m"][0]), float(m["viewpoint_m"][1])))
                continue
            pose = m.get("capture", {}).get("pose") if isinstance(m.get("capture"), dict) else None
            if isinstance(pose, dict) and all(
                isinstance(pose.get(k), int | float) and np.isfinite(pose[k])
                for k in ("x_m", "y_m")
            ):
                found.append((float(pose["x_m"]), float(pose["y_m"])))
            else:
                found.append(None)
        return found if any(v is not None for v in found) else None

    def wall_geometry(self) -> WallGeometry | None:
        """The wall (frames.json's captures' ``wall``) and each frame's camera centre (its
        capture's pose and camera mount, where the geometry is measured), for
        :mod:`.parallax`; None without a wall or any camera."""
        wall = None
        cameras: list[tuple[float, float, float] | None] = []
        for m in self.meta:
            cap = _measured_capture(m)
            camera = None
            if cap is not None:
                try:
                    pose, mount = cap["pose"], cap["camera"]
                    x, y, yaw = float(pose["x_m"]), float(pose["y_m"]), float(pose["yaw_rad"])
                    fwd, up = float(mount["mount_forward_m"]), float(mount["mount_height_m"])
                    here, there = _wall_ends(cap["wall"])
                    height = float(cap["wall"]["height_m"])
                except (KeyError, TypeError, ValueError, IndexError):
                    pass
                else:
                    centre = (x + fwd * math.cos(yaw), y + fwd * math.sin(yaw), up)
                    if all(map(math.isfinite, (*centre, *here, *there, height))):
                        camera = centre
                        wall = wall or (here, there, height)
            cameras.append(camera)
        if wall is None:
            return None
        return WallGeometry(wall[0], wall[1], wall[2], cameras)

    def cameras(self) -> list[CameraPrior | None] | None:
        """Each frame's intrinsics and prior pose as its wall → image homography (its capture's
        ``camera``, ``pose`` and ``ptz``, where the geometry is measured and the wall is the
        first frame's), for the calibrated fit (:mod:`.calibrated`); None where no frame has
        one."""
        from facadebot.camera_geometry import Intrinsics, camera_pose, wall_to_image

        out: list[CameraPrior | None] = []
        wall = None
        for m in self.meta:
            cap = _measured_capture(m)
            prior = None
            if cap is not None:
                try:
                    pose, cam, ptz = cap["pose"], cap["camera"], cap["ptz"]
                    k = Intrinsics(
                        float(cam["fx"]),
                        float(cam["fy"]),
                        float(cam["cx"]),
                        float(cam["cy"]),
                        int(cam["width"]),
                        int(cam["height"]),
                    )
                    here, there = _wall_ends(cap["wall"])
                    seen_from = camera_pose(
                        float(pose["x_m"]),
                        float(pose["y_m"]),
                        float(pose["yaw_rad"]),
                        math.radians(float(ptz["pan_deg"])),
                        math.radians(float(ptz["tilt_deg"])),
                        mount_height_m=float(cam["mount_height_m"]),
                        mount_forward_m=float(cam["mount_forward_m"]),
                    )
                except (KeyError, TypeError, ValueError, IndexError):
                    pass
                else:
                    wall = wall or (here, there)
                    h = wall_to_image(k, seen_from, *wall)
                    if (here, there) == wall and np.isfinite(h).all() and abs(np.linalg.det(h)) > 0:
                        prior = CameraPrior(k.matrix, h)
            out.append(prior)
        return out if any(c is not None for c in out) else None

    def prior_covariances(self) -> list[np.ndarray | None] | None:
        """Each frame's ``to_reference_cov_px2`` from frames.json (2 × 2 px², None where it
        has none); None when no frame has one."""
        found = [
            np.asarray(m["to_reference_cov_px2"], dtype=float)
            if "to_reference_cov_px2" in m
            else None
            for m in self.meta
        ]
        return found if any(c is not None for c in found) else None


def _measured_capture(meta: dict[str, Any]) -> dict[str, Any] | None:
    """A frame's frames.json ``capture`` where its geometry is measured, else None."""
    cap = meta.get("capture")
    if isinstance(cap, dict) and cap.get("geometry", "measured") == "measured":
        return cap
    return None


def _wall_ends(spec: Any) -> tuple[tuple[float, float], tuple[float, float]]:
    """A capture's ``wall`` line, (start, end) in metres (KeyError, TypeError, ValueError or
    IndexError where it is not one)."""
    return (
        (float(spec["start_m"][0]), float(spec["start_m"][1])),
        (float(spec["end_m"][0]), float(spec["end_m"][1])),
    )


def read_frames_json(path: Path) -> tuple[list[dict[str, Any]], int | None]:
    """``frames.json``'s entries (each with a ``file``) and its ``reference``, checked."""
    entries, reference, _canvas = _parse_frames_json(path)
    return entries, reference


def _parse_frames_json(
    path: Path,
) -> tuple[list[dict[str, Any]], int | None, Rectification | None]:
    """:func:`read_frames_json` and the ``canvas`` (:func:`read_canvas`), from one read."""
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
        if "viewpoint_m" in entry:
            v = entry["viewpoint_m"]
            if not (
                isinstance(v, list)
                and len(v) in (2, 3)
                and all(isinstance(c, int | float) and not isinstance(c, bool) for c in v)
                and all(np.isfinite(c) for c in v)
            ):
                raise InputError(
                    f"{path}: frames[{k}].viewpoint_m must be [x, y] or [x, y, z] in metres"
                )
        if "to_reference_cov_px2" in entry:
            _check_covariance(entry["to_reference_cov_px2"], f"{path}: frames[{k}]")
    reference = doc.get("reference")
    if reference is not None and (
        isinstance(reference, bool)
        or not isinstance(reference, int)
        or not 0 <= reference < len(entries)
    ):
        raise InputError(
            f"{path}: reference must be the index of one of its {len(entries)} frames (got {reference!r})"
        )
    return entries, reference, read_canvas(doc.get("canvas"), path)


def _check_covariance(value: Any, where: str) -> None:
    """``to_reference_cov_px2``: a symmetric, positive definite 2 × 2 matrix of numbers
    (px²), or an :class:`InputError` naming ``where``."""
    c = np.asarray(value, dtype=object)
    ok = c.shape == (2, 2) and all(
        isinstance(v, int | float) and not isinstance(v, bool) and np.isfinite(v) for v in c.ravel()
    )
    if ok:
        m = c.astype(float)
        ok = abs(m[0, 1] - m[1, 0]) <= 1e-9 * max(1.0, abs(m).max()) and bool(
            np.all(np.linalg.eigvalsh(m) > 0)
        )
    if not ok:
        raise InputError(
            f"{where}.to_reference_cov_px2 must be a symmetric, positive definite 2 × 2 "
            "matrix of numbers (px²)"
        )


def read_frames(
    folder: Path,
    *,
    pattern: str | None = None,
    every: int = 1,
    progress: Progress | None = None,
) -> FrameSet:
    """The readable images of ``folder``: those ``frames.json`` lists, in its order, when there
    is one, else all images in name order — of those, the ones whose name matches ``pattern``
    (a glob such as ``frame_*.png``) when given, and every ``every``-th. Unreadable ones are
    skipped with a warning."""
    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of frames")
    if every < 1:
        raise InputError(f"every must be at least 1 (got {every})")
    meta_path = folder / "frames.json" if (folder / "frames.json").exists() else None
    reference, rectification = None, None
    if meta_path is not None:
        paths, metas, reference, rectification = _listed(folder, meta_path)
    else:
        paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        metas = [{} for _ in paths]
    ref_name = paths[reference].name if reference is not None else None
    keep = [
        k for k, p in enumerate(paths) if pattern is None or fnmatch.fnmatchcase(p.name, pattern)
    ][::every]
    if not keep:
        raise InputError(
            f"{folder}: none of its {len(paths)} image files "
            + (f"matches {pattern!r}" if pattern else "is left")
        )
    if ref_name is not None and ref_name not in {paths[k].name for k in keep}:
        log.info(
            "%s: the reference %s is not among the frames kept; using the default", folder, ref_name
        )
        ref_name = None
    frames, names, kept_meta = _read_images(
        [paths[k] for k in keep], [metas[k] for k in keep], ref_name, meta_path, progress
    )
    _check_frames(str(folder), frames, names, f"{len(keep)} image files")
    ref = names.index(ref_name) if ref_name is not None else None
    # The canvas is the reference's rectification: without the reference it names, none.
    return FrameSet(
        frames, names, kept_meta, ref, meta_path, rectification if ref is not None else None
    )


def read_canvas(spec: Any, path: Path) -> Rectification | None:
    """``frames.json``'s (``path``'s) optional ``canvas`` ``spec``: ``{"from_reference": 3 × 3,
    "bounds_px": [x0, y0, x1, y1], "m_per_px": m}`` — reference pixels → the wall's metric
    pixels, the wall's extent in them, its scale (see :class:`.canvas.Rectification`)."""
    if spec is None:
        return None
    try:
        h = np.asarray(spec["from_reference"], dtype=float)
        bounds = tuple(float(v) for v in spec["bounds_px"])
        m = float(spec["m_per_px"])
    except (KeyError, TypeError, ValueError):
        raise InputError(
            f'{path}: canvas needs "from_reference" (3 × 3), "bounds_px" ([x0, y0, x1, y1]) '
            'and "m_per_px" (a number)'
        ) from None
    ok = (
        h.shape == (3, 3)
        and np.all(np.isfinite(h))
        and abs(np.linalg.det(h)) > 1e-12
        and len(bounds) == 4
        and all(np.isfinite(bounds))
        and bounds[0] < bounds[2]
        and bounds[1] < bounds[3]
        and np.isfinite(m)
        and m > 0
    )
    if not ok:
        raise InputError(
            f"{path}: canvas: from_reference must be an invertible 3 × 3 matrix, bounds_px "
            "x0 < x1 and y0 < y1, m_per_px positive"
        )
    x0, y0, x1, y1 = bounds
    return Rectification(h, (x0, y0, x1, y1), m)


def _listed(
    folder: Path, meta_path: Path
) -> tuple[list[Path], list[dict[str, Any]], int | None, Rectification | None]:
    """The files ``frames.json`` lists (each checked to exist), their metadata, the reference,
    the canvas."""
    entries, reference, canvas = _parse_frames_json(meta_path)
    for k, entry in enumerate(entries):
        if not (folder / entry["file"]).is_file():
            raise InputError(f"{meta_path}: frames[{k}]: {folder / entry['file']} does not exist")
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
    return paths, metas, reference, canvas


def _read_images(
    paths: list[Path],
    metas: list[dict[str, Any]],
    ref_name: str | None,
    meta_path: Path | None,
    progress: Progress | None,
) -> tuple[list[np.ndarray], list[str], list[dict[str, Any]]]:
    import cv2

    frames, names, kept_meta = [], [], []
    for k, (p, meta) in enumerate(zip(paths, metas, strict=True)):
        img = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if progress is not None:
            progress(k + 1, len(paths))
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
    return frames, names, kept_meta


def _check_frames(source: str, frames: list[np.ndarray], names: list[str], given: str) -> None:
    if len(frames) < 2:
        raise InputError(
            f"{source}: {len(frames)} readable frame(s) ({given}); a mosaic needs at least 2"
        )
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        sizes = ", ".join(
            f"{n} {f.shape[1]}×{f.shape[0]}"
            for n, f in zip(names, frames, strict=True)
            if f.shape != frames[0].shape
        )
        raise InputError(
            f"{source}: frames differ in size ({names[0]} is {frames[0].shape[1]}×{frames[0].shape[0]}; {sizes})"
        )


def read_video(path: Path, *, every: int = 1, progress: Progress | None = None) -> FrameSet:
    """Every ``every``-th frame of the video file ``path`` (the first included), named
    ``NAME#INDEX`` with the frame's index in the video; metadata: ``video_frame`` and, where
    the container gives it, ``video_time_s``."""
    import cv2

    if not path.is_file():
        raise InputError(f"{path}: no such video file")
    if every < 1:
        raise InputError(f"every must be at least 1 (got {every})")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise InputError(f"{path}: not a video OpenCV can read")
    total = int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
    frames, names, metas = [], [], []
    index = 0
    try:
        while True:
            ok, frame = capture.read()
            if not ok:
                break
            if index % every == 0:
                frames.append(frame)
                names.append(f"{path.name}#{index}")
                meta: dict[str, Any] = {"video_frame": index}
                msec = capture.get(cv2.CAP_PROP_POS_MSEC)
                if msec > 0:
                    meta["video_time_s"] = round(msec / 1000.0, 4)
                metas.append(meta)
            index += 1
            if progress is not None:
                progress(index, max(total, index))
    finally:
        capture.release()
    _check_frames(str(path), frames, names, f"{index} video frames, every {every}")
    return FrameSet(frames, names, metas, None, None)
