"""The renderer against camera_geometry: walls land where the camera model projects them,
textured as the wall homography maps them; depth order, parallax, determinism."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from facadebot.camera_geometry import Intrinsics, camera_pose, project, wall_to_image
from facadebot.sim.render import CameraEffects, Renderer
from facadebot.sim.scenarios import OccluderSpec
from facadebot.sim.scene import Billboard, pyramid
from facadebot.sim.sprites import tree_sprite

from .sim_worlds import box_scene, campus_scene

K = Intrinsics.from_fov(60.0, 46.8, 640, 480)


def south_wall_view(tmp_path: Path, *, distance_m: float = 22.0, tilt_deg: float = 8.0):
    """The box's south wall (y = 0, x 0 → 20 m) seen whole from the south."""
    scene = box_scene(tmp_path)
    wall = next(w for w in scene.walls.walls if w.normal[1] < -0.9)
    pose = camera_pose(
        10.5, -distance_m, math.pi / 2, 0.03, math.radians(tilt_deg), mount_height_m=0.5
    )
    return scene, wall, pose


def test_a_wall_is_drawn_exactly_where_camera_geometry_projects_its_corners(tmp_path: Path) -> None:
    scene, wall, pose = south_wall_view(tmp_path)
    out = Renderer(scene).render(pose, K)
    corners = [
        wall.point_at(0, 0),
        wall.point_at(wall.length_m, 0),
        wall.point_at(wall.length_m, wall.height_m),
        wall.point_at(0, wall.height_m),
    ]
    uv, z = project(K, pose, corners)
    assert (z > 0).all()
    assert (uv >= 0).all()
    assert (uv[:, 0] < K.width).all()
    assert (uv[:, 1] < K.height).all()
    expected = np.zeros((K.height, K.width), np.uint8)
    cv2.fillConvexPoly(expected, np.round(uv * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    drawn = out.ids == scene.truth[wall.id].surface
    iou = (drawn & (expected > 0)).sum() / (drawn | (expected > 0)).sum()
    assert iou > 0.995
    # Where they disagree it is at the outline: no pixel more than 1 px from it.
    edge = cv2.dilate(cv2.Canny(expected * 255, 50, 150), np.ones((3, 3), np.uint8))
    assert not (drawn ^ (expected > 0))[edge == 0].any()


def test_the_wall_texture_is_mapped_as_the_wall_homography_says(tmp_path: Path) -> None:
    scene, wall, pose = south_wall_view(tmp_path, distance_m=14.0)
    out = Renderer(scene).render(pose, K)
    truth = scene.truth[wall.id]
    # Independent reference: texel (c, r) is the wall point s = (c+½)m, z = H − (r+½)m.
    m, height = truth.m_per_px, wall.height_m
    texel_to_wall = np.array([[m, 0, 0.5 * m], [0, -m, height - 0.5 * m], [0, 0, 1]])
    h = wall_to_image(K, pose, wall.start, wall.end) @ texel_to_wall
    reference = cv2.warpPerspective(truth.image, h, (K.width, K.height), flags=cv2.INTER_AREA)
    inside = cv2.erode((out.ids == truth.surface).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert inside.sum() > 50_000
    diff = np.abs(out.image.astype(float) - reference.astype(float)).mean(axis=2)[inside]
    assert np.median(diff) < 4.0
    # A bright spot painted on the texture lands at project() of its wall point.
    s_m, z_m = 7.3, 4.1
    marked = truth.image.copy()
    c, r = int(s_m / m), int((height - z_m) / m)
    marked[r - 3 : r + 4, c - 3 : c + 4] = (255, 0, 255)
    index = next(i for i, surf in enumerate(scene.surfaces) if surf.ident == truth.surface)
    scene.surfaces[index] = dataclasses.replace(scene.surfaces[index], levels=pyramid(marked))
    spot = Renderer(scene).render(pose, K).image
    ys, xs = np.nonzero((spot[..., 1] < 60) & (spot[..., 0] > 200) & (spot[..., 2] > 200))
    centre = wall.point_at((c + 0.5) * m, height - (r + 0.5) * m)
    uv, _ = project(K, pose, [centre])
    assert len(xs) > 0
    assert math.hypot(xs.mean() - uv[0, 0], ys.mean() - uv[0, 1]) < 0.75


def test_walls_occlude_by_depth_and_a_tree_in_front_moves_with_its_own_parallax(
    tmp_path: Path,
) -> None:
    scene, wall, _ = south_wall_view(tmp_path)
    tree = tree_sprite(np.random.default_rng(1), 6.0)
    front = OccluderSpec("near_tree", 10.0, -8.0, 6.0, 0.0, wall.id, 8.0, 1)
    behind = OccluderSpec("far_tree", 10.0, 18.0, 6.0, 0.0, wall.id, 6.0, 2)
    for ident, spec in ((900, front), (901, behind)):
        scene.billboards.append(
            Billboard(spec, (pyramid(tree.image),), 6.0, 6.0, tree.m_per_px, ident)
        )
    r = Renderer(scene)
    a = r.render(camera_pose(8.0, -22.0, math.pi / 2, 0.0, 0.0, mount_height_m=0.5), K)
    b = r.render(camera_pose(10.0, -22.0, math.pi / 2, 0.0, 0.0, mount_height_m=0.5), K)
    assert (a.ids == 900).sum() > 5000
    assert not (a.ids == 901).any()  # behind the building: hidden

    # 2 m to the east, the tree (14 m away) shifts left by fx·2/14 px, the wall (22 m) by fx·2/22.
    def centre_x(ids: np.ndarray, ident: int) -> float:
        return float(np.nonzero(ids == ident)[1].mean())

    tree_shift = centre_x(a.ids, 900) - centre_x(b.ids, 900)
    assert tree_shift == pytest.approx(K.fx * 2 / 14, rel=0.06)
    uv_a, _ = project(
        K,
        camera_pose(8.0, -22.0, math.pi / 2, 0.0, 0.0, mount_height_m=0.5),
        [wall.point_at(10, 3)],
    )
    uv_b, _ = project(
        K,
        camera_pose(10.0, -22.0, math.pi / 2, 0.0, 0.0, mount_height_m=0.5),
        [wall.point_at(10, 3)],
    )
    assert uv_a[0, 0] - uv_b[0, 0] == pytest.approx(K.fx * 2 / 22, rel=1e-6)
    assert tree_shift > 1.4 * (uv_a[0, 0] - uv_b[0, 0])


def test_rendering_and_camera_effects_are_deterministic_for_a_seed() -> None:
    scene = campus_scene("person", seed=2)
    pose = camera_pose(0.0, 50.0, -math.pi / 2, 0.2, 0.2, mount_height_m=0.5)
    r = Renderer(scene)
    raw = [r.render(pose, K, t).image for t in (0.0, 0.0, 3.0)]
    assert np.array_equal(raw[0], raw[1])
    frames = [CameraEffects(seed=4).apply(raw[0], 0.0) for _ in range(2)]
    assert np.array_equal(frames[0], frames[1])
    other = CameraEffects(seed=5).apply(raw[0], 0.0)
    noise = frames[0].astype(float) - other.astype(float)
    assert 1.5 < noise.std() < 4.5  # two σ = 2 noise fields apart: σ √2 ≈ 2.8


def test_auto_exposure_follows_a_darker_scene_with_its_lag() -> None:
    fx = CameraEffects(seed=0, noise_sigma=0.0, illumination_sigma=0.0, auto_exposure_s=0.5)
    bright = np.full((48, 64, 3), 118, np.uint8)
    dark = np.full((48, 64, 3), 59, np.uint8)
    assert fx.exposure(bright, 0.0) == pytest.approx(1.0, rel=1e-3)
    first = fx.exposure(dark, 0.1)  # 0.1 s later: the gain has moved a little toward 2
    assert 1.0 < first < 1.4
    later = fx.exposure(dark, 3.0)
    assert later == pytest.approx(2.0, rel=0.02)


def test_any_size_renders(tmp_path: Path) -> None:
    scene, _, pose = south_wall_view(tmp_path)
    small = Intrinsics.from_fov(60.0, 46.8, 64, 48)
    out = Renderer(scene).render(pose, small)
    assert out.image.shape == (48, 64, 3)
    wall_ids = {t.surface for t in scene.truth.values()}
    assert np.isin(out.ids, list(wall_ids)).mean() > 0.3


def test_zoom_narrows_the_field_of_view_the_view_is_rendered_with(tmp_path: Path) -> None:
    from facadebot.sim.devices import zoom_magnification, zoomed

    assert zoom_magnification(0, 20.0, 0x4000) == 1.0
    assert zoom_magnification(0x4000, 20.0, 0x4000) == pytest.approx(20.0)
    assert zoom_magnification(0x2000, 16.0, 0x4000) == pytest.approx(4.0)
    assert zoom_magnification(0xFFFF, 20.0, 0x4000) == pytest.approx(20.0)  # clamped
    scene, _, pose = south_wall_view(tmp_path, distance_m=14.0)
    r = Renderer(scene)
    wide = r.render(pose, K).image
    tele = r.render(pose, zoomed(K, 2.0)).image
    assert zoomed(K, 2.0).fx == pytest.approx(2 * K.fx)
    # At 2× the view is the middle half of the wide one, twice as large.
    crop = wide[120:360, 160:480]
    up = cv2.resize(crop, (640, 480), interpolation=cv2.INTER_LINEAR)
    small = cv2.resize(tele, (320, 240), interpolation=cv2.INTER_AREA)
    assert np.abs(small.astype(float) - crop.astype(float)).mean() < 3.0
    assert np.abs(up.astype(float) - tele.astype(float)).mean() < 12.0
