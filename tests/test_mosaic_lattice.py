"""The facade's lattice (:mod:`facadebot.mosaic.lattice`) and stage 2 on it: periods recovered
on rendered window grids (2-D and 1-D), none on walls that do not repeat, the masked
autocorrelation against a direct sum, a hole filled from the repeats against plain CPT, and
``[mosaic] lattice = false`` giving the paper's stage 2 back."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from facadebot.config import MosaicSection
from facadebot.errors import InputError
from facadebot.mosaic.inpaint import cpt_inpaint
from facadebot.mosaic.lattice import (
    AxisPeriod,
    Lattice,
    band_passed,
    copy_from_repeats,
    detect_lattice,
    masked_autocorrelation,
)
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.provenance import Provenance
from facadebot.mosaic.quality import psnr
from facadebot.sim.sequence import (
    SequenceSpec,
    render_sequence,
    window_grid_facade,
    window_grid_sequence,
)


def plaster(seed: int, shape: tuple[int, int] = (240, 360)) -> np.ndarray:
    """A wall that does not repeat: render-like noise at five scales, a few stains and one
    shopfront-like dark rectangle at seeded places (BGR)."""
    rng = np.random.default_rng(seed)
    rows, cols = shape
    grey = np.zeros(shape, np.float32)
    for f in (1, 2, 4, 8, 16):
        layer = rng.normal(0, 1, (max(2, rows // f), max(2, cols // f))).astype(np.float32)
        grey += f * cv2.resize(cv2.GaussianBlur(layer, (0, 0), 1.0), (cols, rows))
    grey = 150 + 12 * grey / grey.std()
    for _ in range(4):
        c = (int(rng.integers(0, cols)), int(rng.integers(0, rows)))
        cv2.circle(grey, c, int(rng.integers(8, 30)), float(rng.uniform(110, 140)), -1)
    x, y = int(rng.integers(0, cols - 80)), int(rng.integers(0, rows - 60))
    cv2.rectangle(grey, (x, y), (x + 70, y + 50), 60.0, -1)
    tint = np.array([0.95, 1.0, 1.08], np.float32)
    return np.clip(grey[..., None] * tint, 0, 255).astype(np.uint8)


def hole_mask(shape: tuple[int, ...], box: tuple[int, int, int, int]) -> np.ndarray:
    y0, y1, x0, x1 = box
    mask = np.zeros(shape[:2], bool)
    mask[y0:y1, x0:x1] = True
    return mask


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_periods_of_a_rendered_window_grid_are_recovered_within_half_a_pixel(
    seed: int,
) -> None:
    """window_grid_sequence's reference view is fronto-parallel with windows 100 px apart
    both ways; a hole where a tree would be must not move the peaks."""
    seq, _ = window_grid_sequence(seed)
    view = seq.clean_reference
    known = ~hole_mask(view.shape, (60, 170, 120, 260))
    lattice = detect_lattice(view, known)
    assert lattice.found
    assert lattice.x.period_px == pytest.approx(100.0, abs=0.5)
    assert lattice.y.period_px == pytest.approx(100.0, abs=0.5)
    assert min(lattice.x.score, lattice.y.score) > 0.5


def test_one_row_of_windows_repeats_along_the_wall_only() -> None:
    """A single storey (a row of shops): x repeats, y does not — a 1-D lattice."""
    wall = window_grid_facade(9, 1, 80, np.random.default_rng(4))
    lattice = detect_lattice(wall, np.ones(wall.shape[:2], bool))
    assert lattice.x.period_px == pytest.approx(80.0, abs=0.5)
    assert lattice.y.period_px is None
    assert lattice.found
    offsets = lattice.offsets(200, 200)
    assert all(dy == 0 for _, dy in offsets)
    assert offsets[:2] == [(-lattice.x.period_px, 0.0), (lattice.x.period_px, 0.0)]


@pytest.mark.parametrize("seed", range(6))
def test_a_plaster_wall_that_does_not_repeat_reports_no_lattice(seed: int) -> None:
    wall = plaster(seed)
    known = ~hole_mask(wall.shape, (80, 160, 100, 220))
    lattice = detect_lattice(wall, known)
    assert not lattice.found
    assert lattice.confidence < MosaicSection().lattice_min_score
    assert lattice.to_dict()["found"] is False


def test_the_masked_autocorrelation_is_the_correlation_over_the_known_pairs() -> None:
    """Against the obvious sum over the pixel pairs both known, at a few shifts."""
    rng = np.random.default_rng(9)
    values = rng.normal(0, 1, (23, 31))
    known = rng.random((23, 31)) > 0.3
    ncc, overlap = masked_autocorrelation(values, known)
    centre = (22, 30)
    for dy, dx in [(0, 0), (0, 5), (3, 0), (-4, 7), (10, -12), (0, -9)]:
        a = values[max(0, -dy) : 23 - max(0, dy), max(0, -dx) : 31 - max(0, dx)]
        b = values[max(0, dy) : 23 + min(0, dy), max(0, dx) : 31 + min(0, dx)]
        ma = known[max(0, -dy) : 23 - max(0, dy), max(0, -dx) : 31 - max(0, dx)]
        mb = known[max(0, dy) : 23 + min(0, dy), max(0, dx) : 31 + min(0, dx)]
        both = ma & mb
        expected = np.corrcoef(a[both], b[both])[0, 1]
        assert overlap[centre[0] + dy, centre[1] + dx] == both.sum()
        assert ncc[centre[0] + dy, centre[1] + dx] == pytest.approx(expected, abs=1e-9)


def test_holes_do_not_leak_into_the_band() -> None:
    wall = window_grid_facade(4, 2, 60, np.random.default_rng(2))
    known = ~hole_mask(wall.shape, (20, 70, 30, 120))
    damaged = wall.copy()
    damaged[~known] = 0  # what a hole holds must not matter
    assert np.array_equal(band_passed(wall, known), band_passed(damaged, known))


def test_a_hole_in_a_periodic_facade_is_rebuilt_from_its_repeats_far_better_than_by_cpt() -> None:
    """The rendered window grid's reference view with a 90 × 150 px hole over a window and a
    half: filled from the lattice's repeats it comes back close to the truth; the paper's CPT
    invents brick and window pieces. Measured: 28.5 dB against 11.9 (seed 1), every hole pixel
    reached by a repeat."""
    seq, _ = window_grid_sequence(1)
    truth = seq.clean_reference.astype(np.float32)
    hole = hole_mask(truth.shape, (70, 160, 110, 260))
    damaged = truth.copy()
    damaged[hole] = 0.0
    lattice = detect_lattice(damaged, ~hole)
    plain = cpt_inpaint(damaged, hole, patch=11, radius=150)
    latticed = cpt_inpaint(damaged, hole, patch=11, radius=150, lattice=lattice)
    plain_db, lattice_db = psnr(plain.image, truth, hole), psnr(latticed.image, truth, hole)
    assert lattice_db > 25.0
    assert lattice_db > plain_db + 10.0
    assert latticed.lattice_copied == hole.sum()
    assert np.all(latticed.how[hole] == Provenance.LATTICE)
    assert np.all(plain.how[hole] == Provenance.CPT)
    assert np.array_equal(latticed.image[~hole], damaged[~hole])  # the rest is left alone


def test_repeats_are_chosen_robustly_one_broken_window_is_outvoted() -> None:
    """Three repeats reach the hole; the nearest one — the one a copy of the best repeat
    alone would take — has a different window (a blind down): where the agreement around
    the hole does not already leave it out, the per-pixel median of the three outvotes it."""
    period = 64
    wall = window_grid_facade(6, 2, period, np.random.default_rng(1), brick_tone=0.0)
    truth = wall.astype(np.float32)
    odd = truth.copy()
    odd[10:40, 1 * period + 16 : 1 * period + 48] = (20, 200, 20)  # the repeat at −1 period
    hole = hole_mask(wall.shape, (8, 42, 2 * period + 10, 2 * period + 54))
    source = ~hole
    lattice = Lattice(
        AxisPeriod(float(period), 0.9, 0.9), AxisPeriod(float(period), 0.9, 0.9), 0.25
    )
    copy = copy_from_repeats(odd, hole, source, lattice, max_repeats=3)
    assert copy.copied[hole].all()
    assert np.abs(copy.values[hole] - truth[hole]).max() < 1.0
    # Never the nearest repeat alone: at least two vote everywhere (three where the odd one
    # agrees with the wall around the hole, and then the median outvotes it).
    assert copy.repeats[hole].min() >= 2
    assert (copy.repeats[hole] == 3).any()


def test_stage_two_with_the_lattice_off_is_the_papers() -> None:
    """``lattice = false``: no lattice detected, no lattice pixel, nothing in mosaic.json's
    counts; and a wall that does not repeat gets exactly the paper's stage 2 with the
    lattice on (nothing found, plain CPT)."""
    seq, priors = window_grid_sequence(2)  # periodic to the pixel: placed by its priors
    off = build_mosaic(seq.frames, MosaicSection(lattice=False), priors=priors)
    assert off.lattice is None
    assert off.inpaint.lattice_copied == 0
    assert off.inpaint.lattice_steps == 0
    assert not (off.provenance == Provenance.LATTICE).any()
    assert off.inpaint.how is not None
    assert (off.inpaint.how == Provenance.CPT).any()  # before the rebuild check
    on = build_mosaic(seq.frames, MosaicSection(), priors=priors)
    assert on.lattice is not None
    assert on.lattice.found
    assert on.inpaint.how is not None
    assert (on.inpaint.how == Provenance.LATTICE).any()
    # The same wall without its windows' repetition: the lattice finds nothing, stage 2 is
    # the paper's to the last bit.
    flat = render_sequence(SequenceSpec(seed=4, n_frames=9), plaster(4, (480, 900)))
    # Two whole runs compared to the bit: OpenCV's own worker threads (its reductions, SIFT's
    # keypoint lists) are left out, so only the lattice setting differs (a clean-clone CI
    # run once saw the two images differ; not reproduced in seven runs here).
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        flat_on = build_mosaic(flat.frames, MosaicSection())
        flat_off = build_mosaic(flat.frames, MosaicSection(lattice=False))
    finally:
        cv2.setNumThreads(threads)
    assert flat_on.lattice is not None
    assert not flat_on.lattice.found
    assert flat_on.outliers.any()
    assert np.array_equal(flat_on.image, flat_off.image)
    assert np.array_equal(flat_on.provenance, flat_off.provenance)


def test_provenance_codes_are_stable() -> None:
    assert [(p.name.lower(), int(p)) for p in Provenance] == [
        ("outside", 0),
        ("median", 1),
        ("timeline", 2),
        ("cpt", 3),
        ("kept_median", 4),
        ("background_median", 5),
        ("unfilled", 6),
        ("lattice", 7),
    ]


def test_bad_lattice_arguments_are_refused() -> None:
    wall = window_grid_facade(3, 1, 40, np.random.default_rng(0))
    with pytest.raises(InputError, match="differ in size"):
        detect_lattice(wall, np.ones((3, 3), bool))
    with pytest.raises(InputError, match="at least 2 px"):
        detect_lattice(wall, np.ones(wall.shape[:2], bool), min_period_px=1)
    with pytest.raises(InputError, match="score threshold"):
        detect_lattice(wall, np.ones(wall.shape[:2], bool), min_score=0.0)
