"""Each frame's homography to its wall's reference frame, predicted from capture metadata.

The camera of frame t is where the pose and the PTZ head put it
(:func:`facadebot.camera_geometry.camera_pose`: the vehicle's x, y and yaw, the head's pan
and tilt, the mount's height and forward offset), with the intrinsics its metadata carries;
the wall is the vertical plane through its two ends (:func:`wall_plane`). The plane-induced
homography from frame t's pixels to the reference frame's (:func:`plane_homography`) is the
prediction that ``frames.json`` gives the mosaic as ``to_reference``: the registration's
prior, and the check :func:`facadebot.mosaic.outputs.metadata_error_px` reports against.
With it goes the prediction's uncertainty, ``to_reference_cov_px2``
(:func:`predicted_covariance_px2`): the pose's covariance (with the GPS's unmodelled error,
:data:`UNMODELLED_POSITION_SIGMA_M`, and the head's, assumed :data:`PAN_TILT_SIGMA_DEG`)
carried into the frame's pixels, by which the mosaic gates the
registration against the prediction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.camera_geometry import (
    CameraPose,
    FloatArray,
    camera_pose,
    plane_homography,
    wall_plane,
    wall_to_image,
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


PAN_TILT_SIGMA_DEG = 0.2
"""σ assumed for the head's reported pan and tilt (the capture carries no covariance for
them): VISCA reports positions in steps of about 0.075°, and backlash and the mount's play
add about as much again. 0.2° is about 1 px at 60° over 360 px."""
UNMODELLED_POSITION_SIGMA_M = 0.1
"""σ per axis added to the pose's own position covariance: the EKF's covariance is what its
measurements' noise models allow, and a GPS receiver near a wall — where every capture is
taken — has multipath and bias those models leave out (the demo's EKF said 2–7 cm where the
truth was 4–23 cm off, 0.38 m between two frames: its priors 14–36 px off at 3–5 σ, and the
gate took a prior over a registration the images supported)."""
_STEPS = (0.01, 0.01, 1e-4, 1e-4, 1e-4)
"""Central-difference steps over (x m, y m, yaw rad, pan rad, tilt rad)."""


def predicted_covariance_px2(meta: CaptureMeta) -> FloatArray | None:
    """The 2 × 2 covariance (px², x right, y down) of where the frame's prediction puts its
    centre, in its own pixels, from the uncertainty of its own camera: the pose's covariance
    over (x, y, yaw) with :data:`UNMODELLED_POSITION_SIGMA_M` added on x and y, and
    :data:`PAN_TILT_SIGMA_DEG` on pan and tilt, carried to first order,
    C = J Σ Jᵀ, with J the derivative of the centre's displacement H_e c − c by the five
    parameters (central differences; H_e the wall-plane homography from the frame's pixels
    seen from the perturbed camera to its pixels from the estimated one). The intrinsics and
    the wall's plane are taken as exact. None where the geometry is unknown or the camera
    sits on the wall's plane."""
    if meta.geometry != "measured":
        return None
    normal, offset = wall_plane(meta.wall.start_m, meta.wall.end_m)
    k = meta.camera.intrinsics()
    base = np.array(
        [
            meta.pose.x_m,
            meta.pose.y_m,
            meta.pose.yaw_rad,
            math.radians(meta.ptz.pan_deg),
            math.radians(meta.ptz.tilt_deg),
        ]
    )

    def camera(q: npt.NDArray[np.float64]) -> CameraPose:
        return camera_pose(
            *(float(v) for v in q),
            mount_height_m=meta.camera.mount_height_m,
            mount_forward_m=meta.camera.mount_forward_m,
        )

    nominal = camera(base)
    if abs(offset - float(normal @ nominal.centre)) < 1e-6:
        return None
    centre = np.array([k.cx, k.cy, 1.0])
    jac = np.zeros((2, 5))
    for n, step in enumerate(_STEPS):
        moved = []
        for sign in (1.0, -1.0):
            q = base.copy()
            q[n] += sign * step
            with np.errstate(all="ignore"):
                h = plane_homography(k, camera(q), k, nominal, normal, offset)
            p = h @ centre
            moved.append(p[:2] / p[2])
        jac[:, n] = (moved[0] - moved[1]) / (2 * step)
    sigma = np.zeros((5, 5))
    sigma[:3, :3] = np.asarray(meta.pose.covariance, dtype=float)
    sigma[0, 0] += UNMODELLED_POSITION_SIGMA_M**2
    sigma[1, 1] += UNMODELLED_POSITION_SIGMA_M**2
    sigma[3, 3] = sigma[4, 4] = math.radians(PAN_TILT_SIGMA_DEG) ** 2
    cov = jac @ sigma @ jac.T
    cov = (cov + cov.T) / 2
    if not np.all(np.isfinite(cov)) or np.any(np.linalg.eigvalsh(cov) <= 0):
        return None
    return np.asarray(cov, np.float64)


CANVAS_MARGIN_M = 1.0
"""The wall-rectified canvas reaches this far beyond the wall's ends, top and foot."""
CANVAS_MAX_PX = 2_500_000
"""At most this many canvas pixels: a long wall is mosaicked at a coarser scale than its
nearest frame's rather than into a canvas whose timelines no worker's memory holds."""


