"""Occluders in front of the wall found by their parallax (facadebot.mosaic.parallax)."""

from __future__ import annotations

import math

import numpy as np

from facadebot.mosaic.canvas import Canvas, Rectification
from facadebot.mosaic.parallax import (
    WallGeometry,
    _wall_frame,
    expected_flow,
    occluded_in_every_view,
)

M = 0.02  # metres per canvas pixel
W, H = 600, 400


def _scene() -> tuple[Canvas, Rectification, WallGeometry]:
    """A 10 m × 6 m wall from (0, 0) to (10, 0) with a 1 m margin on the canvas, seen from
    two cameras 8 m in front of it, 1.2 m apart."""
    canvas = Canvas(np.eye(3), W, H, M)
    rect = Rectification(np.eye(3), (0.0, 0.0, float(W), float(H)), M)
    length, height = W * M - 2.0, H * M - 2.0
    cameras = [(length / 2 - 0.6, 8.0, 1.5), (length / 2 + 0.6, 8.0, 1.5)]
    return canvas, rect, WallGeometry((0.0, 0.0), (length, 0.0), height, cameras)


def _flow_at(canvas: Canvas, rect: Rectification, geo: WallGeometry, u: float, v: float, e: float):
    wall = _wall_frame(geo, canvas, rect)
    assert wall is not None
    here, there = (np.asarray(c, float) for c in geo.cameras)
    du, dv = expected_flow(wall, here, there, np.array([u]), np.array([v]), in_front_m=e)
    return float(du[0]), float(dv[0])


def test_a_point_in_front_moves_against_the_cameras_one_behind_with_them() -> None:
    canvas, rect, geo = _scene()
    # The second camera is 1.2 m further along the wall: in front moves back along it, behind
    # moves with it (less than the cameras), on the wall does not move.
    front = _flow_at(canvas, rect, geo, 300.0, 200.0, 2.0)
    behind = _flow_at(canvas, rect, geo, 300.0, 200.0, -2.0)
    on_wall = _flow_at(canvas, rect, geo, 300.0, 200.0, 0.0)
    assert abs(front[0] + 1.2 * 2.0 / 6.0 / M) < 0.5  # 1.2 m × 2 / (8 − 2) = 0.4 m = 20 px
    assert abs(front[1]) < 0.5
    assert 0 < behind[0] < 1.2 / M
    assert abs(on_wall[0]) < 1e-9
    assert abs(on_wall[1]) < 1e-9


