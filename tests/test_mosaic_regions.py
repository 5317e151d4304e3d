"""Mosaic provenance, confidence and the rebuild check (never worse than the median where the
median is right): the criterion on hand-made timelines, a rendered sequence with a recessed
bay beside a far tree, and the two real obstruction sequences against their reference."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from facadebot.config import MosaicSection
from facadebot.errors import InputError
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.provenance import (
    LATTICE_WEIGHT,
    Provenance,
    class_counts,
    confidence_map,
    provenance_picture,
)
from facadebot.mosaic.quality import psnr
from facadebot.mosaic.regions import SYNTHESISED, keep_plausible_rebuilds
from facadebot.sim.sequence import SequenceSpec, majority_occluded, render_sequence
from tests.conftest import require_data

H, W = 60, 80
NOISE_MAD = 2.0


def _scene(
    past: list[float],
    *,
    kind: Provenance = Provenance.CPT,
    grain: float = 0.5,
    occluder_p: float = 0.1,
) -> tuple[np.ndarray, ...]:
    """A 60 × 80 grey canvas whose median shows an occluder (200) over rows/cols 15:45, 20:60,
    rebuilt (``kind``) in its core 22:38, 28:52 with 90; the ring between core and occluder's
    edge is flagged and waiting. Frame t (one per entry of ``past``) sees the occluder
    everywhere but in the flagged ring and core, where it sees ``past[t]`` as likely
    background — or the occluder again, where ``past[t]`` is NaN. Five frames in all, the
    others seeing the occluder; each sample with Gaussian noise of σ ``grain``. The occluder's
    samples are background with likelihood ``occluder_p`` (0.9: as much the wall's colour as
    the wall, which the median then shows rightly)."""
    rng = np.random.default_rng(3)
    median = np.full((H, W, 1), 120.0, np.float32)
    median[15:45, 20:60] = 200.0
    how = np.full((H, W), Provenance.MEDIAN, np.uint8)
    how[15:45, 20:60] = Provenance.BACKGROUND_MEDIAN
    how[22:38, 28:52] = kind
    image = median.copy()
    image[22:38, 28:52] = 90.0
    frames = []
    for t in range(5):
        f = median.copy()
        if t < len(past) and np.isfinite(past[t]):
            f[15:45, 20:60] = past[t]
        frames.append(f + rng.normal(0, grain, f.shape).astype(np.float32))
    samples = np.stack(frames)
    valid = np.ones(samples.shape[:3], bool)
    p_back = np.where(np.abs(samples[..., 0] - 200.0) < 5, occluder_p, 0.9).astype(np.float32)
    count = np.full((H, W), 5, np.int32)
    mad = np.full((H, W), NOISE_MAD, np.float32)

    def timeline(y0: int, y1: int, x0: int, x1: int):  # type: ignore[no-untyped-def]
        return samples[:, y0:y1, x0:x1], valid[:, y0:y1, x0:x1], p_back[:, y0:y1, x0:x1]

    return image, how, median, count, mad, timeline


def _check(scene: tuple[np.ndarray, ...], min_evidence: float = 0.45):  # type: ignore[no-untyped-def]
    image, how, median, count, mad, timeline = scene
    return keep_plausible_rebuilds(
        image,
        how,
        median,
        count,
        mad,
        timeline,
        tau_back=0.5,
        min_evidence=min_evidence,
        ring_px=5,
    )


def test_a_region_two_frames_saw_past_in_agreement_keeps_its_rebuild() -> None:
    out, how, verdicts = _check(_scene([100.0, 100.0]))
    assert [v.kind for v in verdicts] == ["cpt"]
    assert verdicts[0].rebuilt
    assert verdicts[0].evidence > 0.9
    assert np.all(out[22:38, 28:52] == 90.0)
    assert np.all(how[22:38, 28:52] == Provenance.CPT)


def test_one_frame_or_two_that_disagree_are_no_evidence_and_the_median_comes_back() -> None:
    for past in ([100.0], [100.0, 30.0]):  # a refraction; a parallax sweep over texture
        scene = _scene(past)
        out, how, verdicts = _check(scene)
        assert not verdicts[0].rebuilt
        assert verdicts[0].evidence < 0.05
        assert np.all(out[22:38, 28:52] == 200.0)  # the median, exactly
        assert np.all(how[22:38, 28:52] == Provenance.KEPT_MEDIAN)
        assert np.all(scene[0][22:38, 28:52] == 90.0)  # the input untouched
        assert np.all(how[15:22] == scene[1][15:22])  # nothing else changed


def test_the_evidence_is_the_same_tile_by_tile(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small tiles (7 px, so a region's box is cut into dozens) give every verdict the whole
    box gives: each tile is grown by the patch's half-width."""
    import facadebot.mosaic.regions as regions

    # Grain that puts two samples' patch difference about at the limit (3 × the noise level
    # of 2): which pixels pass depends on every pixel of their patch.
    scene = _scene([100.0, 100.0, float("nan"), 100.0], grain=5.3)
    whole = _check(scene)
    assert 0.05 < whole[2][0].evidence < 0.95  # neither all nor nothing: the test can tell
    monkeypatch.setattr(regions, "TILE_PX", 7)
    tiled = _check(scene)
    assert [v.evidence for v in tiled[2]] == [v.evidence for v in whole[2]]
    assert np.array_equal(tiled[1], whole[1])