def _centre_on_wall(meta: CaptureMeta) -> npt.NDArray[np.float64] | None:
    """Where the image centre's ray meets the wall's plane (world metres), or None where it
    runs along the wall or away from it."""
    pose = frame_camera(meta)
    normal, offset = wall_plane(meta.wall.start_m, meta.wall.end_m)
    forward = pose.rotation[2]
    denom = float(normal @ forward)
    if abs(denom) <= 1e-6:
        return None
    t = (offset - float(normal @ pose.centre)) / denom
    return pose.centre + t * forward if t > 0 else None


def _image_to_wall(meta: CaptureMeta) -> npt.NDArray[np.float64]:
    """The frame's pixels → (metres along its wall, metres up), homogeneous."""
    k = meta.camera.intrinsics()
    with np.errstate(all="ignore"):
        h = wall_to_image(k, frame_camera(meta), meta.wall.start_m, meta.wall.end_m)
        return np.asarray(np.linalg.inv(h), dtype=np.float64)


def _gsd_m(meta: CaptureMeta) -> float | None:
    """Metres of wall per pixel at the frame's centre (None where its centre's ray misses)."""
    if _centre_on_wall(meta) is None:
        return None
    k, to_wall = meta.camera.intrinsics(), _image_to_wall(meta)
    with np.errstate(all="ignore"):
        centre = np.array([k.cx, k.cy, 1.0])
        pts = [to_wall @ (centre + d) for d in ([0, 0, 0], [1, 0, 0], [0, 1, 0])]
    if not all(np.isfinite(p).all() and abs(p[2]) > 1e-12 for p in pts):
        return None
    (s0, z0), (s1, z1), (s2, z2) = ((p[0] / p[2], p[1] / p[2]) for p in pts)
    gsd = math.sqrt(abs((s1 - s0) * (z2 - z0) - (s2 - s0) * (z1 - z0)))
    return gsd if math.isfinite(gsd) and gsd > 0 else None


def wall_canvas(
    ref: CaptureMeta, metas: Sequence[CaptureMeta] = (), max_px: int = CANVAS_MAX_PX
) -> dict[str, Any] | None:
    """``frames.json``'s ``canvas`` for a pass whose reference is ``ref``
    (:func:`facadebot.mosaic.frames.read_canvas`): the reference's pixels → the wall's metric
    pixels, u = (s + margin) / m, v = (height + margin − z) / m for s metres along the wall and
    z metres up, at m = the median of the frames' (``metas``, the reference's alone without)
    scales at their centres, or coarser to stay within ``max_px``; the wall with its margin
    as the bounds. None where the geometry is unknown or the reference's centre does not
    look at the wall."""
    if ref.geometry != "measured" or (ref_gsd := _gsd_m(ref)) is None:
        return None
    found = [g for m in metas if m.geometry == "measured" and (g := _gsd_m(m)) is not None]
    gsd = float(np.median(found)) if found else ref_gsd
    to_wall = _image_to_wall(ref)
    length = float(np.linalg.norm(np.subtract(ref.wall.end_m, ref.wall.start_m)))
    height = float(ref.wall.height_m)
    w_m, h_m = length + 2 * CANVAS_MARGIN_M, height + 2 * CANVAS_MARGIN_M
    m = max(gsd, math.sqrt(w_m * h_m / max_px))
    scale = np.array(
        [
            [1.0 / m, 0.0, CANVAS_MARGIN_M / m],
            [0.0, -1.0 / m, (height + CANVAS_MARGIN_M) / m],
            [0.0, 0.0, 1.0],
        ]
    )
    h = scale @ to_wall
    return {
        "from_reference": np.round(h / h[2, 2], 12).tolist(),
        "bounds_px": [0.0, 0.0, round(w_m / m, 3), round(h_m / m, 3)],
        "m_per_px": m,
        "wall_m": {"length": round(length, 3), "height": round(height, 3)},
    }


def along_wall_m(meta: CaptureMeta) -> float:
    """Where on its wall the frame looks: the image centre's ray met with the wall's plane,
    as metres along the wall from its start (the span's middle where the ray misses it)."""
    hit = _centre_on_wall(meta)
    if hit is None:
        return float(sum(meta.span_m) / 2.0)
    a = np.array([*meta.wall.start_m, 0.0])
    d = np.array([*meta.wall.end_m, 0.0]) - a
    return float((hit - a) @ (d / np.linalg.norm(d)))


def frames_json(
    metas: Sequence[CaptureMeta], names: Sequence[str], *, robot: str, wall: int, pass_seq: int
) -> dict[str, Any]:
    """The ``frames.json`` of a pass (read by :func:`facadebot.mosaic.frames.read_frames`):
    frames in the order they look along the wall (:func:`along_wall_m`; a pass gathers
    frames from several guards, and registration pairs each frame with the one before it),
    the middle one the reference, each with its predicted ``to_reference`` where known and
    its capture metadata, and the prediction's covariance ``to_reference_cov_px2`` (px², in
    the frame's pixels: :func:`predicted_covariance_px2`)."""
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
            cov = predicted_covariance_px2(meta)
            if cov is not None:
                entry["to_reference_cov_px2"] = np.round(cov, 6).tolist()
        entry["capture"] = meta.model_dump(mode="json", by_alias=True)
        entries.append(entry)
    doc: dict[str, Any] = {
        "robot": robot,
        "wall": wall,
        "pass": pass_seq,
        "reference": reference,
        "prediction": "pose + PTZ + intrinsics, wall plane (facadebot.camera_geometry)",
        "frames": entries,
    }
    canvas = wall_canvas(metas[reference], metas) if metas else None
    if canvas is not None:
        doc["canvas"] = canvas  # the mosaic on the wall, not in the reference's perspective
    return doc
