"""The capture metadata of a replayed folder of frames (``facadebot capture replay``).

A folder to replay is a list of image files, optionally described by a ``frames.json``. The
geometry of each frame comes from the first of these that the document has:

1. ``capture`` per entry — a full :class:`CaptureMeta`, as the worker writes into a pass's
   ``frames.json``: re-sent as it was (under the replaying robot's id, wall and new seqs);
2. a rendered sequence's description (``facadebot sim sequence``: top-level ``spec`` and
   ``intrinsics``, per entry ``pose`` with ``x_m`` and ``pan_deg``): the simulator's camera
   slides along x at distance ``wall_depth_m`` from the wall. Here the wall runs east along
   y = wall_depth_m, the vehicle drives east (yaw 0) at y = 0 and the head looks north, pan
   90° − the renderer's pan (which turns to the right); so the worker's predicted
   homographies are the renderer's true ones;
3. nothing: ``geometry = "unknown"`` with placeholder pose, head and wall (``[camera]``'s field
   of view for the intrinsics), so the worker mosaics the frames by registration alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from facadebot.config.schema import CameraSection

from .wire import image_encoding

SIM_POSE_SIGMA_M = 0.05
"""The covariance a rendered sequence's exact poses are given (1-σ, metres; yaw 0.01 rad)."""


def image_size(image: bytes) -> tuple[int, int]:
    """(width, height) of an encoded image; ValueError if it does not decode."""
    decoded = cv2.imdecode(np.frombuffer(image, np.uint8), cv2.IMREAD_UNCHANGED)
    if decoded is None:
        raise ValueError("not a decodable image")
    return int(decoded.shape[1]), int(decoded.shape[0])


def _is_sim(doc: Mapping[str, Any]) -> bool:
    spec, k = doc.get("spec"), doc.get("intrinsics")
    entries = doc.get("frames", [])
    return (
        isinstance(spec, dict)
        and isinstance(k, list)
        and all(isinstance(e, dict) and isinstance(e.get("pose"), dict) for e in entries)
    )


def capture_templates(
    doc: Mapping[str, Any] | None,
    images: Sequence[bytes],
    *,
    robot_id: str,
    wall_id: int,
    camera: CameraSection,
) -> list[dict[str, Any]]:
    """One metadata document per image (in ``images``' order, which is ``doc['frames']``'
    order when there is a doc), without ``seq``, ``t_mono_ns`` and ``t_utc_s`` (the replay
    sets them). ValueError naming the frame when an image or entry is unusable."""
    entries: list[Mapping[str, Any]] = list(doc.get("frames", [])) if doc else []
    if doc is not None and len(entries) != len(images):
        raise ValueError(f"frames.json lists {len(entries)} frames for {len(images)} images")
    out: list[dict[str, Any]] = []
    sim = doc is not None and _is_sim(doc)
    if sim:
        assert doc is not None
        spec, k = doc["spec"], doc["intrinsics"]
        depth = float(spec["wall_depth_m"])
        fx, fy, cx, cy = float(k[0][0]), float(k[1][1]), float(k[0][2]), float(k[1][2])
        width, height = int(spec["width"]), int(spec["height"])
        view_m = depth * width / fx
        xs = [float(e["pose"]["x_m"]) for e in entries]
        start_x, end_x = min(xs) - view_m, max(xs) + view_m
    for index, image in enumerate(images):
        encoding = image_encoding(image)
        if encoding is None:
            raise ValueError(f"frame {index}: neither JPEG nor PNG")
        entry = entries[index] if entries else {}
        if isinstance(entry.get("capture"), dict):
            template = dict(entry["capture"])
            template["robot_id"] = robot_id
            template["wall"] = {**template.get("wall", {}), "id": wall_id}
            template["encoding"] = encoding
        elif sim:
            x = xs[index]
            template = {
                "robot_id": robot_id,
                "wall": {
                    "id": wall_id,
                    "start_m": [start_x, depth],
                    "end_m": [end_x, depth],
                    "height_m": max(1.0, depth * height / fy),
                },
                "span_m": [x - view_m / 2 - start_x, x + view_m / 2 - start_x],
                "guard_id": 0,
                "shot": index,
                "pose": _pose(x, 0.0, 0.0, SIM_POSE_SIGMA_M),
                "ptz": {
                    "pan_deg": 90.0 - float(entry["pose"]["pan_deg"]),
                    "tilt_deg": 0.0,
                    "zoom": 0,
                },
                "camera": {
                    "fx": fx,
                    "fy": fy,
                    "cx": cx,
                    "cy": cy,
                    "width": width,
                    "height": height,
                    "mount_height_m": camera.mount_height_m,
                    "mount_forward_m": 0.0,
                },
                "encoding": encoding,
            }
        else:
            try:
                width, height = image_size(image)
            except ValueError as err:
                raise ValueError(f"frame {index}: {err}") from None
            fx = (width / 2) / math.tan(math.radians(camera.fov_h_deg) / 2)
            fy = (height / 2) / math.tan(math.radians(camera.fov_v_deg) / 2)
            template = {
                "robot_id": robot_id,
                "wall": {
                    "id": wall_id,
                    "start_m": [0.0, 1.0],
                    "end_m": [1.0, 1.0],
                    "height_m": 1.0,
                },
                "span_m": [0.0, 1.0],
                "guard_id": 0,
                "shot": index,
                "pose": _pose(0.0, 0.0, 0.0, 1e3),
                "ptz": {"pan_deg": 0.0, "tilt_deg": 0.0, "zoom": 0},
                "camera": {
                    "fx": fx,
                    "fy": fy,
                    "cx": (width - 1) / 2,
                    "cy": (height - 1) / 2,
                    "width": width,
                    "height": height,
                    "mount_height_m": camera.mount_height_m,
                    "mount_forward_m": camera.mount_forward_m,
                },
                "encoding": encoding,
                "geometry": "unknown",
            }
        out.append(template)
    return out


def _pose(x_m: float, y_m: float, yaw_rad: float, sigma_m: float) -> dict[str, Any]:
    var = sigma_m**2
    yaw_var = (sigma_m / 5.0) ** 2
    return {
        "x_m": x_m,
        "y_m": y_m,
        "yaw_rad": yaw_rad,
        "covariance": [[var, 0.0, 0.0], [0.0, var, 0.0], [0.0, 0.0, yaw_var]],
        "lat_deg": 0.0,
        "lon_deg": 0.0,
    }