def test_a_recovered_region_needs_a_second_frame_that_saw_the_same() -> None:
    # The recovered value 90: frames 0 and 1 saw 90 there — corroborated, kept.
    _, how, verdicts = _check(_scene([90.0, 90.0], kind=Provenance.TIMELINE))
    assert [v.kind for v in verdicts] == ["timeline"]
    assert verdicts[0].rebuilt
    assert np.all(how[22:38, 28:52] == Provenance.TIMELINE)
    # Only the frame it was copied from saw 90: one frame's word, back to the median.
    out, how, verdicts = _check(_scene([90.0], kind=Provenance.TIMELINE))
    assert not verdicts[0].rebuilt
    assert np.all(out[22:38, 28:52] == 200.0)
    assert np.all(how[22:38, 28:52] == Provenance.KEPT_MEDIAN)


class _Standpoints:
    """``_scene``'s timelines, frame t seen from standpoint ``where[t]``: frames of one
    standpoint (a burst) are not two witnesses (:class:`.regions.Standpoints`)."""

    def __init__(self, timeline, where: list[int]) -> None:  # type: ignore[no-untyped-def]
        self.timeline, self.where = timeline, np.asarray(where)

    def __call__(self, y0: int, y1: int, x0: int, x1: int):  # type: ignore[no-untyped-def]
        return self.timeline(y0, y1, x0, x1)

    def timelines(self, y0: int, y1: int, x0: int, x1: int):  # type: ignore[no-untyped-def]
        samples, valid, p_back = self.timeline(y0, y1, x0, x1)
        return samples, valid, p_back, np.arange(len(samples))

    def apart(self, frames: np.ndarray) -> np.ndarray:
        at = self.where[frames]
        return np.asarray(at[:, None] != at[None, :])


def _seen_from(scene: tuple[np.ndarray, ...], where: list[int]) -> tuple[np.ndarray, ...]:
    return (*scene[:5], _Standpoints(scene[5], where))


