"""The camera model: projection, aiming and the homographies agree with each other."""

from __future__ import annotations

import math

import numpy as np
import pytest

from facadebot.camera_geometry import (
    Intrinsics,
    aim_at,
    camera_pose,
    plane_homography,
    project,
    wall_plane,
    wall_to_image,
)

K = Intrinsics.from_fov(60.0, 46.8, 640, 480)
WALL = (np.array([10.0, -20.0]), np.array([10.0, 20.0]))
"""The plane x = 10 m, northward: its right-hand normal is +x (a footprint west of it, on its left)."""


def apply(h: np.ndarray, uv: np.ndarray) -> np.ndarray:
    p = np.c_[uv, np.ones(len(uv))] @ h.T
    return np.asarray(p[:, :2] / p[:, 2:], dtype=float)


def test_a_camera_looking_east_sees_a_point_ahead_at_the_centre_and_left_is_left() -> None:
    pose = camera_pose(0.0, 0.0, 0.0, 0.0, 0.0, mount_height_m=1.0)
    uv, z = project(K, pose, [[10.0, 0.0, 1.0], [10.0, 1.0, 1.0], [10.0, 0.0, 2.0]])
    assert z[0] == pytest.approx(10.0)
    np.testing.assert_allclose(uv[0], [K.cx, K.cy], atol=1e-9)
    assert uv[1, 0] < K.cx  # north of the axis (to the left when facing east) → image left
    assert uv[2, 1] < K.cy  # higher → image up
    assert K.fx == pytest.approx(320.0 / math.tan(math.radians(30.0)))


def test_aim_at_puts_the_target_at_the_image_centre_whatever_the_vehicle_yaw() -> None:
    target = np.array([3.0, 12.0, 7.5])
    for yaw in (-2.5, 0.0, 0.7, 3.1):
        pan, tilt = aim_at(1.0, 2.0, yaw, target, mount_height_m=0.6, mount_forward_m=0.2)
        assert -math.pi < pan <= math.pi
        pose = camera_pose(1.0, 2.0, yaw, pan, tilt, mount_height_m=0.6, mount_forward_m=0.2)
        uv, z = project(K, pose, [target])
        assert z[0] > 0
        np.testing.assert_allclose(uv[0], [K.cx, K.cy], atol=1e-6)


def test_wall_to_image_maps_wall_points_where_projection_puts_them() -> None:
    pose = camera_pose(0.0, 0.0, 0.1, 0.05, 0.3, mount_height_m=0.5)
    h = wall_to_image(K, pose, *WALL)
    s_z = np.array([[5.0, 2.0], [20.0, 0.0], [33.0, 9.0]])
    world = np.c_[np.full(3, 10.0), -20.0 + s_z[:, 0], s_z[:, 1]]
    uv, _ = project(K, pose, world)
    np.testing.assert_allclose(apply(h, s_z), uv, atol=1e-9)


def test_the_plane_homography_carries_a_wall_point_from_one_view_to_another() -> None:
    a = camera_pose(0.0, 0.0, 0.0, 0.1, 0.25, mount_height_m=0.5)
    b = camera_pose(0.0, 6.0, 0.3, -0.4, 0.2, mount_height_m=0.5, mount_forward_m=0.1)
    n, c = wall_plane(*WALL)
    np.testing.assert_allclose(n, [1.0, 0.0, 0.0])
    assert c == pytest.approx(10.0)
    h = plane_homography(K, a, K, b, n, c)
    world = np.array([[10.0, 1.0, 3.0], [10.0, 4.0, 0.5], [10.0, -2.0, 6.0]])
    uv_a, _ = project(K, a, world)
    uv_b, _ = project(K, b, world)
    np.testing.assert_allclose(apply(h, uv_a), uv_b, atol=1e-6)
    # Off the plane the homography is wrong: parallax.
    off_a, _ = project(K, a, [[14.0, 1.0, 3.0]])
    off_b, _ = project(K, b, [[14.0, 1.0, 3.0]])
    assert np.linalg.norm(apply(h, off_a) - off_b) > 5.0
