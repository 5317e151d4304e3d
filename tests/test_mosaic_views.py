"""Bursts registered as one view (registration step 0, facadebot.mosaic.views), and the mosaic's threads."""

from __future__ import annotations

import numpy as np
import pytest

from facadebot.config import MosaicSection
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.registration import corner_error, register
from facadebot.mosaic.views import corner_shift_px, same_views, still_pair
from facadebot.sim.sequence import SequenceSpec, bursts, render_sequence

BURST = 3


@pytest.fixture(scope="module")
def burst_frames():
    """Six views 0.8 m apart along the wall, each a burst of three frames: the same view with
    its own camera noise and a person walking across it; and the truth."""
    return bursts(render_sequence(SequenceSpec(seed=3, n_frames=6, travel_m=4.0)), BURST, seed=7)


def _worst_px(reg, truth, shape) -> float:
    ref = reg.frames[reg.reference]
    errors = []
    for t, h in zip(reg.frames, reg.to_reference, strict=True):
        true = np.linalg.inv(truth[ref]) @ truth[t]
        errors.append(corner_error(h, true / true[2, 2], shape))
    return max(errors)


def test_a_burst_is_one_view_and_only_its_frame_takes_part_in_the_joint_fit(burst_frames) -> None:
    frames, truth = burst_frames
    together = register(frames, drop_unregistrable=True, same_view_px=0.5)
    apart = register(frames, drop_unregistrable=True, same_view_px=0.0)
    assert together.frames == apart.frames == list(range(len(frames)))
    one_view = [p for p in together.pairs if p.method == "klt, one view"]
    assert len(one_view) == len(frames) - len(frames) // BURST  # two of every three
    assert all(p.i // BURST == p.j // BURST for p in one_view)  # within their own burst
    views = {p.j for p in one_view}
    assert len(views) == len(frames) // BURST
    graph_frames = {f for e in together.graph for f in (e.pair.i, e.pair.j)}
    assert graph_frames == views  # the joint fit saw one frame per view
    assert len(together.graph) < len(apart.graph) / 2
    # …and places every frame as well as registering all 18 as views of their own does.
    shape = frames[0].shape
    assert _worst_px(together, truth, shape) < 0.5
    assert _worst_px(together, truth, shape) < _worst_px(apart, truth, shape) + 0.2


def test_the_reference_stands_for_its_view(burst_frames) -> None:
    frames, _truth = burst_frames
    views = same_views([f[..., 1] for f in frames], 0.5, reference=7)
    assert [v.frame for v in views] == [0, 3, 7, 9, 12, 15]
    assert sorted(p.i for p in views[2].others) == [6, 8]
    reg = register(frames, reference=7, drop_unregistrable=True, same_view_px=0.5)
    assert reg.frames[reg.reference] == 7


def test_frames_that_move_are_views_of_their_own() -> None:
    seq = render_sequence(SequenceSpec(seed=1))  # video-rate frames: pixels apart each
    greys = [f[..., 1] for f in seq.frames]
    assert all(not v.others for v in same_views(greys, 0.5, None))
    assert still_pair(greys, 1, 0, 0.5) is None
    same = still_pair(greys, 0, 0, 0.5)  # a frame against itself: the identity
    assert same is not None
    assert corner_shift_px(same.homography, greys[0].shape) < 0.01


def test_a_shift_of_a_pixel_is_not_one_view(burst_frames) -> None:
    frames, _truth = burst_frames
    grey = frames[0][..., 1]
    shifted = np.roll(grey, 1, axis=1)  # one pixel sideways: a truck still creeping
    assert still_pair([shifted, grey], 0, 1, 0.5) is None
    assert still_pair([shifted, grey], 0, 1, 1.5) is not None


def test_the_mosaic_of_bursts_keeps_every_frame_and_drops_the_person(burst_frames) -> None:
    frames, _truth = burst_frames
    result = build_mosaic(frames, MosaicSection())
    assert result.registration.frames == list(range(len(frames)))
    assert result.outliers.any()  # the person, different in every frame, is an outlier


def test_a_pool_process_takes_its_share_of_the_cores() -> None:
    import os

    import cv2

    from facadebot.mosaic import parallel

    before, cv_before = parallel.THREADS, cv2.getNumThreads()
    try:
        cores = os.cpu_count() or 1
        assert parallel.share_cores(1) == min(4, cores)
        assert parallel.share_cores(cores) == 1
        assert parallel.THREADS == 1
        assert cv2.getNumThreads() == 1  # OpenCV's own threads off: one core is all it has
        assert parallel.parallel_map(lambda x: x * x, [1, 2, 3]) == [1, 4, 9]
    finally:
        parallel.THREADS = before
        cv2.setNumThreads(cv_before)