def test_one_bursts_frames_do_not_outvote_a_median_two_standpoints_hold() -> None:
    """The simulated mission's wall 7: a sign as tan as the plaster in front of one guard's
    burst filled the wall's windows from that burst alone, its three frames agreeing with each
    other, where frames from two other guards had given the median the windows. Where two
    standpoints hold the median as background, a rebuild needs two standpoints too — for a
    recovered region and for a synthesised one alike; where none does (the occluder looks
    like one), one standpoint's frames are enough, as they are for frames seen from nowhere
    in particular."""
    for kind, past, value in ((Provenance.TIMELINE, [90.0, 90.0], 90.0),
                              (Provenance.CPT, [100.0, 100.0], 90.0)):  # fmt: skip
        held = _scene(past, kind=kind, occluder_p=0.9)  # frames 2-4 hold the median
        # Frames 0 and 1 from one place, against frames 2-4 from three: the median back.
        out, how, verdicts = _check(_seen_from(held, [0, 0, 1, 2, 3]))
        assert not verdicts[0].rebuilt, kind
        assert verdicts[0].evidence < 0.05
        assert np.all(out[22:38, 28:52] == 200.0)
        assert np.all(how[22:38, 28:52] == Provenance.KEPT_MEDIAN)
        # Frames 2-4 from one place too: no two standpoints hold the median, the rebuild kept.
        out, how, verdicts = _check(_seen_from(held, [0, 0, 1, 1, 1]))
        assert verdicts[0].rebuilt, kind
        assert np.all(out[22:38, 28:52] == value)
        # From two places: two witnesses against three, the rebuild kept.
        out, how, verdicts = _check(_seen_from(held, [0, 1, 2, 3, 4]))
        assert verdicts[0].rebuilt, kind
        assert np.all(how[22:38, 28:52] == kind)
        # The occluder unlike the wall: nothing holds the median, one standpoint suffices.
        unlike = _scene(past, kind=kind)
        assert _check(_seen_from(unlike, [0, 0, 1, 2, 3]))[2][0].rebuilt, kind
        # Frames with no standpoints (a video): each its own, as before.
        assert _check(held)[2][0].rebuilt, kind


def test_the_background_model_names_each_samples_frame_and_its_standpoint() -> None:
    """Whichever way the model keeps its timelines (the whole canvas, each frame's footprint,
    windows warped on demand), a rectangle's samples come with the frame each is from; two
    frames are apart when seen from places the parallax baseline apart, and a frame seen from
    nowhere in particular is apart from all."""
    from facadebot.mosaic.background import BackgroundModel
    from facadebot.mosaic.canvas import canvas_for, median_mad

    rng = np.random.default_rng(5)
    frames = [rng.integers(0, 255, (40, 60), dtype=np.uint8) for _ in range(6)]
    shifts = [0, 0, 0, 30, 30, 30]  # frames 3-5 see the canvas 30 px further right
    to_ref = [np.array([[1.0, 0, dx], [0, 1, 0], [0, 0, 1]]) for dx in shifts]
    canvas = canvas_for(to_ref, frames[0].shape)
    to_canvas = [canvas.frame_to_canvas(h) for h in to_ref]
    robust = median_mad(frames, to_canvas, canvas)
    outliers = np.zeros((canvas.height, canvas.width), bool)
    outliers[10:20, 70:80] = True
    viewpoints = [(0.0, 0.0), (0.1, 0.0), (5.0, 0.0), (5.0, 0.2), None, (5.0, 0.0)]
    models = [
        BackgroundModel(
            frames, to_canvas, canvas, robust, outliers, viewpoints=viewpoints, budget_mb=budget
        )
        for budget in (2048.0, 0.3, 0.01)  # 6 × 40 × 90 px timelines: 0.19 MB
    ]
    assert models[0]._all is not None
    assert models[1]._all is None
    assert models[1]._planes is not None
    assert models[2]._all is None
    assert models[2]._planes is None
    for model in models:
        *_, right = model.timelines(10, 20, 70, 80)  # only frames 3-5 reach it
        np.testing.assert_array_equal(right, [3, 4, 5])
        samples, valid, p_back, both = model.timelines(5, 15, 20, 40)
        np.testing.assert_array_equal(both, [0, 1, 2, 3, 4, 5])
        for a, b in zip(model(5, 15, 20, 40), (samples, valid, p_back), strict=True):
            np.testing.assert_array_equal(a, b)
    apart = models[0].apart(np.arange(6))
    expected = np.array(
        [[0, 0, 1, 1, 1, 1],
         [0, 0, 1, 1, 1, 1],
         [1, 1, 0, 0, 1, 0],
         [1, 1, 0, 0, 1, 0],
         [1, 1, 1, 1, 0, 1],
         [1, 1, 0, 0, 1, 0]],
        bool,
    )  # fmt: skip
    np.testing.assert_array_equal(apart, expected)
    np.testing.assert_array_equal(models[0].apart(np.array([5, 0])), [[0, 1], [1, 0]])