def test_an_occluder_in_front_of_the_wall_in_every_view_is_found_and_one_behind_it_is_not() -> None:
    """Two views of a textured wall (registered: the wall is where it is in both), a
    textured patch where a thing 2 m in front of the wall would move between the cameras,
    and another where a thing 2 m behind it would (a set-back roof). The part of the first
    that hides the wall in both views is found; the second, and the bare wall, are not."""
    canvas, rect, geo = _scene()
    rng = np.random.default_rng(3)
    wall = rng.integers(60, 200, (H, W), np.uint8)
    wall = np.repeat(wall[..., None], 3, axis=2)
    import cv2

    wall = cv2.GaussianBlur(wall, (0, 0), 1.2)
    views = [wall.copy(), wall.copy()]
    truth = np.zeros((H, W), bool)
    patches = []
    for (u, v), e in (((180, 150), 2.0), ((440, 250), -2.0)):
        du, dv = _flow_at(canvas, rect, geo, u, v, e)
        patch = cv2.GaussianBlur(rng.integers(0, 255, (140, 160, 3), np.uint8), (0, 0), 1.0)
        patches.append((u, v, round(du), round(dv), e))
        for k, (su, sv) in enumerate(((0, 0), (round(du), round(dv)))):
            y0, x0 = v - 70 + sv, u - 80 + su
            views[k][y0 : y0 + 140, x0 : x0 + 160] = patch
        if e > 0:
            a = np.zeros((H, W), bool)
            a[v - 70 : v + 70, u - 80 : u + 80] = True
            b = np.roll(a, (round(dv), round(du)), axis=(0, 1))
            truth = a & b
    found = occluded_in_every_view(views, [np.eye(3)] * 2, canvas, rect, geo, baseline_m=1.0)
    assert found.views_paired == 2
    assert truth.sum() > 1000
    assert found.mask[truth].mean() > 0.8, found.mask[truth].mean()
    u, v, du, dv, _e = patches[1]
    behind = np.zeros((H, W), bool)
    behind[v - 70 : v + 70 + abs(dv), u - 80 : u + 80 + abs(du)] = True
    assert found.mask[behind].mean() < 0.02
    elsewhere = ~cv2.dilate(truth.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    assert found.mask[elsewhere].mean() < 0.01


def test_an_occluder_moving_further_than_dense_flow_follows_is_found_by_the_sweep() -> None:
    """The same wall seen from 3 m apart: a thing 2 m in front moves 50 px between the views,
    further than DIS follows (it finds nothing there); the plane sweep along the motion the
    geometry allows finds most of what it hides in both views, and little else."""
    import cv2

    canvas, rect, geo = _scene()
    length = geo.end[0]
    geo = WallGeometry(
        geo.start,
        geo.end,
        geo.height_m,
        [(length / 2 - 1.5, 8.0, 1.5), (length / 2 + 1.5, 8.0, 1.5)],
    )
    rng = np.random.default_rng(3)
    wall = cv2.GaussianBlur(rng.integers(60, 200, (H, W), np.uint8), (0, 0), 1.2)
    views = [wall.copy(), wall.copy()]
    u, v = 300, 200
    du, dv = _flow_at(canvas, rect, geo, u, v, 2.0)
    assert abs(du + 50.0) < 0.5
    thing = cv2.GaussianBlur(rng.integers(0, 255, (140, 160), np.uint8), (0, 0), 1.0)
    for k, (su, sv) in enumerate(((0, 0), (round(du), round(dv)))):
        views[k][v - 70 + sv : v + 70 + sv, u - 80 + su : u + 80 + su] = thing
    a = np.zeros((H, W), bool)
    a[v - 70 : v + 70, u - 80 : u + 80] = True
    truth = a & np.roll(a, (round(dv), round(du)), axis=(0, 1))
    elsewhere = ~cv2.dilate(truth.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)

    def found(**sweep: float) -> np.ndarray:
        return occluded_in_every_view(views, [np.eye(3)] * 2, canvas, rect, geo, 1.0, **sweep).mask

    flow_only = found(sweep_from_px=math.inf)
    assert flow_only[truth].mean() < 0.1, flow_only[truth].mean()
    swept = found()
    assert swept[truth].mean() > 0.6, swept[truth].mean()
    assert swept[elsewhere].mean() < 0.01, swept[elsewhere].mean()


def test_a_tree_by_the_facade_seen_from_4_m_apart_is_found_by_the_sweep_and_not_the_flow() -> None:
    """The simulator's facade and tree (a crown of fine, low-contrast leaves: it matches only
    within a fraction of a pixel, and its mismatch with the wall is small), 2 m in front,
    views 8 m out and 4 m apart (67 px of motion): dense flow finds none of what it hides in
    both views; the sweep finds most of it and flags nothing of the bare wall."""
    import cv2

    from .parallax_scene import tree_in_front

    views, canvas, rect, geo, both, either = tree_in_front(4.0, seed=2)
    away = ~cv2.dilate(either.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    flow_only = occluded_in_every_view(
        views, [np.eye(3)] * 2, canvas, rect, geo, 0.5, sweep_from_px=math.inf
    ).mask
    swept = occluded_in_every_view(views, [np.eye(3)] * 2, canvas, rect, geo, 0.5).mask
    assert both.sum() > 5000
    assert flow_only[both].mean() < 0.1, flow_only[both].mean()
    assert swept[both].mean() > 0.5, swept[both].mean()
    assert swept[away].mean() < 0.002, swept[away].mean()


def test_a_view_is_every_frame_taken_from_its_place_not_only_the_first() -> None:
    """A burst that panned: the first camera's two frames each see half of the wall, and the
    occluder stands in front of the second half. Judged by the first frame alone, that view
    would not see the occluder's part of the wall, and nothing would be found there."""
    import cv2

    canvas, rect, geo = _scene()
    rng = np.random.default_rng(5)
    wall = cv2.GaussianBlur(rng.integers(60, 200, (H, W), np.uint8), (0, 0), 1.2)
    views = [wall.copy(), wall.copy()]
    u, v = 440, 200
    du, dv = _flow_at(canvas, rect, geo, u, v, 2.0)
    thing = cv2.GaussianBlur(rng.integers(0, 255, (140, 120), np.uint8), (0, 0), 1.0)
    for k, (su, sv) in enumerate(((0, 0), (round(du), round(dv)))):
        views[k][v - 70 + sv : v + 70 + sv, u - 60 + su : u + 60 + su] = thing
    half = W // 2
    left, right = views[0][:, :half].copy(), views[0][:, half:].copy()
    shift = np.array([[1.0, 0.0, half], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    frames = [left, right, views[1]]
    to_canvas = [np.eye(3), shift, np.eye(3)]
    cams = [geo.cameras[0], geo.cameras[0], geo.cameras[1]]
    geometry = WallGeometry(geo.start, geo.end, geo.height_m, cams)
    found = occluded_in_every_view(frames, to_canvas, canvas, rect, geometry, baseline_m=1.0)
    a = np.zeros((H, W), bool)
    a[v - 70 : v + 70, u - 60 : u + 60] = True
    truth = a & np.roll(a, (round(dv), round(du)), axis=(0, 1))
    assert found.views_paired == 2
    assert found.mask[truth].mean() > 0.8, found.mask[truth].mean()
    elsewhere = ~cv2.dilate(truth.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
    assert found.mask[elsewhere].mean() < 0.01


def test_without_the_geometry_nothing_is_flagged() -> None:
    canvas, rect, geo = _scene()
    views = [np.zeros((H, W, 3), np.uint8)] * 2
    assert not occluded_in_every_view(views, [np.eye(3)] * 2, canvas, None, geo, 1.0).mask.any()
    assert not occluded_in_every_view(views, [np.eye(3)] * 2, canvas, rect, None, 1.0).mask.any()
    near = WallGeometry(geo.start, geo.end, geo.height_m, [geo.cameras[0], geo.cameras[0]])
    assert occluded_in_every_view(views, [np.eye(3)] * 2, canvas, rect, near, 1.0).views_paired == 0


def test_the_mosaic_rebuilds_what_stands_in_front_of_the_wall_in_every_view() -> None:
    """build_mosaic on four frames of a periodic wall (two views 1.2 m apart, two frames
    each), a textured thing 2 m in front of it in every frame: without the geometry the
    median keeps it (every frame shows it there); with it, the part hidden in both views is
    flagged, rebuilt from the wall's repeats and kept by the rebuild check — far closer to
    the wall than the median."""
    import cv2

    from facadebot.config import MosaicSection
    from facadebot.mosaic.pipeline import build_mosaic
    from facadebot.mosaic.provenance import SYNTHESISED

    canvas, rect, geo = _scene()
    rng = np.random.default_rng(4)
    tile = cv2.GaussianBlur(rng.integers(40, 220, (50, 60, 3), np.uint8), (0, 0), 1.5)
    wall = np.tile(tile, (H // 50 + 1, W // 60 + 1, 1))[:H, :W].copy()
    u, v = 250, 200
    du, dv = _flow_at(canvas, rect, geo, u, v, 2.0)
    thing = cv2.GaussianBlur(rng.integers(0, 255, (140, 160, 3), np.uint8), (0, 0), 1.0)
    frames = []
    for su, sv in ((0, 0), (0, 0), (round(du), round(dv)), (round(du), round(dv))):
        f = wall.copy()
        f[v - 70 + sv : v + 70 + sv, u - 80 + su : u + 80 + su] = thing
        frames.append(f)
    cams = [geo.cameras[0], geo.cameras[0], geo.cameras[1], geo.cameras[1]]
    geometry = WallGeometry(geo.start, geo.end, geo.height_m, cams)
    both = np.zeros((H, W), bool)
    both[v - 70 : v + 70, u - 80 + round(du) : u + 80] = True
    core = cv2.erode(both.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)

    def error(image: np.ndarray) -> float:
        return float(np.abs(image[core].astype(float) - wall[core]).mean())

    # The wall is one tile repeated to the pixel: the images alone cannot say which repeat
    # the second view sees (the repeat check would leave it out). Checked off: what is
    # tested here is what stands in front, not how views are placed.
    cfg = MosaicSection(repeat_check=False)
    plain = build_mosaic(frames, cfg, reference=0, rectification=rect)
    assert plain.in_front is None
    assert np.isin(plain.provenance[core], SYNTHESISED).mean() < 0.1  # the thing, kept
    found = build_mosaic(frames, cfg, reference=0, rectification=rect, geometry=geometry)
    assert found.in_front is not None
    assert found.in_front.mask[core].mean() > 0.9
    assert np.isin(found.provenance[core], SYNTHESISED).mean() > 0.9
    assert any(r.rebuilt and r.in_front > 0.5 for r in found.regions)
    assert error(found.mosaic) < 0.3 * error(plain.mosaic)
