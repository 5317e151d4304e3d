"""Each frame's homography to its wall's reference frame, predicted from capture metadata.

The camera of frame t is where the pose and the PTZ head put it
(:func:`facadebot.camera_geometry.camera_pose`: the vehicle's x, y and yaw, the head's pan
and tilt, the mount's height and forward offset), with the intrinsics its metadata carries;
the wall is the vertical plane through its two ends (:func:`wall_plane`). The plane-induced
homography from frame t's pixels to the reference frame's (:func:`plane_homography`) is the
prediction that ``frames.json`` gives the mosaic as ``to_reference``: the registration's
prior, and the check :func:`facadebot.mosaic.outputs.metadata_error_px` reports against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from facadebot.camera_geometry import (
    CameraPose,
    FloatArray,
    camera_pose,
    plane_homography,
    wall_plane,
)
from facadebot.capture.message import CaptureMeta


def reference_index(n_frames: int) -> int:
    """The middle frame (⌈n/2⌉ − 1, as the mosaic's own default), so predictions stay short."""
    return max(0, math.ceil(n_frames / 2) - 1)


def frame_camera(meta: CaptureMeta) -> CameraPose:
    """Where frame ``meta``'s camera was and where it looked."""
    return camera_pose(
        meta.pose.x_m,
        meta.pose.y_m,
        meta.pose.yaw_rad,
        math.radians(meta.ptz.pan_deg),
        math.radians(meta.ptz.tilt_deg),
        mount_height_m=meta.camera.mount_height_m,
        mount_forward_m=meta.camera.mount_forward_m,
    )


def predicted_to_reference(metas: Sequence[CaptureMeta], reference: int) -> list[FloatArray | None]:
    """H (frame t → reference pixels) per frame; None where the geometry is unknown, the
    frame shows another wall, or the camera sits on the wall's plane."""
    ref = metas[reference]
    if ref.geometry != "measured":
        return [None] * len(metas)
    normal, offset = wall_plane(ref.wall.start_m, ref.wall.end_m)
    k_ref, pose_ref = ref.camera.intrinsics(), frame_camera(ref)
    out: list[FloatArray | None] = []
    for meta in metas:
        if meta.geometry != "measured" or meta.wall != ref.wall:
            out.append(None)
            continue
        pose = frame_camera(meta)
        if abs(offset - float(normal @ pose.centre)) < 1e-6:
            out.append(None)
            continue
        with np.errstate(all="ignore"):
            h = plane_homography(meta.camera.intrinsics(), pose, k_ref, pose_ref, normal, offset)
        out.append(h if np.all(np.isfinite(h)) else None)
    return out


def along_wall_m(meta: CaptureMeta) -> float:
    """Where on its wall the frame looks: the image centre's ray met with the wall's plane,
    as metres along the wall from its start (the span's middle where the ray misses it)."""
    pose = frame_camera(meta)
    normal, offset = wall_plane(meta.wall.start_m, meta.wall.end_m)
    forward = pose.rotation[2]
    a = np.array([*meta.wall.start_m, 0.0])
    d = np.array([*meta.wall.end_m, 0.0]) - a
    d /= np.linalg.norm(d)
    denom = float(normal @ forward)
    if abs(denom) > 1e-6:
        t = (offset - float(normal @ pose.centre)) / denom
        if t > 0:
            return float((pose.centre + t * forward - a) @ d)
    return float(sum(meta.span_m) / 2.0)


def frames_json(
    metas: Sequence[CaptureMeta], names: Sequence[str], *, robot: str, wall: int, pass_seq: int
) -> dict[str, Any]:
    """The ``frames.json`` of a pass (read by :func:`facadebot.mosaic.frames.read_frames`):
    frames in the order they look along the wall (:func:`along_wall_m`; a pass gathers
    frames from several guards, and registration pairs each frame with the one before it),
    the middle one the reference, each with its predicted ``to_reference`` where known and
    its capture metadata."""
    order = sorted(range(len(metas)), key=lambda k: (along_wall_m(metas[k]), metas[k].seq))
    metas = [metas[k] for k in order]
    names = [names[k] for k in order]
    reference = reference_index(len(metas))
    predicted = predicted_to_reference(metas, reference) if metas else []
    entries = []
    for name, meta, h in zip(names, metas, predicted, strict=True):
        entry: dict[str, Any] = {"file": name, "seq": meta.seq}
        if h is not None:
            entry["to_reference"] = np.round(h, 10).tolist()
        entry["capture"] = meta.model_dump(mode="json", by_alias=True)
        entries.append(entry)
    return {
        "robot": robot,
        "wall": wall,
        "pass": pass_seq,
        "reference": reference,
        "prediction": "pose + PTZ + intrinsics, wall plane (facadebot.camera_geometry)",
        "frames": entries,
    }