def test_the_rebuild_check_refuses_bad_input_clearly() -> None:
    image, how, median, count, mad, timeline = _scene([100.0, 100.0])
    with pytest.raises(InputError, match="differ in size"):
        keep_plausible_rebuilds(
            image[:-1], how, median, count, mad, timeline, tau_back=0.5, min_evidence=0.4, ring_px=5
        )
    with pytest.raises(InputError, match="threshold must be in"):
        _check((image, how, median, count, mad, timeline), min_evidence=1.5)
    with pytest.raises(InputError, match="setback_m must be in"):
        SequenceSpec(setback_m=-1.0)


def test_confidence_follows_support_agreement_and_provenance() -> None:
    how = np.array(
        [[Provenance.MEDIAN, Provenance.MEDIAN, Provenance.MEDIAN],
         [Provenance.TIMELINE, Provenance.CPT, Provenance.OUTSIDE]],
        np.uint8,
    )  # fmt: skip
    count = np.array([[5, 1, 9], [5, 5, 0]], np.int32)
    mad = np.array([[0.0, 0.0, 8.0], [0.0, 0.0, 0.0]], np.float32)
    p_back = np.array([[0.0, 0.0, 0.0], [0.8, 0.9, 0.0]], np.float32)
    c = confidence_map(how, count, mad, 4.0, p_back)
    np.testing.assert_allclose(c, [[1.0, 0.2, 0.5], [0.4, 0.0, 0.0]], atol=1e-6)


def test_class_counts_and_the_picture_cover_the_canvas() -> None:
    how = np.zeros((40, 400), np.uint8)
    how[:, 100:] = Provenance.MEDIAN
    how[10:20, 150:200] = Provenance.CPT
    counts = class_counts(how)
    assert sum(v["px"] for v in counts.values()) == how.size
    assert counts["cpt"]["px"] == 500
    assert counts["cpt"]["fraction_of_seen"] == pytest.approx(
        500 / 12000, abs=1e-6
    )  # rounded to 6 places
    picture = provenance_picture(how)
    assert picture.shape[1] == 400
    assert picture.shape[0] > 40
    assert tuple(picture[15, 170]) != tuple(picture[30, 170])  # CPT is not painted as median


@pytest.fixture(scope="module")
def bay_and_tree():  # type: ignore[no-untyped-def]
    """Seed 2's far tree, near tree and sign, and an opening in the wall onto a bay 3 m behind
    it: built with and without the rebuild check. (Seeds 1 and 3 show the same, less clearly:
    there the MAD flags less of the bay, and on seed 3 the check also refuses 13 % of the far
    tree's rebuild — README.)"""
    seq = render_sequence(SequenceSpec(seed=2, setback_m=3.0))
    checked = build_mosaic(seq.frames, MosaicSection())
    unchecked = build_mosaic(seq.frames, MosaicSection(rebuild_check=False))
    return seq, checked, unchecked


