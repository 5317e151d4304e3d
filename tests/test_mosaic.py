"""Mosaicing: registration, timelines, robust statistics, inpainting, the pipeline and its CLI."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from facadebot.config import MosaicSection
from facadebot.errors import InputError
from facadebot.mosaic.canvas import (
    Canvas,
    Robust,
    canvas_for,
    majority_filter,
    median_mad,
    outlier_mask,
)
from facadebot.mosaic.inpaint import cpt_inpaint, timeline_inpaint
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.provenance import LATTICE_WEIGHT, SHOWS_MEDIAN, Provenance
from facadebot.mosaic.registration import (
    COARSE_KEEP_RATIO,
    MAX_SCALE_RATIO,
    Registration,
    RegistrationError,
    brightness_matched,
    gray,
    grid_error,
    homography_problem,
    keep_in_scale,
    local_misalignment,
    match_pair,
    prior_offset_px,
    reference_index,
    register,
)
from facadebot.sim.sequence import SequenceSpec, render_sequence, window_grid_sequence
from tests.conftest import require_data


@pytest.fixture(scope="module")
def sequence():
    return render_sequence(SequenceSpec(seed=1))


def test_reference_is_the_papers_ceil_half(sequence) -> None:
    assert [reference_index(n) for n in (2, 3, 4, 17)] == [0, 1, 1, 8]
    three = sequence.frames[7:10]
    reg = register(three, reference=0)  # or the one the caller names
    assert reg.reference == 0
    assert np.allclose(reg.to_reference[0], np.eye(3))
    with pytest.raises(InputError, match="reference frame 3 is not one of the 3 frames"):
        register(three, reference=3)


def test_registration_on_a_synthetic_sequence_is_subpixel(sequence) -> None:
    reg = register(sequence.frames)
    assert reg.reference == 8
    shape = sequence.frames[0].shape
    errors = [
        grid_error(h, g, shape, shape)
        for h, g in zip(reg.to_reference, sequence.to_reference, strict=True)
    ]
    assert max(errors) < 0.5
    assert {p.method for p in reg.pairs} == {"klt"}
    # The farthest frames, where chaining accumulates most, were re-fitted to the reference.
    assert reg.direct[0]
    assert reg.direct[16]
    # Every pair's H checked on the images themselves (windows on occluders included).
    misalignment = [p.misalignment_px for p in reg.pairs]
    assert all(p.misalignment_patches >= 10 for p in reg.pairs)
    assert np.median(misalignment) < 0.35
    assert max(misalignment) < 1.0


def test_registration_rides_out_an_exposure_change(sequence) -> None:
    frames = [f.copy() for f in sequence.frames]
    frames[9] = (frames[9] * 0.5).astype(np.uint8)  # auto-exposure halves one frame
    frames[12] = np.clip(frames[12] * 1.3, 0, 255).astype(np.uint8)  # and brightens another
    reg = register(frames)
    shape = frames[0].shape
    errors = [
        grid_error(h, g, shape, shape)
        for h, g in zip(reg.to_reference, sequence.to_reference, strict=True)
    ]
    assert max(errors) < 0.5
    assert {p.method for p in reg.pairs} == {"klt"}


def test_registration_follows_the_wall_not_a_far_tree() -> None:
    """A far tree close to the wall fills much of the middle frames with its own, coherent
    motion (6–7 px from the wall's between frames): the fit must take the wall, not a
    compromise between the two (which a 3 px MAGSAC did: 2–4 px off in eleven pairs)."""
    folder = require_data("images", "cmp_facade")
    # b0006, seed 28: in one pair the tree's features outnumber the wall's (its plane fits
    # most of them); the second plane, fitted to the rest, leaves the images better aligned.
    seq = render_sequence(SequenceSpec(seed=28), cv2.imread(str(folder / "cmp_b0006.jpg")))
    shape = seq.frames[0].shape
    for p in register(seq.frames).pairs:
        truth = np.linalg.inv(seq.to_reference[p.j]) @ seq.to_reference[p.i]
        assert grid_error(p.homography, truth, shape, shape) < 0.5
    texture = cv2.imread(str(folder / "cmp_b0033.jpg"))
    seq = render_sequence(SequenceSpec(seed=3), texture)
    reg = register(seq.frames)
    pair_errors = [
        grid_error(
            p.homography, np.linalg.inv(seq.to_reference[p.j]) @ seq.to_reference[p.i], shape, shape
        )
        for p in reg.pairs
    ]
    assert max(pair_errors) < 0.5
    errors = [
        grid_error(h, g, shape, shape)
        for h, g in zip(reg.to_reference, seq.to_reference, strict=True)
    ]
    assert max(errors) < 0.5


def test_local_misalignment_measures_a_known_shift(sequence) -> None:
    a, b = sequence.frames[8], sequence.frames[9]
    h = register([a, b]).pairs[0].homography
    exact, patches = local_misalignment(a, b, h)
    assert patches >= 20
    assert exact < 0.3
    shift = np.array([[1.0, 0.0, 1.5], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]])
    off, _ = local_misalignment(a, b, shift @ h)
    assert abs(off - 2.5) < 0.3  # |(1.5, −2)| = 2.5 px
    flat = np.full_like(a, 128)
    assert local_misalignment(flat, flat, np.eye(3))[1] == 0  # no texture: nothing counts


def test_oxford_wall_registration_agrees_with_the_images() -> None:
    """Real photos of a planar wall 20–40° apart (Oxford affine sequences, ground-truth H).

    The ground truth is good to about 1 px inside the overlap (its own misalignment below),
    so our H must be near it, and must fit the images themselves better than it does."""
    folder = require_data("images", "oxford_wall")
    first = cv2.imread(str(folder / "img1.png"))
    for n in (2, 3, 4):
        img = cv2.imread(str(folder / f"img{n}.png"))
        truth = np.loadtxt(folder / f"H1to{n}p")
        pair = match_pair(first, img)
        assert pair.method == "sift"  # 880×680 against 1000×700: no tracking
        assert grid_error(pair.homography, truth, first.shape, img.shape) < 1.5
        ours, patches = local_misalignment(first, img, pair.homography)
        theirs, _ = local_misalignment(first, img, truth)
        assert patches > 300
        assert ours < 0.5
        assert ours < theirs


def test_a_frame_that_cannot_be_registered_is_dropped(sequence) -> None:
    frames = [f.copy() for f in sequence.frames[4:13]]  # 9 frames, input indices 0 … 8
    flat = np.full_like(frames[0], 128)
    frames[3] = flat  # a blurred-out frame in the middle
    with pytest.raises(RegistrationError, match="frames 2 and 3 could not be registered"):
        register(frames)
    reg = register(frames, drop_unregistrable=True)
    assert reg.frames == [0, 1, 2, 4, 5, 6, 7, 8]
    assert list(reg.dropped) == [3]
    assert "frames 2 and 3 could not be registered" in reg.dropped[3]
    assert (reg.pairs[2].i, reg.pairs[2].j) == (2, 4)  # registered past it
    assert reg.reference == 3  # ⌈8/2⌉ of the frames used: input frame 4
    truth = [sequence.to_reference[4 + i] for i in reg.frames]
    to_ref4 = np.linalg.inv(truth[3])  # the truth is to input frame 8's view; ours to frame 4's
    shape = frames[0].shape
    errors = [
        grid_error(h, to_ref4 @ g, shape, shape)
        for h, g in zip(reg.to_reference, truth, strict=True)
    ]
    assert max(errors) < 0.5
    # At the ends: the first frame, the last frame.
    assert register([flat, *frames[4:7]], drop_unregistrable=True).frames == [1, 2, 3]
    assert register([*frames[4:7], flat], drop_unregistrable=True).frames == [0, 1, 2]
    # Two bad frames in a row break the sequence into groups: the largest makes the mosaic,
    # the others are left out with the break named.
    split = register(
        [frames[4], frames[5], frames[6], flat, flat, frames[7]], drop_unregistrable=True
    )
    assert split.frames == [0, 1, 2]
    assert sorted(split.dropped) == [3, 4, 5]
    assert "not registered to the largest group" in split.dropped[5]
    assert "between frames 2 and 3" in split.dropped[5]
    # The named reference, or too few left: still errors.
    with pytest.raises(RegistrationError, match="the reference frame 3 could not be registered"):
        register(frames, drop_unregistrable=True, reference=3)
    with pytest.raises(RegistrationError, match="fewer than 2 of the 2 frames"):
        register([frames[4], flat], drop_unregistrable=True)


def test_sift_fallback_and_failure_reporting(sequence) -> None:
    a, b = sequence.frames[0], sequence.frames[3]
    small = cv2.resize(b, (300, 200))  # another size: tracking cannot run, descriptors can
    pair = match_pair(a, small)
    assert pair.method == "sift"
    assert pair.inliers >= 12
    flat = np.full_like(a, 128)
    with pytest.raises(
        RegistrationError, match=r"frames 0 and 1 could not be registered \(klt: .*; sift: "
    ):
        match_pair(a, flat)


def test_homography_sanity() -> None:
    assert homography_problem(np.eye(3), (240, 360)) is None
    assert "scale" in homography_problem(np.diag([40.0, 40.0, 1.0]), (240, 360))
    fold = np.array([[-1.0, 0, 360], [0, 1, 0], [0, 0, 1]])  # a mirror folds the frame
    assert homography_problem(fold, (240, 360)) is not None


def test_median_and_mad_on_a_stack_with_known_outliers() -> None:
    rng = np.random.default_rng(0)
    base = rng.integers(0, 255, (40, 50, 3)).astype(np.uint8)
    frames = [base.copy() for _ in range(9)]
    for t in range(3):  # a minority of frames is corrupted in one block
        frames[t][10:20, 10:20] = 255 - frames[t][10:20, 10:20]
    for t in range(6):  # a majority of frames is corrupted in another
        frames[t][25:35, 30:40] = 0
    eye = [np.eye(3)] * len(frames)
    canvas = canvas_for(eye, base.shape)
    robust = median_mad(frames, [canvas.frame_to_canvas(h) for h in eye], canvas, tile_px=16)
    inner = (slice(2, -2), slice(2, -2))  # the one-pixel eroded border is not seen
    np.testing.assert_array_equal(robust.median[inner][8:18, 8:18], base[inner][8:18, 8:18])
    assert np.all(
        robust.median[inner][23:33, 28:38] == 0
    )  # the median fails where occluders are a majority
    assert (
        robust.mad[inner][23:33, 28:38].max() == 0
    )  # ... and the MAD cannot see it (uniform occluder)
    assert robust.mad[inner][8:18, 8:18].max() == 0
    assert robust.count.max() == 9


def _equal_but_rounding(a: np.ndarray, b: np.ndarray, atol: float | None = None) -> None:
    """Equal but at the odd pixel where a bilinear warp into a differently placed window rounds
    OpenCV's 1/32-px fixed-point coordinate the other way (≤ 0.05 % of the elements; where
    ``atol`` is given, none of them off by more than it)."""
    assert a.shape == b.shape
    x, y = np.asarray(a, np.float64), np.asarray(b, np.float64)
    off = ~((x == y) | (np.isnan(x) & np.isnan(y)))
    assert off.mean() <= 5e-4
    if atol is not None:
        assert np.all(np.abs(x - y)[off] <= atol)


def test_tiles_and_memory_budget_do_not_change_the_result(sequence) -> None:
    """Timelines built tile by tile, and background likelihoods from each frame's footprint
    (the whole canvas does not fit the budget) or warped window by window (nor do the
    footprints), equal those of one whole-canvas pass."""
    from facadebot.mosaic.background import BackgroundModel

    reg = register(sequence.frames)
    canvas = canvas_for(reg.to_reference, sequence.frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in reg.to_reference]
    whole = median_mad(sequence.frames, to_canvas, canvas, tile_px=4096)
    tiled = median_mad(sequence.frames, to_canvas, canvas, tile_px=37)
    # Every frame edge that a tile border crosses once lost (or kept) its eroded pixel
    # depending on the tile: 728 timelines (0.5 %) one sample short here. Now at most the
    # odd pixel whose nearest-neighbour validity rounds the other way.
    _equal_but_rounding(tiled.count, whole.count, atol=1)
    _equal_but_rounding(tiled.median, whole.median, atol=2.0)
    _equal_but_rounding(tiled.mad, whole.mad, atol=6.0)
    outliers = outlier_mask(whole)
    kept = BackgroundModel(sequence.frames, to_canvas, canvas, whole, outliers)
    planes = BackgroundModel(
        sequence.frames, to_canvas, canvas, whole, outliers, tile_px=64, budget_mb=64
    )
    windowed = BackgroundModel(
        sequence.frames, to_canvas, canvas, whole, outliers, tile_px=64, budget_mb=16
    )
    assert kept._all is not None
    # 17 frames of this 556 × 246 canvas do not fit 32 MB, their footprints do; not 8 MB.
    assert planes._all is None
    assert planes._planes is not None
    assert windowed._all is None
    assert windowed._planes is None
    for model in (planes, windowed):
        np.testing.assert_allclose(model.p_app, kept.p_app, atol=0.01)
    ys, xs = np.nonzero(outliers)
    for y, x in list(zip(ys, xs, strict=True))[:: max(1, len(ys) // 40)]:
        y0, x0 = max(0, y - 5), max(0, x - 5)
        for a, b, c in zip(
            kept(y0, y + 6, x0, x + 6),
            windowed(y0, y + 6, x0, x + 6),  # from the windows it keeps built
            planes(y0, y + 6, x0, x + 6),
            strict=True,
        ):
            _equal_but_rounding(a, b)
            _equal_but_rounding(a, c)
    assert 0 < len(windowed._cache) <= 6
    for a, b, c in zip(
        kept(100, 150, 200, 260),
        windowed(100, 150, 200, 260),  # too large for its windows: warped on its own
        planes(100, 150, 200, 260),
        strict=True,
    ):
        _equal_but_rounding(a, b)
        _equal_but_rounding(a, c)


def test_a_frame_registered_far_from_its_prior_is_placed_by_it_and_says_so(sequence) -> None:
    """The prior gate of the chain (registration, step 9, ``joint=False``). With the true
    homographies as priors nothing is moved. A prior 150 px from where the images put frame
    12 — what a registration one window period off looks like from the other side —
    outvotes them: the chain has no loops to vouch for the frame, so it is placed within the
    gate of its prior, and the registration names the frame and the offset."""
    truth, shape = sequence.to_reference, sequence.frames[0].shape
    assert register(sequence.frames, priors=truth, prior_gate_px=80.0).placed_by_prior == {}
    shifted = list(truth)
    shifted[12] = np.array([[1.0, 0.0, 150.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ truth[12]
    reg = register(sequence.frames, priors=shifted, prior_gate_px=80.0, joint=False)
    assert list(reg.placed_by_prior) == [12]
    assert reg.placed_by_prior[12].startswith("registered 1")  # ~100-odd px in its own pixels
    assert "placed by its prior" in reg.placed_by_prior[12]
    assert prior_offset_px(reg.to_reference[12], shifted[12], shape) <= 80.0
    for t in (11, 13):  # its neighbours stay where the images put them
        assert prior_offset_px(reg.to_reference[t], truth[t], shape) < 1.0


def test_a_prior_the_loops_and_images_contradict_does_not_overrule_them(sequence) -> None:
    """The same prior, 150 px off, with the joint registration: frame 12's pairs, re-fitted
    from the priors, land on aliases that match the images worse than the pairs as
    registered, so those stay (said so in their method); their loops close, and the frame's
    re-fit on the reference from its prior matches worse than the registration. The prior is
    refused — named, with a warning — and the frame stays within half a pixel of the truth."""
    truth, shape = sequence.to_reference, sequence.frames[0].shape
    shifted = list(truth)
    shifted[12] = np.array([[1.0, 0.0, 150.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ truth[12]
    reg = register(sequence.frames, priors=shifted, prior_gate_px=80.0)
    assert reg.placed_by_prior == {}
    assert list(reg.prior_refused) == [12]
    assert "the registration kept, the prior refused" in reg.prior_refused[12]
    assert frame_error_px(reg.to_reference[12], truth[12], shape) < 0.5
    kept = [e for e in reg.graph if 12 in e.key and "kept" in e.pair.method]
    assert len(kept) >= 4
    assert all(e.rejected is None and e.loops_passed > 0 for e in kept)


def test_a_pair_registered_one_window_period_off_is_caught_by_the_priors(sequence) -> None:
    """Frames 0–2 and 14–16 of the window-grid facade, 146 px apart: the images register
    frame 2 to frame 14 (KLT, a few inliers) one period off, so frames 14–16 land ~176 px
    from the truth and no loop check can say so. What the images do say: shifted against
    each other the two match as well a period off as where they were registered, so without
    a trusted prior frames 14–16 are left out, named (the repeat check). With the priors
    gated at 80 px each of them is placed by its prior instead (re-fitted on the reference
    where it overlaps), within a pixel of the truth, and named."""
    idx = [0, 1, 2, 14, 15, 16]
    frames = [sequence.frames[i] for i in idx]
    base = np.linalg.inv(sequence.to_reference[1])
    priors = [base @ sequence.to_reference[i] for i in idx]  # to frame 1, the reference
    shape = frames[0].shape
    unchecked = register(
        frames, reference=1, drop_unregistrable=True, priors=priors, repeat_check=False
    )
    assert unchecked.frames == list(range(6))
    offsets = [prior_offset_px(unchecked.to_reference[k], priors[k], shape) for k in (3, 4, 5)]
    assert min(offsets) > 100
    blind = register(frames, reference=1, drop_unregistrable=True, priors=priors)
    assert blind.frames == [0, 1, 2]
    assert sorted(blind.dropped) == [3, 4, 5]
    assert "the images do not decide where it goes" in blind.dropped[3]
    assert "no pose prior says which" in blind.dropped[3]
    gated = register(
        frames, reference=1, drop_unregistrable=True, priors=priors, prior_gate_px=80.0
    )
    assert sorted(gated.placed_by_prior) == [3, 4, 5]
    for k, prior in enumerate(priors):
        assert prior_offset_px(gated.to_reference[k], prior, shape) < 1.0


def frame_error_px(h_est: np.ndarray, h_true: np.ndarray, shape: tuple[int, ...]) -> float:
    """How far ``h_est`` (a frame → the reference) places the frame from the truth, in the
    frame's own pixels (median over a 20 × 20 grid of it): defined for a frame that does not
    overlap the reference, unlike ``grid_error``. An independent, obvious computation."""
    rows, cols = shape[:2]
    gx, gy = np.meshgrid(np.linspace(0, cols - 1, 20), np.linspace(0, rows - 1, 20))
    pts = np.vstack([gx.ravel(), gy.ravel(), np.ones(400)])
    back = np.linalg.inv(h_true) @ h_est @ pts
    return float(np.median(np.hypot(*(back[:2] / back[2] - pts[:2]))))


def test_every_overlapping_pair_and_the_aliases_the_images_refuse(sequence) -> None:
    """Every overlapping pair of the window-grid facade (each frame with its 4 most-overlapping
    ones). Two of them, four frames apart (0 → 4, 12 → 16), register one window period (83 px)
    off when tracked from no guess — the alias nearer no motion. They disagree with the chain;
    re-fitted from it they match the images better (the bricks are not periodic), so they are
    corrected; every pair kept is within 1.5 px of the truth, every frame within 0.5 px."""
    shape = sequence.frames[0].shape
    reg = register(sequence.frames)
    assert len(reg.graph) > 2 * len(reg.pairs)  # more than the chain's pairs
    corrected = {
        (e.pair.i, e.pair.j) for e in reg.graph if "re-fitted from the chain" in e.pair.method
    }
    assert corrected == {(0, 4), (12, 16)}
    for i, j in corrected:  # as tracked from no guess: one period off
        truth = np.linalg.inv(sequence.to_reference[j]) @ sequence.to_reference[i]
        a = gray(sequence.frames[i])
        blind = match_pair(a, brightness_matched(gray(sequence.frames[j]), a))  # as register does
        assert prior_offset_px(blind.homography, truth, shape) > 50
    for e in reg.graph:
        truth = np.linalg.inv(sequence.to_reference[e.pair.j]) @ sequence.to_reference[e.pair.i]
        assert e.rejected is None
        assert prior_offset_px(e.pair.homography, truth, shape) < 1.5  # in frame i's pixels
        assert e.loops_failed <= e.loops_passed
    errors = [
        frame_error_px(h, g, shape)
        for h, g in zip(reg.to_reference, sequence.to_reference, strict=True)
    ]
    assert max(errors) < 0.5
    assert reg.dropped == {}
    chained = register(sequence.frames, joint=False)  # the chain alone: no graph
    assert chained.graph == []


def test_a_frame_no_consistent_pair_places_is_dropped_with_the_reason(
    sequence, monkeypatch, caplog
) -> None:
    """Fault injected into the loop checks: every pair of frame 5 refused. No pair joins it
    to the reference any more and it has no prior, so it is dropped — named with its pairs'
    reasons, warned about — and the others keep their places."""
    from dataclasses import replace

    from facadebot.mosaic import graph

    real = graph.check_loops

    def refusing_frame_5(edges, shape):  # type: ignore[no-untyped-def]
        return real(
            [
                replace(e, rejected="refused by the test") if 5 in (e.pair.i, e.pair.j) else e
                for e in edges
            ],
            shape,
        )

    monkeypatch.setattr(graph, "check_loops", refusing_frame_5)
    frames = sequence.frames[2:11]  # input 0 … 8, the reference input 4 (sequence frame 6)
    with caplog.at_level("WARNING"):
        reg = register(frames)
    assert list(reg.dropped) == [5]
    assert reg.dropped[5].startswith("no consistent registration joins it to the reference")
    assert "refused by the test" in reg.dropped[5]
    assert "frame 5 left out" in caplog.text
    assert reg.frames == [0, 1, 2, 3, 4, 6, 7, 8]
    assert len(reg.to_reference) == len(reg.direct) == 8
    assert reg.frames[reg.reference] == 4
    to_ref4 = np.linalg.inv(sequence.to_reference[6])
    shape = frames[0].shape
    for h, f in zip(reg.to_reference, reg.frames, strict=True):
        assert frame_error_px(h, to_ref4 @ sequence.to_reference[2 + f], shape) < 0.5


def _window_grid_sequence(seed: int):
    return window_grid_sequence(seed, n_frames=9, period_px=100.0, prior_sigma_px=8.0)


@pytest.mark.parametrize("seed", [1, 3, 4, 5])
def test_a_window_grid_moving_near_its_period_is_placed_within_a_pixel_and_a_half(
    seed: int,
) -> None:
    """Motion 0.9 of the window period: KLT locks onto the nearer alias (−0.1 period) in
    every pair. The chain, gated by the priors frame by frame, leaves the far frames — which
    do not overlap the reference to be re-fitted on it — several pixels off (up to 14 px);
    gating every pair by the priors (re-fitted from their prediction), checking the loops
    and fitting all frames jointly puts every frame within 1.5 px of the truth."""
    seq, priors = _window_grid_sequence(seed)
    shape = seq.frames[0].shape
    cfg = {"drop_unregistrable": True, "priors": priors, "prior_gate_px": 40.0}
    blind = register(seq.frames, drop_unregistrable=True, repeat_check=False)
    blind_errors = [
        frame_error_px(h, seq.to_reference[f], shape)
        for h, f in zip(blind.to_reference, blind.frames, strict=True)
    ]
    assert max(blind_errors) > 50  # aliased: the images alone cannot place this facade
    chained = register(seq.frames, joint=False, **cfg)
    chained_errors = [
        frame_error_px(h, seq.to_reference[f], shape)
        for h, f in zip(chained.to_reference, chained.frames, strict=True)
    ]
    assert max(chained_errors) > 5
    joint = register(seq.frames, **cfg)
    assert joint.frames == list(range(9))  # nothing dropped: each frame's pairs re-fitted
    errors = [
        frame_error_px(h, seq.to_reference[f], shape)
        for h, f in zip(joint.to_reference, joint.frames, strict=True)
    ]
    assert max(errors) < 1.5
    assert any("re-fitted from the priors" in e.pair.method for e in joint.graph)
    # The frames the images alone put beyond the gate are named: placed with the priors.
    aliased = {f for f, e in zip(blind.frames, blind_errors, strict=True) if e > 40}
    assert aliased <= set(joint.placed_by_prior) | {joint.frames[joint.reference]}
    assert all("fitted jointly" in why for why in joint.placed_by_prior.values())


def test_a_prior_beyond_the_gate_does_not_overrule_a_loop_consistent_registration() -> None:
    """Seed 2 of the same facade: frame 5's prior is 42 px from the truth relative to the
    reference's, past the 40 px gate. The joint fit places frame 5 right (its pairs to
    frames 6, 7, 8 close their loops), and re-fitted on the reference from its prior it does
    not stay within the gate: the prior is the inconsistent one, refused and named, and the
    frame keeps its registration. The far end (frames 0 and 1, four and three pairs of 90 px
    from the reference) hangs on frame 3's right pair to the reference, which failed its loops
    only with two re-fitted pairs 1–2 px off that were rejected before it: it stays for the
    fit to judge. Every frame within 1.5 px of the truth."""
    seq, priors = _window_grid_sequence(2)
    shape = seq.frames[0].shape
    joint = register(seq.frames, drop_unregistrable=True, priors=priors, prior_gate_px=40.0)
    errors = [
        frame_error_px(h, seq.to_reference[f], shape)
        for h, f in zip(joint.to_reference, joint.frames, strict=True)
    ]
    assert joint.frames == list(range(9))
    assert max(errors) < 1.5
    assert list(joint.prior_refused) == [5]
    assert "no re-fit from it within the gate" in joint.prior_refused[5]
    assert 5 not in joint.placed_by_prior
    (pair_3_4,) = [e for e in joint.graph if e.key == (3, 4)]
    assert pair_3_4.rejected is None


def _isotropic(sigma_px: float, n: int) -> list[np.ndarray]:
    return [np.eye(2) * sigma_px**2] * n


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_priors_gated_by_their_own_covariance_place_every_frame_within_a_pixel_and_a_half(
    seed: int,
) -> None:
    """The window grids with each prior's σ (8 px per axis) given instead of a fixed gate:
    pairs and frames are gated by the Mahalanobis distance of their offset from the priors'
    prediction (both frames' covariances summed, χ² at 0.999: 3.72 σ). Every frame kept,
    within 1.5 px of the truth; the aliased pairs re-fitted from the priors, with their
    offset in σ."""
    seq, priors = _window_grid_sequence(seed)
    shape = seq.frames[0].shape
    reg = register(
        seq.frames,
        drop_unregistrable=True,
        priors=priors,
        prior_cov_px2=_isotropic(8.0, len(priors)),
    )
    assert reg.frames == list(range(9))
    errors = [
        frame_error_px(h, seq.to_reference[f], shape)
        for h, f in zip(reg.to_reference, reg.frames, strict=True)
    ]
    assert max(errors) < 1.5
    refitted = [e for e in reg.graph if "re-fitted from the priors" in e.pair.method]
    assert refitted
    assert all(" σ off them" in e.pair.method for e in refitted)


def test_the_covariance_gate_is_a_mahalanobis_test_against_chi_square() -> None:
    """:class:`PriorGate` against an independent computation: translations d of a frame
    against its prediction, each frame's covariance given; the squared Mahalanobis distance
    dᵀ (C_i + C_j)⁻¹ d (the prediction a translation: its Jacobian is the identity) against
    scipy's χ²₂ quantile. Where a frame has no covariance, the fixed gate holds."""
    from scipy.stats import chi2

    from facadebot.mosaic.registration import PriorGate, chi2_2dof

    assert chi2_2dof(0.999) == pytest.approx(chi2.ppf(0.999, 2))
    assert chi2_2dof(0.95) == pytest.approx(chi2.ppf(0.95, 2))
    shape = (240, 360)
    ci = np.array([[30.0, 10.0], [10.0, 20.0]])
    cj = np.array([[34.0, -4.0], [-4.0, 44.0]])
    gate = PriorGate(40.0, [ci, cj, None], chi2_2dof(0.999))
    predicted = np.array([[1.0, 0.0, 50.0], [0.0, 1.0, -20.0], [0.0, 0.0, 1.0]])
    rng = np.random.default_rng(3)
    for d in [np.array([20.0, 0.0]), np.array([0.0, 30.0]), *rng.normal(0, 25, (20, 2))]:
        h = predicted @ np.array([[1.0, 0.0, d[0]], [0.0, 1.0, d[1]], [0.0, 0.0, 1.0]])
        m2 = d @ np.linalg.inv(ci + cj) @ d
        ok, words = gate.check(h, predicted, shape, 0, 1)
        assert ok == (m2 <= chi2.ppf(0.999, 2))
        assert words.endswith(f"{np.sqrt(m2):.1f} σ")
        # frame 2 has no covariance: the fixed 40 px gate
        assert gate.check(h, predicted, shape, 0, 2)[0] == (np.hypot(*d) <= 40.0)
    assert gate.radius_px(0, 1, predicted, shape) == pytest.approx(
        np.sqrt(chi2.ppf(0.999, 2) * np.linalg.eigvalsh(ci + cj).max())
    )


def test_a_registration_far_outside_a_tight_prior_is_rejected_and_inside_a_loose_one_kept(
    sequence,
) -> None:
    """The pair gate (:func:`.graph.gated`) with each prior's covariance: a pair of frames 7
    and 8 registered 12 px off the priors' (true) prediction. With σ 0.5 px (a 2.6 px gate)
    it is re-fitted from the prediction, to within 0.5 px of the truth; where the images
    cannot be re-fitted (blank frames) it is rejected, the reason in σ; with σ 8 px (a
    42 px gate) it is kept as it is."""
    from dataclasses import replace

    from facadebot.mosaic.graph import Edge, gated
    from facadebot.mosaic.registration import PairResult, PriorGate, chi2_2dof

    shape = sequence.frames[0].shape
    truth = sequence.to_reference
    greys = [gray(f) for f in sequence.frames]
    h_true = np.linalg.inv(truth[8]) @ truth[7]
    off = np.array([[1.0, 0.0, 12.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]) @ h_true
    edge = Edge(PairResult(7, 8, off, "klt", 100, 90, 0.1))
    tight = PriorGate(None, _isotropic(0.5, 17), chi2_2dof(0.999))
    loose = PriorGate(None, _isotropic(8.0, 17), chi2_2dof(0.999))
    refitted = gated(edge, greys, truth, tight, shape)
    assert refitted.rejected is None
    assert "re-fitted from the priors (12 px, 17.0 σ off them)" in refitted.pair.method
    assert prior_offset_px(refitted.pair.homography, h_true, shape) < 0.5
    blank = [np.full_like(g, 128) for g in greys]
    rejected = gated(edge, blank, truth, tight, shape)
    assert rejected.rejected is not None
    assert "12 px, 17.0 σ from the priors' prediction (gate 3.72 σ" in rejected.rejected
    assert refitted.within_gate
    assert gated(edge, greys, truth, loose, shape) == replace(edge, within_gate=True)


def test_the_joint_fit_rejects_what_its_loops_refuse_and_leaves_out_an_unplaceable_frame() -> None:
    """On known homographies (no images): seven frames 60 px apart with a slight perspective,
    every pair within 4 frames measured to 0.2 px, one pair (1 → 3) one period (100 px) off,
    and frame 6 registered inconsistently to each of its neighbours (a different alias each
    time). The aliased pair and all of frame 6's pairs fail their loops and are rejected;
    frame 6 is left unplaced, with the reason; the others are placed within the pairs' noise
    of the truth."""
    from facadebot.mosaic.graph import jointly
    from facadebot.mosaic.registration import PairResult

    shape = (240, 360)
    rng = np.random.default_rng(5)
    wall = [  # the wall → frame t
        np.array([[1.0, 0.002 * t, 60.0 * (t - 3)], [0.0, 1.0, 2.0 * t], [1e-6 * t, 0.0, 1.0]])
        for t in range(7)
    ]
    truth = [wall[3] @ np.linalg.inv(h) for h in wall]  # frame t → frame 3 (the reference)
    truth = [h / h[2, 2] for h in truth]

    def shift(dx: float) -> np.ndarray:
        return np.array([[1.0, 0.0, dx], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])

    def true_pair(i: int, j: int) -> np.ndarray:
        noise = shift(rng.normal(0, 0.2)) @ np.array(
            [[1.0, 0.0, 0.0], [0.0, 1.0, rng.normal(0, 0.2)], [0.0, 0.0, 1.0]]
        )
        return noise @ np.linalg.inv(truth[j]) @ truth[i]

    aliases = {(1, 3): 100.0, (2, 6): 100.0, (3, 6): -100.0, (4, 6): 200.0, (5, 6): -200.0}

    def measure(i: int, j: int) -> PairResult:
        h = shift(aliases.get((i, j), 0.0)) @ true_pair(i, j)
        return PairResult(i, j, h, "klt", 100, 90, 0.1)

    chain = [measure(t, t + 1) for t in range(6)]
    start = [shift(-60.0 * (t - 3)) for t in range(7)]  # roughly: the overlaps to pair by
    greys = [np.zeros(shape, np.uint8)] * 7
    solved = jointly(greys, list(range(7)), 3, chain, start, [False] * 7, None, None, measure)
    rejected = {e.key for e in solved.edges if e.rejected is not None}
    assert rejected == {(1, 3), (2, 6), (3, 6), (4, 6), (5, 6)}
    assert list(solved.unplaced) == [6]
    assert "loop checks" in solved.unplaced[6]
    assert set(solved.to_ref) == {0, 1, 2, 3, 4, 5}
    for t in range(6):  # each pair is 0.2 px (σ) off the truth
        assert frame_error_px(solved.to_ref[t], truth[t], shape) < 0.4


def test_the_joint_fit_says_how_well_it_places_each_frame() -> None:
    """On known homographies: 13 frames 60 px apart along a wall, the reference at one end,
    every pair measured with 0.3 px of noise (translation) and a little perspective noise.
    Each frame's σ (the fit's covariance, in its own pixels) is 0 at the reference and grows
    along the chain, and it says how far off the frames are: within 3 σ (+ 0.1 px) of the
    truth each, and the far end named (beyond the 1.5 px warning) where it is off by more
    than that. Three frames joined without a loop still get a σ (the floor), not 0."""
    from facadebot.mosaic.graph import PLACEMENT_WARN_PX, jointly
    from facadebot.mosaic.registration import PairResult

    shape = (240, 360)
    rng = np.random.default_rng(11)
    n = 13
    wall = [
        np.array([[1.0, 0.0, 60.0 * t], [0.0, 1.0, 1.0 * t], [2e-6 * t, 0.0, 1.0]])
        for t in range(n)
    ]
    truth = [wall[0] @ np.linalg.inv(h) for h in wall]
    truth = [h / h[2, 2] for h in truth]

    def measure(i: int, j: int) -> PairResult:
        noise = np.array(
            [
                [1.0, 0.0, rng.normal(0, 0.3)],
                [0.0, 1.0, rng.normal(0, 0.3)],
                [rng.normal(0, 2e-6), rng.normal(0, 2e-6), 1.0],
            ]
        )
        return PairResult(i, j, noise @ np.linalg.inv(truth[j]) @ truth[i], "klt", 100, 90, 0.1)

    def solve(count: int) -> tuple[dict[int, float], dict[int, np.ndarray]]:
        chain = [measure(t, t + 1) for t in range(count - 1)]
        start = [truth[t] for t in range(count)]
        greys = [np.zeros(shape, np.uint8)] * count
        solved = jointly(
            greys, list(range(count)), 0, chain, start, [False] * count, None, None, measure
        )
        return solved.fit.sigma_px, solved.to_ref

    sigma, placed = solve(n)
    assert sigma[0] == 0.0
    assert sigma[n - 1] > 3 * sigma[1] > 0
    assert sigma[n - 1] > PLACEMENT_WARN_PX
    for t in range(1, n):
        assert frame_error_px(placed[t], truth[t], shape) <= 3 * sigma[t] + 0.1
    few, _placed = solve(3)
    assert few[1] > 0
    assert few[2] > 0


def test_a_failed_loop_rejects_its_misaligned_pair_and_the_priors_keep_the_right_one() -> None:
    """The demo's 74 m wall: two groups of frames joined by two pairs, a guided SIFT pair 0.3
    px misaligned (right) and a KLT pair re-fitted from the chain, 3.1 px misaligned and 5 px
    off (wrong, with more inliers); their loop fails. The misaligned pair goes first — not the
    one with fewer inliers — and the right one, left joining the groups alone with its only
    loop gone, stays where the priors vouch for it (within their gate); without them it goes
    too, as a lone pair whose loops failed and none passed (an alias would)."""
    from dataclasses import replace

    from facadebot.mosaic.graph import Edge, check_loops
    from facadebot.mosaic.registration import PairResult

    shape = (240, 360)

    def shift(dx: float) -> np.ndarray:
        return np.array([[1.0, 0.0, dx], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])

    def pair(i: int, j: int, dx: float, inliers: int, mis: float) -> Edge:
        return Edge(PairResult(i, j, shift(dx), "sift", inliers, inliers, 0.1, {}, mis))

    edges = [
        pair(0, 1, -60.0, 80, 0.2),
        pair(1, 2, -60.0, 40, 0.3),  # right
        pair(1, 3, -115.0, 90, 3.1),  # 5 px off
        pair(2, 3, -60.0, 80, 0.2),
    ]
    vouched = [replace(e, within_gate=e.key != (1, 3)) for e in edges]  # as gated() marks them
    with_priors = {e.key: e.rejected for e in check_loops(vouched, shape)}
    assert with_priors[(1, 3)] is not None
    assert "loop" in with_priors[(1, 3)]
    assert with_priors[(1, 2)] is None
    assert with_priors[(2, 3)] is None
    without = {e.key: e.rejected for e in check_loops(edges, shape)}
    assert without[(1, 3)] is not None
    assert without[(1, 2)] is not None  # its only loop failed, none passed


def test_frames_that_do_not_overlap_are_joined_by_their_priors(sequence) -> None:
    """A frame its prior puts 1000 px beside the reference (another guard's view of a long
    wall; here blank, so that the images cannot register it): without a gate it cannot be
    registered and there is no mosaic of two; trusting the priors, it is joined where they
    put it."""
    frames = [sequence.frames[8], np.full_like(sequence.frames[8], 128)]
    apart = np.array([[1.0, 0.0, 1000.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    priors = [np.eye(3), apart]
    with pytest.raises(RegistrationError, match="could not be registered"):
        register(frames, reference=0, drop_unregistrable=True, priors=priors)
    joined = register(
        frames, reference=0, drop_unregistrable=True, priors=priors, prior_gate_px=80.0
    )
    assert joined.pairs[0].method == "prior"
    np.testing.assert_allclose(joined.to_reference[1], apart, atol=1e-9)


def two_guards_views(
    distance_m: float = 5.0, apart_m: float = 5.0, tilt_deg: float = 25.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One facade (the simulator's generator, seeded) seen by two cameras ``apart_m`` apart
    along it, each looking at the wall 30° off its normal from ``distance_m`` away, tilted
    up, and the true H from the first's pixels to the second's (through the wall's plane)."""
    from facadebot.camera_geometry import Intrinsics, camera_pose, wall_to_image
    from facadebot.sim.facade_texture import facade_style, facade_texture

    rng = np.random.default_rng(3)
    m_per_px = 0.01
    texture = facade_texture(20.0, 9.0, m_per_px, facade_style(rng), rng)
    start, end = np.array([0.0, 6.0]), np.array([20.0, 6.0])  # the wall y = 6, seen from y < 6
    k = Intrinsics.from_fov(60.0, 46.8, 640, 480)
    to_wall = np.array([[m_per_px, 0, 0], [0, -m_per_px, 9.0], [0, 0, 1]])  # texture px → (s, z)
    views, h_wall = [], []
    for x, pan in ((10.0 - apart_m / 2, np.radians(-30.0)), (10.0 + apart_m / 2, np.radians(30.0))):
        pose = camera_pose(
            x, 6.0 - distance_m, np.pi / 2, pan, np.radians(tilt_deg), mount_height_m=0.6
        )
        h = wall_to_image(k, pose, start, end)
        h_wall.append(h)
        views.append(cv2.warpPerspective(texture, h @ to_wall, (640, 480)))
    true = h_wall[1] @ np.linalg.inv(h_wall[0])
    return views[0], views[1], true / true[2, 2]


def test_views_from_two_guards_are_matched_guided_by_their_prior() -> None:
    """Between two guards 5 m apart, looking at the wall 60° apart, SIFT matches nothing
    consistent and the pair fell back to the prediction (here 12 px off, as the demo's GPS
    makes it); warped by the prediction first, the pair is matched within a pixel."""
    from facadebot.mosaic.registration import PairResult, corner_error, guided_pair

    a, b, true = two_guards_views()
    shape = a.shape
    with pytest.raises(RegistrationError):
        match_pair(a, b)
    off = np.array([[1.0, 0.0, 10.0], [0.0, 1.0, -7.0], [0.0, 0.0, 1.0]]) @ true
    assert corner_error(off, true, shape) > 12.0
    guided = guided_pair(PairResult(0, 1, off / off[2, 2], "prior", 0, 0, float("nan")), a, b)
    assert guided is not None
    assert guided.method == "sift, guided by the prior"
    assert corner_error(guided.homography, true, shape) < 1.0
    # through register(): the priors as frames.json gives them (to the reference, frame 0)
    priors = [np.eye(3), np.linalg.inv(off)]
    reg = register([a, b], reference=0, priors=priors, ecc=False)
    assert reg.pairs[0].method == "sift, guided by the prior"
    assert corner_error(np.linalg.inv(reg.to_reference[1]), true, shape) < 1.0
    plain = register([a, b], reference=0, priors=priors, ecc=False, guided_matching=False)
    assert plain.pairs[0].method == "prior"
    assert corner_error(np.linalg.inv(plain.to_reference[1]), true, shape) > 12.0


def overlap_error(h: np.ndarray, true: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance between ``h`` and ``true`` over 400 pixels of ``a`` that see the
    wall and land in ``b`` (a wide-baseline H's corner error says little: its corners may
    map far outside both images)."""
    seen_a = gray(a) > 0
    seen_b = cv2.warpPerspective(
        (gray(b) > 0).astype(np.uint8), true, a.shape[1::-1], flags=cv2.WARP_INVERSE_MAP
    )
    ys, xs = np.nonzero(seen_a & (seen_b > 0))
    pick = np.linspace(0, len(xs) - 1, 400).astype(int)
    pts = np.stack([xs[pick], ys[pick]], 1).reshape(-1, 1, 2).astype(np.float64)
    moved = cv2.perspectiveTransform(pts, h) - cv2.perspectiveTransform(pts, true)
    return float(np.linalg.norm(moved, axis=2).max())


@pytest.mark.parametrize(
    ("views", "method", "plain_off_px"),
    [
        # 6 m apart at 15° of tilt KLT tracks the views into each other, 3.8 px misaligned
        ({"apart_m": 6.0, "tilt_deg": 15.0}, "klt", 10.0),
        # from 6 m away the views 5 m apart match with SIFT
        ({"distance_m": 6.0}, "sift", 3.0),
    ],
)
def test_a_plain_match_across_a_wide_baseline_gives_way_to_the_guided_one(
    views: dict[str, float], method: str, plain_off_px: float
) -> None:
    """A pair KLT or SIFT does register between two guards, but pixels off over its overlap
    (16 px, 5 px): with the priors the guided match replaces it, within half a pixel."""
    a, b, true = two_guards_views(**views)
    plain = match_pair(a, brightness_matched(gray(b), gray(a)))
    assert plain.method == method
    assert overlap_error(plain.homography, true, a, b) > plain_off_px
    off = np.array([[1.0, 0.0, 10.0], [0.0, 1.0, -7.0], [0.0, 0.0, 1.0]]) @ true
    reg = register([a, b], reference=0, priors=[np.eye(3), np.linalg.inv(off)], ecc=False)
    assert reg.pairs[0].method == "sift, guided by the prior"
    assert overlap_error(np.linalg.inv(reg.to_reference[1]), true, a, b) < 0.5


def three_guards() -> list[np.ndarray]:
    """The true H (a → b, b → c, c → a) between three views of the wall y = 6 m from guards
    metres apart, looking at it 30–60° off its normal, the last one up at its top."""
    from facadebot.camera_geometry import Intrinsics, camera_pose, wall_to_image

    k = Intrinsics.from_fov(60.0, 46.8, 640, 480)
    start, end = np.array([0.0, 6.0]), np.array([20.0, 6.0])
    views = [(7.5, -30.0, 20.0), (12.5, 30.0, 25.0), (10.0, 0.0, 55.0)]
    w = [
        wall_to_image(
            k,
            camera_pose(x, 1.0, np.pi / 2, np.radians(p), np.radians(t), mount_height_m=0.6),
            start,
            end,
        )
        for x, p, t in views
    ]
    hs = [w[1] @ np.linalg.inv(w[0]), w[2] @ np.linalg.inv(w[1]), w[0] @ np.linalg.inv(w[2])]
    return [h / h[2, 2] for h in hs]


def fitted_pair(h: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``h`` as a pair registration measures it: fitted to 20 points of frame a that land in
    frame b, matched with 0.5 px of noise (good where they were, extrapolated elsewhere)."""
    pts = rng.uniform([0, 0], [639, 479], (4000, 2))
    p = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    xy = p[:, :2] / p[:, 2:3]
    inside = (p[:, 2] > 0) & (xy[:, 0] >= 0) & (xy[:, 0] < 640) & (xy[:, 1] >= 0)
    inside &= xy[:, 1] < 480
    src, dst = pts[inside][:20], xy[inside][:20] + rng.normal(0, 0.5, (20, 2))
    f, _ = cv2.findHomography(src, dst, 0)
    return np.asarray(f / f[2, 2])


def test_a_loop_across_a_wide_baseline_is_measured_where_the_three_views_see_the_wall() -> None:
    """Three pairs each measured within half a pixel where the frames see each other: at
    frame a's corners, where the pairs are extrapolated, the loop misses by more than its
    3 px tolerance; where all three frames see the wall it closes within a pixel."""
    from facadebot.mosaic import graph

    rng = np.random.default_rng(0)
    h_ab, h_bc, h_ca = (fitted_pair(h, rng) for h in three_guards())
    shape = (480, 640)
    corners = graph.corners_of(shape)
    at_corners = np.hypot(*(graph._apply(h_ca @ h_bc @ h_ab, corners) - corners).T).mean()
    assert at_corners > graph.LOOP_TOL_PX
    assert graph.loop_error_px(h_ab, h_bc, h_ca, shape) < 1.0
    assert graph.loop_error_px(*three_guards(), shape) < 1e-6


def test_mad_outliers_and_majority_filter() -> None:
    mad = np.zeros((30, 30), np.float32)
    mad[5:15, 5:15] = 100.0
    mad[20, 20] = 100.0  # a lone pixel the majority filter removes
    robust = Robust(np.zeros((30, 30, 3), np.float32), mad, np.full((30, 30), 5, np.int32))
    mask = outlier_mask(robust, threshold=50.0, majority_px=5)
    assert mask[10, 10]
    assert not mask[20, 20]
    assert mask[5:15, 5:15].mean() > 0.8
    with pytest.raises(InputError, match="odd"):
        majority_filter(mask, 4)


def periodic_texture() -> np.ndarray:
    tile = np.zeros((16, 16, 3), np.uint8)
    tile[:8, :8] = (200, 50, 50)
    tile[8:, 8:] = (50, 200, 50)
    tile[:8, 8:] = (50, 50, 200)
    return np.tile(tile, (8, 12, 1))


def test_the_noise_rule_leaves_a_clean_stack_alone_and_finds_an_occluder() -> None:
    rng = np.random.default_rng(3)
    base = rng.integers(40, 215, (60, 80, 3)).astype(np.float32)
    base = cv2.GaussianBlur(base, (0, 0), 2.0)  # a smooth texture
    frames = [
        np.clip(base + rng.normal(0, 2.0, base.shape), 0, 255).astype(np.uint8) for _ in range(9)
    ]
    eye = [np.eye(3)] * len(frames)
    canvas = canvas_for(eye, base.shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in eye]
    clean = median_mad(frames, to_canvas, canvas)
    assert not outlier_mask(clean).any()  # the shipped rule
    assert (
        outlier_mask(clean, quantile=0.6, gradient_px=0, majority_px=1).mean() > 0.15
    )  # a share, always
    for t in range(6):  # in 6 of 9 frames something different covers one block: the median fails
        frames[t][20:40, 20:50] = rng.integers(0, 255, 3)
    for t in range(3):  # in 3 of 9 another block: the median is right, nothing to flag
        frames[t][45:58, 5:25] = rng.integers(0, 255, 3)
    occluded = median_mad(frames, to_canvas, canvas)
    mask = outlier_mask(occluded)
    assert mask[22:38, 22:48].all()
    assert not mask[45:58, 5:25].any()
    assert not mask[:15, :].any()
    with pytest.raises(InputError, match="noise factor must be positive"):
        outlier_mask(clean, noise_factor=0.0)


def test_the_shipped_noise_rule_draws_its_line_where_the_config_says() -> None:
    """A canvas whose summed MAD is the noise level N almost everywhere, with blocks just
    above and just below the line ``[mosaic]`` draws: mad_noise_factor × N on flat median,
    plus mad_gradient_px × |∇I| on a ramp. Each block must fall on its side of the line."""
    cfg = MosaicSection()
    assert outlier_mask.__kwdefaults__["noise_factor"] == cfg.mad_noise_factor
    assert outlier_mask.__kwdefaults__["gradient_px"] == cfg.mad_gradient_px
    h, w, noise = 40, 320, 10.0
    median = np.full((h, w, 3), 120.0, np.float32)
    slope = 2.0  # grey levels per px in each channel: |∇I| = 3 × slope summed over channels
    median[:, 200:260] += slope * np.arange(60, dtype=np.float32)[None, :, None]
    mad = np.full((h, w), noise, np.float32)
    line = cfg.mad_noise_factor * noise
    mad[:, 20:60] = 1.05 * line  # flat, just above
    mad[:, 80:120] = 0.95 * line  # flat, just below
    ramp = cfg.mad_gradient_px * 3 * slope
    mad[:20, 200:260] = line + 1.05 * ramp  # on the ramp, just above the raised line
    mad[20:, 200:260] = line + 0.95 * ramp  # just below it
    robust = Robust(median, mad, np.full((h, w), 9, np.int32))
    mask = outlier_mask(robust)
    assert mask[5:35, 25:55].all()
    assert not mask[:, 80:120].any()
    assert mask[3:17, 205:255].all()
    assert not mask[23:, 205:255].any()
    assert not mask[:, 130:190].any()
    # Without the gradient term both ramp blocks would be outliers.
    assert outlier_mask(robust, gradient_px=0.0)[23:37, 205:255].all()


def test_the_gradient_term_spares_misregistered_edges() -> None:
    edge = np.zeros((40, 60, 3), np.float32)
    edge[:, 30:] = 200
    edge = cv2.GaussianBlur(edge, (0, 0), 1.5).astype(np.uint8)  # an edge as a lens draws it
    frames = [np.roll(edge, s, axis=1) for s in (-1, 1, -1, 0, 1, -1, 1)]  # ±1 px misregistered
    eye = [np.eye(3)] * len(frames)
    canvas = canvas_for(eye, edge.shape)
    robust = median_mad(frames, [canvas.frame_to_canvas(h) for h in eye], canvas)
    robust.mad[:] += 1.0  # a noise floor
    assert outlier_mask(robust, noise_factor=1.5, gradient_px=0.0, majority_px=1)[:, 28:32].any()
    assert not outlier_mask(robust, noise_factor=1.5, gradient_px=1.0, majority_px=1).any()


def test_exposure_gains_are_recovered_and_applied() -> None:
    from facadebot.mosaic.exposure import apply_gains, exposure_gains

    seq = render_sequence(SequenceSpec(seed=5, exposure_jitter=0.0, noise_sigma=0.5))
    truth = np.linspace(0.85, 1.15, len(seq.frames))
    frames = [
        np.clip(f.astype(np.float32) * g, 0, 255).astype(np.uint8)
        for f, g in zip(seq.frames, truth, strict=True)
    ]
    canvas = canvas_for(seq.to_reference, frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in seq.to_reference]
    gains = exposure_gains(frames, to_canvas, canvas, seq.reference)
    expected = truth[seq.reference] / truth  # back to the reference frame's exposure
    np.testing.assert_allclose(gains, np.repeat(expected[:, None], 3, axis=1), rtol=0.02)
    assert gains[seq.reference].tolist() == [1.0, 1.0, 1.0]
    fixed = apply_gains(frames, gains)
    assert fixed[0].dtype == np.uint8
    ratio = fixed[0].astype(float).mean() / frames[seq.reference].astype(float).mean()
    assert ratio == pytest.approx(seq.frames[0].mean() / seq.frames[seq.reference].mean(), rel=0.03)


def test_exposure_gains_ignore_an_occluder_that_covers_most_of_an_overlap() -> None:
    """The simulated mission's 74 m wall: its reference view was mostly a near tree, and the
    median ratio over its overlaps — tree in one frame, wall in the other — gave half the
    wall gains of 0.39 / 0.81 / 0.25 (blue, green, red): a green mosaic. Samples whose colour
    differs between the two frames are no exposure change and are left out."""
    from facadebot.mosaic.exposure import exposure_gains

    seq = render_sequence(SequenceSpec(seed=5, exposure_jitter=0.0, noise_sigma=0.5))
    truth = np.linspace(0.85, 1.15, len(seq.frames))
    frames = [
        np.clip(f.astype(np.float32) * g, 0, 255).astype(np.uint8)
        for f, g in zip(seq.frames, truth, strict=True)
    ]
    ref = seq.reference
    cols = frames[ref].shape[1]
    frames[ref][:, : int(0.7 * cols)] = (30, 150, 40)  # a tree across 70 % of the view
    canvas = canvas_for(seq.to_reference, frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in seq.to_reference]
    gains = exposure_gains(frames, to_canvas, canvas, ref)
    expected = truth[ref] / truth
    np.testing.assert_allclose(gains, np.repeat(expected[:, None], 3, axis=1), rtol=0.02)


def test_a_sequence_without_occluders_is_clean() -> None:
    seq = render_sequence(SequenceSpec(seed=2, occluders=False, n_frames=5))
    assert not any(m.any() for m in seq.occluder_masks)
    assert seq.meta["occluders"] == []


def test_a_facade_without_occluders_comes_back_exactly_as_its_median() -> None:
    """README: occlusion removal leaves a clean wall alone. A CMP facade rendered without
    occluders (the bench's first texture and seed): nothing flagged, the mosaic is the median
    to the last grey level."""
    texture = cv2.imread(str(require_data("images", "cmp_facade", "cmp_b0005.jpg")))
    seq = render_sequence(SequenceSpec(seed=1, occluders=False), texture)
    result = build_mosaic(seq.frames, MosaicSection())
    assert not result.outliers.any()
    median = np.clip(result.robust.median, 0, 255).astype(np.uint8)
    assert np.array_equal(result.mosaic, median)
    assert np.array_equal(result.stage1, median)
    assert result.inpaint.steps == 0


def test_a_procedural_facade_without_occluders_is_left_alone_but_for_a_few_pixels() -> None:
    """On the procedural facade (sharp synthetic brick edges) a handful of pixels pass the
    threshold; the mosaic equals the median everywhere but a patch around them."""
    seq = render_sequence(SequenceSpec(seed=2, occluders=False, n_frames=9))
    result = build_mosaic(seq.frames, MosaicSection())
    seen = result.robust.count > 0
    assert result.outliers.sum() <= 1e-4 * seen.sum()
    near = cv2.dilate(result.outliers.astype(np.uint8), np.ones((23, 23), np.uint8)) > 0
    median = np.clip(result.robust.median, 0, 255).astype(np.uint8)
    assert np.array_equal(result.mosaic[~near], median[~near])


def test_cpt_fills_a_hole_in_a_periodic_texture_with_that_texture() -> None:
    img = periodic_texture()
    hole = np.zeros(img.shape[:2], bool)
    hole[40:70, 60:100] = True
    damaged = img.copy()
    damaged[hole] = 0
    result = cpt_inpaint(damaged, hole, patch=9, radius=80)
    err = np.abs(result.image[hole] - img[hole].astype(np.float32)).mean()
    assert err < 10.0  # the texture continues (0 would be perfect; a flat fill is ~ 80)
    assert not np.any(result.image[~hole] != damaged[~hole])
    assert result.steps > 0


def test_the_next_front_pixel_is_the_whole_canvas_argmax() -> None:
    """The per-stripe search returns what an argmax over the whole priority map would, ties
    (flat texture: equal priorities) and a height that is no multiple of a stripe included."""
    from facadebot.mosaic.inpaint import _Fill

    rng = np.random.default_rng(5)
    image = np.full((61, 47, 3), 120.0, np.float32)
    image[:, ::6] = 30.0  # stripes: some equal priorities, some not
    target = np.zeros((61, 47), bool)
    target[10:50, 8:40] = rng.random((40, 32)) < 0.7
    fill = _Fill(image, target, 5, None, None)
    for _ in range(200):
        expected = np.argmax(fill.priority[:61])
        got = fill.next_front()
        if fill.priority.flat[expected] < 0:
            assert got is None
            break
        assert got == divmod(int(expected), 47)
        fill.wait(*got)


def test_timeline_stage_one_recovers_a_region_one_frame_saw_clean() -> None:
    img = periodic_texture().astype(np.float32)
    hole = np.zeros(img.shape[:2], bool)
    hole[40:60, 60:90] = True
    occluded = img.copy()
    occluded[hole] = (0, 255, 255)
    samples = np.stack([occluded, img, occluded])  # frame 1 saw the wall clean
    valid = np.ones(samples.shape[:3], bool)
    p_back = np.stack(
        [np.zeros(img.shape[:2]), np.ones(img.shape[:2]), np.zeros(img.shape[:2])]
    ).astype(np.float32)

    def timeline(y0: int, y1: int, x0: int, x1: int):
        return samples[:, y0:y1, x0:x1], valid[:, y0:y1, x0:x1], p_back[:, y0:y1, x0:x1]

    result = timeline_inpaint(occluded, hole, timeline, tau_back=0.5, patch=11)
    np.testing.assert_array_equal(result.image[hole], img[hole])
    assert result.steps == 0
    assert result.waiting == 0
    assert result.timeline_steps > 0


def test_timeline_patches_below_tau_wait_for_stage_two() -> None:
    img = periodic_texture().astype(np.float32)
    hole = np.zeros(img.shape[:2], bool)
    hole[40:60, 60:90] = True
    samples = img[None].copy()
    samples[0][hole] = 0.0

    def timeline(y0: int, y1: int, x0: int, x1: int):
        return (
            samples[:, y0:y1, x0:x1],
            np.ones((1, y1 - y0, x1 - x0), bool),
            np.full((1, y1 - y0, x1 - x0), 0.1, np.float32),
        )

    result = timeline_inpaint(samples[0], hole, timeline, tau_back=0.5, patch=9)
    assert result.timeline_steps == 0
    assert result.waiting == int(hole.sum())
    assert result.steps > 0


def untrusted_timeline(img: np.ndarray):  # type: ignore[no-untyped-def]
    """A one-frame timeline of ``img`` whose every sample is unlikely background (0.1): stage 1
    trusts none of it, so every hole pixel waits for stage 2."""

    def timeline(y0: int, y1: int, x0: int, x1: int):  # type: ignore[no-untyped-def]
        return (
            img[None, y0:y1, x0:x1],
            np.ones((1, y1 - y0, x1 - x0), bool),
            np.full((1, y1 - y0, x1 - x0), 0.1, np.float32),
        )

    return timeline


def test_stage_two_stops_at_its_step_budget_and_says_how_much_it_left() -> None:
    img = periodic_texture().astype(np.float32)
    hole = np.zeros(img.shape[:2], bool)
    hole[40:60, 60:90] = True

    timeline = untrusted_timeline(img)
    marked = img.copy()
    marked[hole] = 7.0
    full = timeline_inpaint(marked, hole, timeline, tau_back=0.5, patch=9)
    assert full.unfilled == 0
    assert full.steps > 3
    capped = timeline_inpaint(marked, hole, timeline, tau_back=0.5, patch=9, max_steps=3)
    assert capped.steps == 3
    assert 0 < capped.unfilled < int(hole.sum())
    assert int((capped.image[hole] == 7.0).all(axis=-1).sum()) == capped.unfilled  # as it came


def test_waiting_pixels_in_keep_stay_as_they_are() -> None:
    img = periodic_texture().astype(np.float32)
    hole = np.zeros(img.shape[:2], bool)
    hole[40:60, 60:90] = True
    keep = np.zeros_like(hole)
    keep[40:60, 60:75] = True  # the left half looks like background: it stays

    timeline = untrusted_timeline(img)
    marked = img.copy()
    marked[hole] = 7.0
    result = timeline_inpaint(marked, hole, timeline, tau_back=0.5, patch=9, keep=keep)
    assert result.kept == int(keep.sum())
    assert np.all(result.image[keep] == 7.0)  # left as it came
    assert np.all(result.image[hole & ~keep] != 7.0)  # the rest rebuilt by stage 2
    assert result.steps > 0


def test_saturated_samples_stay_saturated_under_a_gain() -> None:
    from facadebot.mosaic.exposure import apply_gains

    frame = np.array([[[255, 255, 255], [100, 100, 100]]], np.uint8)
    (out,) = apply_gains([frame], np.array([[0.8, 0.8, 0.8]]))
    assert out[0, 0].tolist() == [255, 255, 255]  # an overexposed sky is still white
    assert out[0, 1].tolist() == [80, 80, 80]


def test_appearance_extension_takes_a_crown_not_a_roof() -> None:
    from types import SimpleNamespace

    from facadebot.mosaic.background import BINS, _bin, extend_with_appearance

    median = np.full((80, 120, 3), 200.0, np.float32)  # background: light grey
    median[10:30, 10:30] = (40, 140, 40)  # a crown: green, low MAD inside
    median[40:80, 40:120] = (40, 140, 40)  # a large green roof, far bigger than what touches it
    outliers = np.zeros((80, 120), bool)
    outliers[5:35, 5:35] = True
    outliers[10:30, 10:30] = False  # the crown's ring of MAD outliers (its moving edge), 500 px
    outliers[38:40, 60:63] = True  # a few raindrops at the roof's edge
    p_app = np.ones(BINS**3, np.float32)
    p_app[_bin(np.array([[40, 140, 40]]))] = 0.05  # green is the foreground's colour
    robust = Robust(median, np.zeros((80, 120), np.float32), np.ones((80, 120), np.int32))
    grown = extend_with_appearance(SimpleNamespace(p_app=p_app), robust, outliers)  # type: ignore[arg-type]
    assert grown[15:25, 15:25].all()  # the crown joined its ring
    assert not grown[50:70, 50:110].any()  # the roof did not
    assert (grown & ~outliers).sum() == 400
    outliers[5:8, 5:35] = outliers[32:35, 5:35] = False  # a thinner ring: 320 px < the crown
    assert not extend_with_appearance(SimpleNamespace(p_app=p_app), robust, outliers)[
        15:25, 15:25
    ].any()  # type: ignore[arg-type]


def test_cli_mosaic_outputs_and_schema(cli, tmp_path: Path) -> None:
    seq_dir = tmp_path / "seq"
    assert cli("sim", "sequence", "-o", seq_dir, "--frames", "9", "--seed", "2").code == 0
    meta = json.loads((seq_dir / "frames" / "frames.json").read_text())
    assert len(meta["frames"]) == 9
    assert meta["reference"] == 4
    out = tmp_path / "mosaic"
    result = cli("mosaic", seq_dir / "frames", "-o", out, "--json")
    assert result.code == 0, result.err
    printed = json.loads(result.out)
    assert set(printed) >= {"canvas", "reference", "dropped_frames", "warnings"}
    assert printed["dropped_frames"] == []
    for name in (
        "median.png",
        "mad.png",
        "outliers.png",
        "stage1.png",
        "mosaic.png",
        "provenance.png",
        "provenance_codes.png",
        "confidence.png",
    ):
        assert cv2.imread(str(out / name)) is not None
    summary = json.loads((out / "mosaic.json").read_text())
    assert summary["reference"]["index"] == 4
    assert len(summary["frames"]) == 9
    assert np.array(summary["frames"][0]["to_canvas"]).shape == (3, 3)
    assert {"registration", "median_mad", "inpainting", "total"} <= set(summary["timings_s"])
    # The outliers against the simulator's true occluder masks, in the canvas: every flagged
    # pixel is one that some frame saw occluded, and nearly all of what most frames saw
    # occluded (where the median is wrong) is flagged.
    outliers = cv2.imread(str(out / "outliers.png"), cv2.IMREAD_GRAYSCALE) > 0
    covered = np.zeros(outliers.shape, np.float32)
    seen = np.zeros(outliers.shape, np.float32)
    size = (outliers.shape[1], outliers.shape[0])
    for frame in summary["frames"]:
        mask_file = frame["file"].replace("frame_", "mask_")
        mask = cv2.imread(str(seq_dir / "masks" / mask_file), cv2.IMREAD_GRAYSCALE)
        h = np.array(frame["to_canvas"])
        covered += cv2.warpPerspective(
            (mask > 0).astype(np.float32), h, size, flags=cv2.INTER_NEAREST
        )
        seen += cv2.warpPerspective(
            np.ones_like(mask, np.float32), h, size, flags=cv2.INTER_NEAREST
        )
    majority = (seen > 0) & (covered > seen / 2)
    assert (outliers & (covered > 0)).sum() >= 0.99 * outliers.sum()
    assert (outliers & majority).sum() >= 0.95 * majority.sum()
    assert summary["outlier_fraction"] == pytest.approx(outliers[seen > 0].mean(), abs=0.01)
    assert len(summary["frames"][0]["exposure_gain"]) == 3
    assert len(summary["pairs"]) == 8
    assert all(0.0 <= p["misalignment_px"] < 1.0 for p in summary["pairs"])
    graph = summary["registration_graph"]  # the joint registration's pairs, each checked
    assert len(graph["pairs"]) > 8
    assert graph["rejected"] == sum(p["rejected"] is not None for p in graph["pairs"])
    assert {"chain", "loops_passed", "loops_failed", "worst_loop_px", "fit_residual_px"} <= set(
        graph["pairs"][0]
    )
    assert sum(p["chain"] for p in graph["pairs"]) >= 8
    assert all(p["fit_residual_px"] < 3.0 for p in graph["pairs"] if p["rejected"] is None)
    # The simulator's frames.json carries the true homographies: ours against them.
    assert summary["frames_json"] == str(seq_dir / "frames" / "frames.json")
    assert all(f["metadata_error_px"] < 0.5 for f in summary["frames"])
    assert summary["frames"][4]["metadata_error_px"] == 0.0
    assert set(summary["frames"][0]["meta"]) >= {"pose", "to_reference"}
    assert isinstance(summary["warnings"], list)
    assert summary["inpainting"]["kept_median_px"] >= 0
    mosaic = cv2.imread(str(out / "mosaic.png"))
    assert mosaic.shape[:2] == (summary["canvas"]["height"], summary["canvas"]["width"])
    # Provenance: one documented code a pixel, its counts in mosaic.json; the pixels said to
    # show the median show it, the ones said to be invented are not trusted at all.
    codes = cv2.imread(str(out / "provenance_codes.png"), cv2.IMREAD_UNCHANGED)
    assert codes.shape == mosaic.shape[:2]
    assert codes.dtype == np.uint8
    assert set(np.unique(codes)) <= {int(p) for p in Provenance}
    classes = summary["provenance"]["classes"]
    assert sum(c["px"] for c in classes.values()) == codes.size
    assert all(classes[p.name.lower()]["px"] == int((codes == p).sum()) for p in Provenance)
    # The far tree's core is rebuilt from the procedural facade's window lattice, and says so.
    assert classes["lattice"]["px"] > 0
    assert summary["lattice"]["found"]
    assert summary["inpainting"]["lattice_copied_px"] > 0
    assert classes["median"]["fraction_of_seen"] > 0.5
    median = cv2.imread(str(out / "median.png"))
    shows_median = np.isin(codes, [int(p) for p in SHOWS_MEDIAN])
    assert np.array_equal(mosaic[shows_median], median[shows_median])
    cpt_px = codes == Provenance.CPT
    assert not cpt_px.any() or not np.array_equal(mosaic[cpt_px], median[cpt_px])
    lattice_px = codes == Provenance.LATTICE
    assert not np.array_equal(mosaic[lattice_px], median[lattice_px])
    assert np.all(mosaic[codes == Provenance.OUTSIDE] == 0)  # what no frame saw is black
    picture = cv2.imread(str(out / "provenance.png"))
    legend = summary["provenance"]["legend_px"]
    assert picture.shape[:2] == (codes.shape[0] + legend, codes.shape[1])
    confidence = cv2.imread(str(out / "confidence.png"), cv2.IMREAD_UNCHANGED)
    assert confidence.shape == codes.shape
    assert confidence.dtype == np.uint8
    assert np.all(confidence[codes == Provenance.CPT] == 0)
    assert np.all(confidence[lattice_px] <= round(255 * LATTICE_WEIGHT))  # the repeats' word
    assert np.all(confidence[codes == Provenance.OUTSIDE] == 0)
    assert np.median(confidence[codes == Provenance.MEDIAN]) > 150
    assert summary["confidence"]["mean_over_seen"] == pytest.approx(
        confidence[codes != Provenance.OUTSIDE].mean() / 255, abs=0.01
    )
    kinds = ("cpt", "lattice", "lattice+cpt", "timeline")
    assert all(r["kind"] in kinds for r in summary["provenance"]["regions"])


def test_cli_mosaic_follows_frames_json(cli, tmp_path: Path) -> None:
    seq_dir = tmp_path / "seq"
    assert cli("sim", "sequence", "-o", seq_dir, "--frames", "7", "--seed", "3").code == 0
    frames = seq_dir / "frames"
    meta = json.loads((frames / "frames.json").read_text())
    # Five of the seven, last to first, the second of them the reference, a note on each.
    listed = [dict(e, note=f"shot {k}") for k, e in enumerate(meta["frames"][1:6])][::-1]
    (frames / "frames.json").write_text(json.dumps({"frames": listed, "reference": 1}))
    out = tmp_path / "mosaic"
    assert cli("mosaic", frames, "-o", out).code == 0
    summary = json.loads((out / "mosaic.json").read_text())
    assert [f["file"] for f in summary["frames"]] == [e["file"] for e in listed]
    assert summary["reference"] == {"index": 1, "file": listed[1]["file"]}
    assert [f["meta"]["note"] for f in summary["frames"]] == [f"shot {k}" for k in (4, 3, 2, 1, 0)]
    # The listed homographies are to the simulator's reference, not this one: not compared.
    assert all(f["metadata_error_px"] is None for f in summary["frames"])
    # A corrupt frame before the reference is skipped; the reference stays the one named.
    (frames / listed[0]["file"]).write_bytes(b"garbage")
    assert cli("mosaic", frames, "-o", out).code == 0
    summary = json.loads((out / "mosaic.json").read_text())
    assert summary["reference"] == {"index": 0, "file": listed[1]["file"]}
    (frames / listed[1]["file"]).write_bytes(b"garbage")
    result = cli("mosaic", frames, "-o", out)
    assert result.code == 2
    assert "the reference frame named in" in result.err


def test_cli_mosaic_builds_on_the_canvas_frames_json_gives(cli, tmp_path: Path) -> None:
    """frames.json's canvas: the reference's pixels at half scale, bounded to a window of
    it — the mosaic is that window, at the scale given, and the reference's to_canvas is the
    rectification (then the window's offset)."""
    seq_dir = tmp_path / "seq"
    assert cli("sim", "sequence", "-o", seq_dir, "--frames", "5", "--seed", "3").code == 0
    frames = seq_dir / "frames"
    meta = json.loads((frames / "frames.json").read_text())
    meta["reference"] = 2
    half = [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]]
    meta["canvas"] = {"from_reference": half, "bounds_px": [10, 5, 150, 100], "m_per_px": 0.04}
    (frames / "frames.json").write_text(json.dumps(meta))
    out = tmp_path / "mosaic"
    result = cli("mosaic", frames, "-o", out)
    assert result.code == 0, result.err
    summary = json.loads((out / "mosaic.json").read_text())
    assert (summary["canvas"]["width"], summary["canvas"]["height"]) == (140, 95)
    assert summary["canvas"]["m_per_px"] == 0.04
    ref = summary["frames"][summary["reference"]["index"]]
    np.testing.assert_allclose(ref["to_canvas"], [[0.5, 0, -10], [0, 0.5, -5], [0, 0, 1]])
    assert cv2.imread(str(out / "mosaic.png")).shape[:2] == (95, 140)


def test_cli_mosaic_leaves_out_a_frame_it_cannot_register(cli, tmp_path: Path) -> None:
    seq_dir = tmp_path / "seq"
    assert cli("sim", "sequence", "-o", seq_dir, "--frames", "11", "--seed", "4").code == 0
    frames = seq_dir / "frames"
    (frames / "frames.json").unlink()
    cv2.imwrite(str(frames / "frame_002.png"), np.full((240, 360, 3), 128, np.uint8))
    out = tmp_path / "mosaic"
    result = cli("mosaic", frames, "-o", out)
    assert result.code == 0, result.err
    assert "10 frames (of 11)" in result.out
    summary = json.loads((out / "mosaic.json").read_text())
    assert [d["file"] for d in summary["dropped_frames"]] == ["frame_002.png"]
    assert len(summary["frames"]) == 10
    assert summary["reference"]["file"] == "frame_005.png"  # ⌈10/2⌉ of the ten used
    assert ["frame_001.png", "frame_003.png"] in [p["files"] for p in summary["pairs"]]
    assert any(w.startswith("frame_002.png: left out of the mosaic") for w in summary["warnings"])
    assert "frame_002.png: left out of the mosaic" in result.err


def test_frames_json_gives_each_priors_covariance_where_it_has_one(tmp_path: Path) -> None:
    """``to_reference_cov_px2``: read per frame (None where a frame has none; None for the
    set where no frame has one)."""
    from facadebot.mosaic.frames import read_frames

    for name in ("a.png", "b.png"):
        cv2.imwrite(str(tmp_path / name), np.zeros((40, 60, 3), np.uint8))
    eye = [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    doc = {
        "frames": [
            {"file": "a.png", "to_reference": eye, "to_reference_cov_px2": [[64, 3], [3, 49.5]]},
            {"file": "b.png", "to_reference": eye},
        ]
    }
    (tmp_path / "frames.json").write_text(json.dumps(doc))
    covs = read_frames(tmp_path).prior_covariances()
    assert covs is not None
    assert covs[1] is None
    np.testing.assert_array_equal(covs[0], [[64.0, 3.0], [3.0, 49.5]])
    del doc["frames"][0]["to_reference_cov_px2"]
    (tmp_path / "frames.json").write_text(json.dumps(doc))
    assert read_frames(tmp_path).prior_covariances() is None


def test_frames_json_says_where_each_frame_was_seen_from(tmp_path: Path) -> None:
    """``viewpoint_m``, else the worker's ``capture.pose`` (the robot's x, y); None where a
    frame says neither, and None for the set where none does."""
    from facadebot.mosaic.frames import read_frames

    for name in ("a.png", "b.png", "c.png"):
        cv2.imwrite(str(tmp_path / name), np.zeros((40, 60, 3), np.uint8))
    doc = {
        "frames": [
            {"file": "a.png", "viewpoint_m": [1.5, -2, 0.5]},
            {"file": "b.png", "capture": {"pose": {"x_m": 3.0, "y_m": 4.0, "yaw_rad": 0.1}}},
            {"file": "c.png"},
        ]
    }
    (tmp_path / "frames.json").write_text(json.dumps(doc))
    assert read_frames(tmp_path).viewpoints() == [(1.5, -2.0), (3.0, 4.0), None]
    (tmp_path / "frames.json").write_text(
        json.dumps({"frames": [{"file": "a.png"}, {"file": "c.png"}]})
    )
    assert read_frames(tmp_path).viewpoints() is None


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "{not json",
            "frames.json: not JSON (Expecting property name enclosed in double quotes at line 1 column 2)",
        ),
        ('{"frames": []}', 'needs an object with a non-empty "frames" list'),
        ('{"frames": [{"file": "a.png"}, {"name": "b.png"}]}', 'frames[1] needs "file"'),
        ('{"frames": [{"file": "../a.png"}]}', 'frames[0] needs "file"'),
        ('{"frames": [{"file": "a.png"}, {"file": "a.png"}]}', "frames[1]: a.png is listed twice"),
        ('{"frames": [{"file": "a.png"}, {"file": "c.png"}]}', "c.png does not exist"),
        (
            '{"frames": [{"file": "a.png"}, {"file": "b.png"}], "reference": 2}',
            "reference must be the index of one of its 2 frames (got 2)",
        ),
        (
            '{"frames": [{"file": "a.png", "to_reference": [[1, 0], [0, 1]]}]}',
            "frames[0].to_reference must be a 3 × 3 matrix",
        ),
        (
            '{"frames": [{"file": "a.png", "viewpoint_m": [1, "x"]}]}',
            "frames[0].viewpoint_m must be [x, y] or [x, y, z] in metres",
        ),
        (
            '{"frames": [{"file": "a.png", "to_reference_cov_px2": [[1, 2], [2, 1]]}]}',
            "frames[0].to_reference_cov_px2 must be a symmetric, positive definite 2 × 2",
        ),
        (
            '{"frames": [{"file": "a.png"}, {"file": "b.png", "to_reference_cov_px2": '
            "[[4, 1], [0, 4]]}]}",
            "frames[1].to_reference_cov_px2 must be a symmetric, positive definite 2 × 2",
        ),
        (
            '{"frames": [{"file": "a.png"}, {"file": "b.png"}], "reference": 0, "canvas": [1]}',
            'canvas needs "from_reference" (3 × 3), "bounds_px"',
        ),
        (
            '{"frames": [{"file": "a.png"}, {"file": "b.png"}], "reference": 0, "canvas": '
            '{"from_reference": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "bounds_px": [0, 0, 0, 9], '
            '"m_per_px": 0.01}}',
            "canvas: from_reference must be an invertible 3 × 3 matrix, bounds_px x0 < x1",
        ),
    ],
)
def test_cli_mosaic_bad_frames_json(cli, tmp_path: Path, text: str, message: str) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    for name in ("a.png", "b.png"):
        cv2.imwrite(str(frames / name), np.zeros((40, 60, 3), np.uint8))
    (frames / "frames.json").write_text(text)
    result = cli("mosaic", frames, "-o", tmp_path / "out")
    assert result.code == 2
    assert message in result.err


def test_any_frames_json_is_read_or_refused_clearly(tmp_path: Path) -> None:
    """Whatever JSON a frames.json holds, reading the folder gives frames or an InputError
    naming frames.json — never another exception."""
    from hypothesis import given
    from hypothesis import strategies as st

    from facadebot.mosaic.frames import read_frames

    frames = tmp_path / "frames"
    frames.mkdir()
    for name in ("a.png", "b.png", "c.png"):
        cv2.imwrite(str(frames / name), np.zeros((20, 30, 3), np.uint8))
    scalars = st.none() | st.booleans() | st.integers(-3, 5) | st.floats(allow_nan=True)
    names = st.sampled_from(["a.png", "b.png", "c.png", "", "x.png", "../a.png", "a"])
    json_values = st.recursive(
        scalars | names,
        lambda inner: (
            st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=3), inner, max_size=3)
        ),
        max_leaves=12,
    )
    entry = st.fixed_dictionaries(
        {"file": names | json_values},
        optional={"to_reference": json_values, "pose": json_values},
    )
    doc = (
        st.fixed_dictionaries(
            {"frames": st.lists(entry, max_size=4) | json_values},
            optional={
                "reference": json_values,
                "canvas": json_values
                | st.fixed_dictionaries(
                    {"from_reference": json_values, "bounds_px": json_values},
                    optional={"m_per_px": json_values},
                ),
            },
        )
        | json_values
    )

    @given(doc)
    def check(value: object) -> None:
        (frames / "frames.json").write_text(json.dumps(value))
        try:
            got = read_frames(frames)
        except InputError as err:
            message = str(err)
        else:
            assert 2 <= len(got.frames) == len(got.names) == len(got.meta)
            return
        assert "frames" in message

    check()
    (frames / "frames.json").write_bytes(b"\xff\xfe not text")
    with pytest.raises(InputError, match=r"frames\.json: unreadable"):
        read_frames(frames)


def test_cli_mosaic_bad_input(cli, tmp_path: Path) -> None:
    frames = tmp_path / "frames"
    frames.mkdir()
    cv2.imwrite(str(frames / "a.png"), np.zeros((40, 60, 3), np.uint8))
    (frames / "b.png").write_bytes(b"not a png")
    result = cli("mosaic", frames, "-o", tmp_path / "out")
    assert result.code == 2
    assert "1 readable frame(s) (2 image files)" in result.err
    cv2.imwrite(str(frames / "c.png"), np.zeros((50, 60, 3), np.uint8))
    result = cli("mosaic", frames, "-o", tmp_path / "out")
    assert result.code == 2
    assert "frames differ in size" in result.err
    (frames / "c.png").unlink()
    cv2.imwrite(str(frames / "c.png"), np.full((40, 60, 3), 90, np.uint8))
    result = cli("mosaic", frames, "-o", tmp_path / "out")
    assert result.code == 2
    assert "could not be registered" in result.err
    assert cli("mosaic", tmp_path / "nothing", "-o", tmp_path / "out").code == 2


def test_nan_median_matches_numpy() -> None:
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from facadebot.mosaic.canvas import nan_median_last

    @settings(max_examples=200, deadline=None)
    @given(st.lists(st.one_of(st.none(), st.floats(-1e3, 1e3, width=32)), min_size=1, max_size=9))
    def check(values: list[float | None]) -> None:
        row = np.array([np.nan if v is None else v for v in values], np.float32)[None, :]
        ours = nan_median_last(row)[0]
        if np.isnan(row).all():
            assert np.isnan(ours)
        else:
            assert ours == pytest.approx(float(np.nanmedian(row)), rel=1e-6, abs=1e-6)

    check()


def test_frames_placed_only_loosely_are_warned_about_once_per_view() -> None:
    """The frames of a burst share their view's σ: one warning names them all; a frame
    within PLACEMENT_WARN_PX is not named."""
    from facadebot.mosaic.outputs import _placement_warnings

    names = [f"f{i}.jpg" for i in range(6)]
    sigma = {0: 23.37, 1: 23.37, 2: 23.37, 3: 0.4, 4: 2.0, 5: 6.4}
    warnings = _placement_warnings(sigma, names)
    assert len(warnings) == 3
    assert warnings[0].startswith("f0.jpg, f1.jpg, f2.jpg: placed only to within ±23.4 px")
    assert "joins them to the reference" in warnings[0]
    assert warnings[1].startswith("f4.jpg: placed only to within ±2.0 px")
    assert "joins it to the reference" in warnings[1]
    assert warnings[2].startswith("f5.jpg: placed only to within ±6.4 px")
    assert not any("f3.jpg" in w for w in warnings)


def test_a_large_stage_two_rebuild_and_a_misaligned_pair_are_warned_about() -> None:
    from types import SimpleNamespace

    from facadebot.mosaic.outputs import mosaic_warnings

    count = np.ones((100, 100), np.int32)

    def result(
        waiting: int, kept: int, steps: int, *left_px: float, unfilled: int = 0
    ) -> SimpleNamespace:
        inpaint = SimpleNamespace(waiting=waiting, kept=kept, steps=steps, unfilled=unfilled)
        pairs = [
            SimpleNamespace(i=i, j=i + 1, misalignment_px=px, misalignment_patches=40)
            for i, px in enumerate(left_px)
        ]
        # What stage 2 synthesised (and the rebuild check left): the waiting pixels not kept.
        provenance = np.full(count.size, Provenance.MEDIAN, np.uint8)
        provenance[: waiting - kept if steps else 0] = Provenance.CPT
        return SimpleNamespace(
            robust=SimpleNamespace(count=count),
            inpaint=inpaint,
            registration=SimpleNamespace(pairs=pairs),
            provenance=provenance.reshape(count.shape),
        )

    assert mosaic_warnings(result(400, 0, 10, 0.2, float("nan"))) == []  # 4 %, aligned
    (warning,) = mosaic_warnings(result(1200, 100, 30))  # 11 % rebuilt
    assert "11.0 % of the canvas was rebuilt" in warning
    assert mosaic_warnings(result(1200, 1200, 0)) == []  # all kept as the median
    (warning,) = mosaic_warnings(result(0, 0, 0, 0.3, 1.7))
    assert warning.startswith("frames 1 and 2 still disagree by 1.7 px")
    (warning,) = mosaic_warnings(result(400, 0, 10, unfilled=250))  # budget reached
    assert warning.startswith("250 px kept the median: stage 2 reached its budget")


def _tree_in_bursts(
    wall: np.ndarray, spans: list[tuple[int, int]], rng: np.random.Generator
) -> tuple[list[np.ndarray], list[tuple[float, float]], Canvas, list[np.ndarray], Robust]:
    """A burst of three frames of ``wall`` from each of several places 6 m apart, a green
    tree over columns ``spans[k]`` from place k (rows 5–55); registered to the identity: the
    frames, their viewpoints, the canvas, each frame's canvas map and the timelines."""
    frames, viewpoints = [], []
    for place, (x0, x1) in enumerate(spans):
        for _ in range(3):
            f = wall.copy()
            f[5:55, x0:x1] = (40, 140, 40)
            frames.append(np.clip(f + rng.normal(0, 2, f.shape), 0, 255).astype(np.uint8))
            viewpoints.append((6.0 * place, 0.0))
    eye = [np.eye(3) for _ in frames]
    canvas = canvas_for(eye, frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(x) for x in eye]
    return frames, viewpoints, canvas, to_canvas, median_mad(frames, to_canvas, canvas)


def test_a_tree_still_within_each_burst_is_learnt_as_foreground_from_the_other_viewpoint() -> None:
    """A robot captures bursts from one place: within a burst a tree in front of the wall
    does not move, and against its neighbours in order it looks as still as the wall. Told
    where each frame was seen from (frames.json's pose), the model compares frames from
    different places, where the tree has moved with its parallax: its green is learnt as
    foreground, and the tree's core — in every frame, so not a MAD outlier — joins the target
    region by its colour (found on the simulated mission's near trees: the tree stayed)."""
    from facadebot.mosaic.background import BackgroundModel, _bin, extend_with_appearance

    rng = np.random.default_rng(7)
    h, w = 60, 240  # the wall much larger than the tree, as a facade is
    wall = np.empty((h, w, 3), np.uint8)
    wall[:] = (60, 120, 170)  # brown plaster (BGR)
    wall[:, ::12] = (40, 40, 40)  # joints
    # The tree, seen from two places.
    frames, viewpoints, canvas, to_canvas, robust = _tree_in_bursts(
        wall, [(20, 70), (60, 110)], rng
    )
    outliers = np.zeros((canvas.height, canvas.width), bool)
    outliers[5:55, 20:60] = outliers[5:55, 70:110] = True  # where the tree is in half the frames
    green = _bin(np.array([[40, 140, 40]], np.uint8))[0]
    in_order = BackgroundModel(frames, to_canvas, canvas, robust, outliers)
    placed = BackgroundModel(frames, to_canvas, canvas, robust, outliers, viewpoints=viewpoints)
    assert placed.parallax is not None
    assert set(placed.parallax[0]) == {3, 4}  # two frames of the other burst
    assert placed.p_app[green] < 0.25
    assert in_order.p_app[green] > placed.p_app[green] + 0.1
    core = (slice(10, 50), slice(62, 68))  # the tree in all six frames
    assert not outliers[core].any()
    assert extend_with_appearance(placed, robust, outliers)[core].all()


def test_a_crown_seen_past_from_one_standpoint_joins_the_target_though_larger_than_its_ring() -> (
    None
):
    """Two standpoints see a tree over the same stretch of wall (each a different part of it:
    it is green all over), a third sees the wall there: the median shows the tree, its MAD is
    low, and the outliers touching it are a thin band — far smaller than the crown, so by size
    alone it could be a roof. The third standpoint's frames saw past it (two likely-background
    samples agreeing with each other, not with the median): it joins the target region. A
    green roof every frame sees, touched by a speck, is seen past nowhere and stays (NE49's
    wall 1 on the simulated mission: 8.43 → 13.84 dB in its majority-occluded region)."""
    from facadebot.mosaic.background import BackgroundModel, _bin, extend_with_appearance
    from facadebot.mosaic.regions import Evidence, noise_level

    rng = np.random.default_rng(11)
    h, w = 60, 2400  # a long wall: the tree's green is a small share of what the median shows
    wall = np.empty((h, w, 3), np.uint8)
    wall[:] = (60, 120, 170)  # brown plaster (BGR)
    wall[:, ::12] = (40, 40, 40)  # joints
    wall[20:40, 700:780] = (40, 140, 40)  # a green roof, seen the same from everywhere
    frames, viewpoints, canvas, to_canvas, robust = _tree_in_bursts(
        wall, [(300, 420), (330, 450), (420, 540)], rng
    )
    outliers = np.zeros((canvas.height, canvas.width), bool)
    outliers[5:55, 300:330] = True  # the tree's edge one standpoint alone shows: 1500 px
    outliers[19, 740] = True  # a speck touching the roof
    model = BackgroundModel(frames, to_canvas, canvas, robust, outliers, viewpoints=viewpoints)
    assert model.p_app[_bin(np.array([[40, 140, 40]], np.uint8))[0]] < 0.25
    crown = (slice(8, 52), slice(335, 415))  # two standpoints show the tree, one the wall
    roof = (slice(22, 38), slice(705, 775))
    assert not outliers[crown].any()
    by_size = extend_with_appearance(model, robust, outliers)
    assert not by_size[crown].any()  # 4500 px against the 1500 it touches
    evidence = Evidence(model, noise_level(robust), 0.5)

    def seen_past(where: np.ndarray, box: tuple[int, int, int, int]) -> np.ndarray:
        return evidence.seen_past(robust.median, where, box)

    grown = extend_with_appearance(model, robust, outliers, seen_past=seen_past)
    assert grown[crown].all()
    assert not grown[roof].any()
    assert not extend_with_appearance(
        model, robust, outliers, seen_past=seen_past, min_seen_past=1.01
    )[crown].any()


def test_a_coarse_view_is_kept_on_the_wall_where_the_images_place_it() -> None:
    """On a wall-rectified canvas a frame whose pixels each cover 4–8 canvas pixels (a wall seen
    obliquely from afar: the one view from another standpoint of what a tree hides from the
    rest) stays where the joint fit places it within 3 px; placed by its pose prior, or only to
    ±10 px, or coarser than 8, it is left out, and the reason says which."""
    shape = (480, 640)
    ref = np.eye(3)

    def coarse(area: float) -> np.ndarray:
        return np.diag([np.sqrt(area), np.sqrt(area), 1.0])

    frames = [ref, coarse(5.0), coarse(5.0), coarse(5.0), coarse(9.0), coarse(2.0)]
    reg = Registration(
        0,
        frames,
        [],
        [False] * len(frames),
        [10, 11, 12, 13, 14, 15],
        placed_by_prior={12: "placed by its camera's pose prior"},
        placement_sigma_px={11: 1.2, 12: 1.0, 13: 10.0, 14: 0.5, 15: 20.0},
    )
    assert MAX_SCALE_RATIO < 5.0 < COARSE_KEEP_RATIO < 9.0
    kept = keep_in_scale(reg, shape, np.eye(3))
    assert kept.frames == [10, 11, 15]  # the reference, the placed coarse one, the fine one
    assert "by its pose prior" in kept.dropped[12]
    assert "only to ±10 px" in kept.dropped[13]
    assert "covers 9 canvas pixels" in kept.dropped[14]
    assert "placed" not in kept.dropped[14]
    assert 12 not in kept.placed_by_prior
    assert set(kept.placement_sigma_px) == {11, 15}
    # Unrectified (the reference's perspective), the limit is the reference's scale, both ways.
    assert keep_in_scale(reg, shape, None).frames == [10, 15]
