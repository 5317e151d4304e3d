"""The capture camera's geometry: a pinhole on a pan-tilt head on the truck, in the local ENU frame.

One module for everything that turns a pose and PTZ angles into pixels — the daemon aiming the
camera at a wall span, the simulator rendering what the camera sees, the worker predicting each
frame's homography to its wall's reference frame — so the three cannot disagree. Pure: numpy only.

Frames and conventions (README, "Data flow rules"):

- World: local ENU metres, x east, y north, z up; the vehicle at (x, y) with yaw ψ (0 east,
  counter-clockwise), its camera's optical centre ``mount_height_m`` above the ground and
  ``mount_forward_m`` ahead of the vehicle's reference point (on the pan and tilt axes).
- PTZ: pan positive to the left (counter-clockwise seen from above, as the ENU yaw and as the
  VISCA driver counts), tilt positive up. The camera looks along azimuth ψ + pan, elevation tilt.
- Camera: OpenCV's — x right, y down, z forward; ``p_cam = R (P − C)``; pixel
  ``u = fx·x/z + cx``, ``v = fy·y/z + cy`` (pixel centres at integers).
- Walls: a facade wall from ``start`` to ``end`` at ground level, standing up to its height; a
  point on it is (s, z): ``s`` metres along it from ``start``, ``z`` metres above the ground.

Plane-induced homography between two views A and B of the plane n·X = c (world):
``H_ab = K_b (R_b R_aᵀ + t n_aᵀ / d_a) K_a⁻¹`` with ``n_a = R_a n``, ``d_a = c − n·C_a`` and
``t = R_b (C_a − C_b)``: a point X_a (camera A) on the plane has n_aᵀX_a = d_a, and
X_b = R_b (R_aᵀ X_a + C_a − C_b) = (R_b R_aᵀ + t n_aᵀ/d_a) X_a.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of the capture camera at its scanning zoom (no distortion)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def from_fov(cls, fov_h_deg: float, fov_v_deg: float, width: int, height: int) -> Intrinsics:
        """Focal lengths from the full horizontal and vertical fields of view; the principal
        point at the image centre. Square pixels when the two agree with the image's aspect."""
        fx = (width / 2.0) / math.tan(math.radians(fov_h_deg) / 2.0)
        fy = (height / 2.0) / math.tan(math.radians(fov_v_deg) / 2.0)
        return cls(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, width, height)

    @property
    def matrix(self) -> FloatArray:
        """K (3 × 3)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict[str, float | int]:
        return {
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "width": self.width,
            "height": self.height,
        }


@dataclass(frozen=True)
class CameraPose:
    """Where the camera is and where it looks: centre C (world, m) and rotation R (world → camera)."""

    centre: FloatArray
    rotation: FloatArray

    def to_camera(self, points: npt.ArrayLike) -> FloatArray:
        """(N, 3) world points → (N, 3) camera coordinates."""
        p = np.asarray(points, dtype=float).reshape(-1, 3)
        return np.asarray((p - self.centre) @ self.rotation.T, dtype=float)


def look_rotation(azimuth_rad: float, elevation_rad: float) -> FloatArray:
    """R (world → camera) of a camera looking along ENU azimuth and elevation, horizon level."""
    ca, sa = math.cos(azimuth_rad), math.sin(azimuth_rad)
    ce, se = math.cos(elevation_rad), math.sin(elevation_rad)
    forward = np.array([ce * ca, ce * sa, se])
    right = np.array([sa, -ca, 0.0])
    down = np.cross(forward, right)
    return np.stack([right, down, forward])


def camera_pose(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    pan_rad: float,
    tilt_rad: float,
    *,
    mount_height_m: float,
    mount_forward_m: float = 0.0,
) -> CameraPose:
    """The camera of a vehicle at (x, y, yaw) with its head at (pan, tilt)."""
    centre = np.array(
        [
            x_m + mount_forward_m * math.cos(yaw_rad),
            y_m + mount_forward_m * math.sin(yaw_rad),
            mount_height_m,
        ]
    )
    return CameraPose(centre, look_rotation(yaw_rad + pan_rad, tilt_rad))


def project(
    k: Intrinsics, pose: CameraPose, points: npt.ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """(N, 2) pixels of world points and their (N,) depth (≤ 0: behind the camera)."""
    cam = pose.to_camera(points)
    z = cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k.fx * cam[:, 0] / z + k.cx
        v = k.fy * cam[:, 1] / z + k.cy
    return np.stack([u, v], axis=1), z


def aim_at(
    x_m: float,
    y_m: float,
    yaw_rad: float,
    target: npt.ArrayLike,
    *,
    mount_height_m: float,
    mount_forward_m: float = 0.0,
) -> tuple[float, float]:
    """(pan, tilt) in radians that put the world point ``target`` at the image centre; pan
    wrapped to (−π, π]."""
    centre = camera_pose(
        x_m, y_m, yaw_rad, 0.0, 0.0, mount_height_m=mount_height_m, mount_forward_m=mount_forward_m
    ).centre
    d = np.asarray(target, dtype=float) - centre
    pan = math.atan2(d[1], d[0]) - yaw_rad
    pan = math.atan2(math.sin(pan), math.cos(pan))
    tilt = math.atan2(d[2], math.hypot(d[0], d[1]))
    return pan, tilt


def wall_to_image(
    k: Intrinsics, pose: CameraPose, start: npt.ArrayLike, end: npt.ArrayLike
) -> FloatArray:
    """H (3 × 3) from wall coordinates (s, z, 1) in metres to the camera's pixels."""
    a = np.array([*np.asarray(start, dtype=float)[:2], 0.0])
    b = np.array([*np.asarray(end, dtype=float)[:2], 0.0])
    direction = (b - a) / np.linalg.norm(b - a)
    basis = np.stack([direction, np.array([0.0, 0.0, 1.0]), a - pose.centre], axis=1)
    return np.asarray(k.matrix @ pose.rotation @ basis, dtype=float)


def plane_homography(
    k_a: Intrinsics,
    pose_a: CameraPose,
    k_b: Intrinsics,
    pose_b: CameraPose,
    normal: npt.ArrayLike,
    offset_m: float,
) -> FloatArray:
    """H (3 × 3, H[2, 2] = 1) mapping camera A's pixels to camera B's for the world plane
    n·X = offset (see the module docstring)."""
    n = np.asarray(normal, dtype=float)
    n_a = pose_a.rotation @ n
    d_a = offset_m - float(n @ pose_a.centre)
    t = pose_b.rotation @ (pose_a.centre - pose_b.centre)
    inner = pose_b.rotation @ pose_a.rotation.T + np.outer(t, n_a) / d_a
    h = k_b.matrix @ inner @ np.linalg.inv(k_a.matrix)
    return np.asarray(h / h[2, 2], dtype=float)


def wall_plane(start: npt.ArrayLike, end: npt.ArrayLike) -> tuple[FloatArray, float]:
    """(n, c) of the vertical plane through a wall: n·X = c, n the wall's right-hand normal
    (outward for a counter-clockwise footprint)."""
    a = np.asarray(start, dtype=float)[:2]
    b = np.asarray(end, dtype=float)[:2]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([d[1], -d[0], 0.0])
    return n, float(n[:2] @ a)