def _view(result, image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:  # type: ignore[no-untyped-def]
    ox, oy = (round(v) for v in result.canvas.offset[:2, 2])
    return np.asarray(image[oy : oy + shape[0], ox : ox + shape[1]])


def test_a_recessed_bay_keeps_its_median_where_a_rebuild_would_invent_wall(bay_and_tree) -> None:  # type: ignore[no-untyped-def]
    seq, checked, unchecked = bay_and_tree
    bay = seq.setback_reference
    assert bay is not None
    assert bay.sum() > 3000
    clean = seq.clean_reference.astype(np.float32)
    shape = clean.shape
    flagged = _view(checked, checked.outliers, shape)[bay].mean()
    assert flagged > 0.5  # parallax: the MAD flags the bay
    how = _view(checked, checked.provenance, shape)[bay]
    naive = _view(unchecked, unchecked.provenance, shape)[bay]
    # Without the check stage 2 rebuilds the bay (from the wall's lattice: the procedural
    # facade repeats) …
    assert np.mean(np.isin(naive, SYNTHESISED)) > 0.25
    assert np.mean(naive == Provenance.LATTICE) > 0.25
    assert np.mean(np.isin(how, SYNTHESISED)) < 0.03  # … with it, it does not
    assert np.mean(how == Provenance.KEPT_MEDIAN) > 0.25  # and says so
    median = _view(checked, checked.robust.median, shape)
    final_db = psnr(_view(checked, checked.image, shape), clean, bay)
    assert final_db >= psnr(median, clean, bay) - 0.2
    assert final_db > psnr(_view(unchecked, unchecked.image, shape), clean, bay) + 1.5


def test_the_far_tree_beside_the_bay_is_still_rebuilt_and_provenance_says_so(bay_and_tree) -> None:  # type: ignore[no-untyped-def]
    seq, checked, _ = bay_and_tree
    majority = majority_occluded(seq) & ~seq.setback_reference
    assert majority.sum() > 5000
    how = _view(checked, checked.provenance, majority.shape)[majority]
    # Synthesised (from the facade's lattice, or by CPT), and marked as such.
    assert np.mean(np.isin(how, SYNTHESISED)) > 0.3
    assert np.mean(np.isin(how, [*SYNTHESISED, Provenance.TIMELINE])) > 0.9
    clean = seq.clean_reference.astype(np.float32)
    median_db = psnr(_view(checked, checked.robust.median, clean.shape), clean, majority)
    assert psnr(_view(checked, checked.image, clean.shape), clean, majority) > median_db + 4.0
    conf = _view(checked, checked.confidence, majority.shape)
    codes = _view(checked, checked.provenance, majority.shape)
    assert np.all(conf[codes == Provenance.CPT] == 0)
    assert np.all(conf[codes == Provenance.LATTICE] <= LATTICE_WEIGHT)


def _obstruction(name: str) -> tuple[list[np.ndarray], np.ndarray]:
    folder = require_data("images", "obstruction_facade_seqs", name)
    frames = [cv2.imread(str(p)) for p in sorted(Path(folder).glob("frame_*.png"))]
    frames = [
        cv2.resize(f, (f.shape[1] // 2, f.shape[0] // 2), interpolation=cv2.INTER_AREA)
        for f in frames
    ]
    reference = cv2.resize(
        cv2.imread(str(folder / "ref_background_liu2020.png")),
        (frames[0].shape[1], frames[0].shape[0]),
        interpolation=cv2.INTER_AREA,
    ).astype(np.float32)
    return frames, reference


@pytest.mark.parametrize("name", ["du2018_fence_00002", "xue2015_00003"])
def test_on_the_real_obstruction_sequences_the_mosaic_is_no_worse_than_the_median(
    name: str,
) -> None:
    """As bench/mosaic.py scores them (frames halved, against Liu et al. 2020's background of
    the middle frame): before the check the mosaic was 4.4 and 0.8 dB below the median."""
    frames, reference = _obstruction(name)
    result = build_mosaic(frames, MosaicSection())
    seen = _view(result, result.robust.count, reference.shape) > 0
    median_db = psnr(_view(result, result.robust.median, reference.shape), reference, seen)
    final_db = psnr(_view(result, result.image, reference.shape), reference, seen)
    assert final_db >= median_db
    assert any(not v.rebuilt for v in result.regions)  # it is the check that made it so
