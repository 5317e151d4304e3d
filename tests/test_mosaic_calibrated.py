"""The calibrated joint fit (registration step 13, :mod:`facadebot.mosaic.calibrated`): one
camera pose per frame where frames.json gives the cameras — on a wall rendered from known
cameras along it, with priors off by what a GPS and a compass are off by."""

from __future__ import annotations

import numpy as np

from facadebot.camera_geometry import CameraPose, wall_to_image
from facadebot.mosaic.calibrated import CameraPrior, pose_fit
from facadebot.mosaic.graph import Edge
from facadebot.mosaic.registration import PairResult, register

from .oblique_wall import SHAPE, K, cameras, error_px, off_by, rendered_wall, walls_of


def test_a_pair_no_camera_poses_give_is_rejected_and_the_rest_placed_by_their_poses() -> None:
    """Exact pairs between neighbours and second neighbours, one of them warped by a shear no
    pair of camera poses gives (what features on a tree in front produce); the priors 2° and
    0.3 m off: that pair is rejected, every frame placed within 1 px of the truth (the priors, held
    by their σ, pull a little)."""
    poses = cameras()
    true = walls_of(poses)
    priors = [
        CameraPrior(K.matrix, w)
        for w in walls_of([off_by(p, t, yaw_deg=2.0, shift_m=0.3) for t, p in enumerate(poses)])
    ]
    shear = np.array([[1.0, 0.04, -4.8], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    edges = []
    for i in range(len(poses)):
        for j in (i + 1, i + 2):
            if j < len(poses):
                h = true[j] @ np.linalg.inv(true[i])
                if (i, j) == (2, 3):
                    h = shear @ h
                edges.append(Edge(PairResult(i, j, h / h[2, 2], "sift", 80, 80, 0.2)))
    root = 4
    fit = pose_fit(edges, list(range(len(poses))), root, priors, SHAPE)
    rejected = [(e.pair.i, e.pair.j, e.rejected) for e in fit.edges if e.rejected]
    assert [(i, j) for i, j, _ in rejected] == [(2, 3)], rejected
    assert "no camera poses give it" in rejected[0][2]
    assert fit.by_prior == set()
    for t, h in fit.to_ref.items():
        assert error_px(h, true[t], true[root]) < 1.0, t
    assert set(fit.sigma_px) == set(range(len(poses)))
    assert fit.sigma_px[root] == 0.0


def test_a_frame_only_the_priors_join_is_placed_by_its_prior_and_named() -> None:
    poses = cameras(5)
    true = walls_of(poses)
    priors = [CameraPrior(K.matrix, w) for w in true]
    edges = [  # views alternately left and right: frames two apart overlap most
        Edge(PairResult(i, j, true[j] @ np.linalg.inv(true[i]), "sift", 80, 80, 0.2))
        for i, j in ((0, 1), (0, 2), (1, 3))
    ]
    fit = pose_fit(edges, list(range(5)), 0, priors, SHAPE)
    assert fit.by_prior == {4}
    assert error_px(fit.to_ref[4], true[4], true[0]) < 0.01


def test_the_priors_pairs_do_not_pull_frames_the_images_join() -> None:
    """Two guards' four views each, exact pairs within each guard and one across the joint;
    the second guard's priors 0.3 m along the wall off (a GPS bias: alike for every frame of
    a guard), and the eight pairs the priors joined across the joint, as registration adds
    them where the images found no match. The images join every frame, so those pairs are
    left out: each frame within 1 px of the truth (with them the second guard followed the
    priors, 4–11 px off). With the image pair across rejected, they join the guards again."""
    poses = cameras(8)
    true = walls_of(poses)
    off = walls_of(
        [
            CameraPose(p.centre + np.array([0.0 if t < 4 else 0.3, 0.0, 0.0]), p.rotation)
            for t, p in enumerate(poses)
        ]
    )
    priors = [CameraPrior(K.matrix, w) for w in off]

    def pair(
        i: int, j: int, walls: list[np.ndarray], method: str, rejected: str | None = None
    ) -> Edge:
        h = walls[j] @ np.linalg.inv(walls[i])
        return Edge(PairResult(i, j, h / h[2, 2], method, 80, 80, 0.2), rejected=rejected)

    within = [pair(i, j, true, "sift") for i in range(8) for j in (i + 1, i + 2) if j < 8]
    within = [e for e in within if (e.pair.i < 4) == (e.pair.j < 4)]
    across = [(0, 4), (1, 4), (3, 4), (2, 5), (3, 5), (3, 6), (1, 5), (2, 6)]
    by_priors = [pair(i, j, off, "prior") for i, j in across]
    fit = pose_fit(
        [*within, pair(2, 4, true, "sift"), *by_priors], list(range(8)), 0, priors, SHAPE
    )
    assert fit.left_out == len(across)
    assert not any(e.rejected for e in fit.edges)
    errors = [error_px(fit.to_ref[t], true[t], true[0]) for t in range(8)]
    assert max(errors) < 1.0, [round(e, 2) for e in errors]

    gone = pair(2, 4, true, "sift", rejected="the joint fit leaves it 9 px off")
    apart = pose_fit([*within, gone, *by_priors], list(range(8)), 0, priors, SHAPE)
    assert apart.left_out == 0
    assert apart.by_prior == {4, 5, 6, 7}  # no image pair joins them: placed by the priors
    second = [error_px(apart.to_ref[t], true[t], true[0]) for t in range(4, 8)]
    assert min(second) > 10.0, [round(e, 2) for e in second]  # as far off as their priors


def test_frames_rendered_along_a_wall_register_within_a_pixel_as_camera_poses() -> None:
    """Nine oblique views of a 40 m wall, priors 2° and 0.3 m off (σ 20 px of the priors'
    homographies): with the cameras every frame is within 1 px of the truth over its view of
    the wall, and none is placed by its prior alone."""
    frames, true, cams, off = rendered_wall(seed=3)
    ref = 4
    priors = [off[ref] @ np.linalg.inv(w) for w in off]
    covs = [np.eye(2) * 400.0] * len(frames)
    reg = register(frames, reference=ref, priors=priors, prior_cov_px2=covs, cameras=cams)
    assert reg.frames == list(range(len(frames)))
    assert reg.placed_by_prior == {}
    errors = [
        error_px(h, true[f], true[ref]) for h, f in zip(reg.to_reference, reg.frames, strict=True)
    ]
    # (the same frames without the cameras, eight numbers a frame: 0.5–3.5 px, the chain's ends
    # bent — as on the demo's walls)
    assert max(errors) < 1.0, [round(e, 2) for e in errors]
    assert set(reg.placement_sigma_px) == set(reg.frames)
    assert reg.calibrated.startswith("9 views fitted as camera poses"), reg.calibrated


def test_cameras_whose_calibration_does_not_fit_the_images_are_not_used() -> None:
    """The same frames with a focal length 30 % off in every camera: camera poses cannot
    explain the pairs; the eight-number fit is kept, and says why."""
    frames, _true, cams, off = rendered_wall(seed=3)
    wrong = K.matrix @ np.diag([1.3, 1.3, 1.0])
    bad = [CameraPrior(wrong, wrong @ np.linalg.inv(K.matrix) @ c.wall_to_image) for c in cams]
    ref = 4
    priors = [off[ref] @ np.linalg.inv(w) for w in off]
    covs = [np.eye(2) * 400.0] * len(frames)
    reg = register(frames, reference=ref, priors=priors, prior_cov_px2=covs, cameras=bad)
    free = register(frames, reference=ref, priors=priors, prior_cov_px2=covs)
    assert reg.calibrated.startswith("not used: the cameras' calibration does not fit"), (
        reg.calibrated
    )
    assert reg.frames == free.frames
    for a, b in zip(reg.to_reference, free.to_reference, strict=True):
        np.testing.assert_allclose(a, b)


def test_frames_json_gives_each_frame_its_camera_where_its_capture_is_measured() -> None:
    """FrameSet.cameras(): K and the prior wall → image of each capture (as the worker's
    prediction has them); None for a frame of another wall, one of unknown geometry, one
    whose capture is missing a field; None for a folder without captures."""
    from facadebot.mosaic.frames import FrameSet
    from facadebot.worker.prediction import frame_camera

    from .stream_helpers import make_meta, meta_doc

    other = meta_doc(4)
    other["wall"]["end_m"] = [30.0, 20.0]
    unknown = {**meta_doc(5), "geometry": "unknown"}
    broken = meta_doc(6)
    del broken["ptz"]
    docs = [meta_doc(1), meta_doc(2), other, unknown, broken]
    image = np.zeros((48, 64, 3), np.uint8)
    frames = FrameSet([image] * 5, [f"{n}.png" for n in range(5)], [{"capture": d} for d in docs])
    got = frames.cameras()
    assert got is not None
    for n in (0, 1):
        meta = make_meta(n + 1)
        expected = wall_to_image(meta.camera.intrinsics(), frame_camera(meta), (10, -20), (10, 20))
        prior = got[n]
        assert prior is not None
        np.testing.assert_allclose(prior.wall_to_image, expected)
        np.testing.assert_allclose(prior.k, meta.camera.intrinsics().matrix)
    assert got[2:] == [None, None, None]
    assert FrameSet([image], ["a.png"], [{}]).cameras() is None


def test_what_the_calibrated_fit_did_survives_a_frame_dropped_for_its_scale() -> None:
    """keep_in_scale rebuilt the registration field by field and lost ``calibrated``: the
    worker's mosaic.json said nothing of a fit it had made."""
    from facadebot.mosaic.registration import Registration, keep_in_scale

    coarse = np.diag([0.1, 0.1, 1.0])  # each pixel of it covers 100 of the reference's
    reg = Registration(0, [np.eye(3), coarse], [], [False, False], [0, 1], calibrated="fitted")
    kept = keep_in_scale(reg, SHAPE, None)
    assert kept.frames == [0]
    assert "beyond ×4" in kept.dropped[1]
    assert kept.calibrated == "fitted"
