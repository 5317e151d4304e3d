"""The repeat check (mosaic/aliasing.py, registration step 14): a frame the images would place
as well one facade repeat off, and that no trusted prior places, is left out — never kept a
period off."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from facadebot.mosaic import aliasing
from facadebot.mosaic.aliasing import (
    COARSE_MARGIN,
    coarse_peaks,
    masked_ncc,
    pair_repeat,
    undecided_frames,
)
from facadebot.mosaic.registration import RegistrationError, register
from facadebot.sim.sequence import window_grid_sequence


def _translation(dx: float, dy: float = 0.0) -> np.ndarray:
    return np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]])


def _error_px(h_est: np.ndarray, h_true: np.ndarray, shape: tuple[int, ...]) -> float:
    """Median over a 20 × 20 grid of the frame of |x − H_true⁻¹ H_est x|, its own pixels."""
    rows, cols = shape[:2]
    gx, gy = np.meshgrid(np.linspace(0, cols - 1, 20), np.linspace(0, rows - 1, 20))
    pts = np.vstack([gx.ravel(), gy.ravel(), np.ones(400)])
    back = np.linalg.inv(h_true) @ h_est @ pts
    return float(np.median(np.hypot(*(back[:2] / back[2] - pts[:2]))))


def _texture(rng: np.random.Generator, shape: tuple[int, int], blur: float = 2.0) -> np.ndarray:
    noise = rng.integers(0, 255, shape).astype(np.uint8)
    return cv2.GaussianBlur(noise, (0, 0), blur)


def test_masked_ncc_is_the_correlation_coefficient_over_the_pixels_both_masks_hold() -> None:
    """Against np.corrcoef over the pixels both masks hold, ``moving`` shifted by (dx, dy)
    (``fixed`` at x + d against ``moving`` at x), at shifts of either sign; the count is
    those pixels'."""
    rng = np.random.default_rng(0)
    fixed = rng.normal(100, 30, (30, 40))
    moving = rng.normal(120, 10, (30, 40))
    fixed_mask = np.zeros((30, 40))
    fixed_mask[2:28, 5:38] = 1.0
    moving_mask = np.zeros((30, 40))
    moving_mask[0:25, 0:30] = 1.0
    ncc, count = masked_ncc(fixed, fixed_mask, moving, moving_mask)
    for dx, dy in [(0, 0), (3, 1), (-4, 2), (7, -5), (-9, -3)]:
        ys, xs = np.mgrid[0:30, 0:40]
        src_y, src_x = ys - dy, xs - dx  # moving's pixel that lands on fixed's (y, x)
        inside = (src_y >= 0) & (src_y < 30) & (src_x >= 0) & (src_x < 40)
        both = inside & (fixed_mask > 0)
        both[inside] &= moving_mask[src_y[inside], src_x[inside]] > 0
        f = fixed[both]
        g = moving[src_y[both], src_x[both]]
        assert count[dy, dx] == both.sum()
        assert ncc[dy, dx] == pytest.approx(np.corrcoef(f, g)[0, 1], abs=1e-4)


def test_a_wall_repeating_to_the_pixel_agrees_a_period_off_and_one_that_does_not_repeat_does_not() -> (
    None
):
    """Two views 30 px apart of a wall that is one 48-px tile repeated: shifted a period (or
    two) against each other they agree as well as where they are registered — the pair does
    not decide. The same two views of a wall that does not repeat: wherever else their
    correlation peaks, they agree worse — it decides."""
    rng = np.random.default_rng(1)
    tile = _texture(rng, (120, 48))
    periodic = np.tile(tile, (1, 8))
    plain = _texture(rng, (120, 384))
    for wall, repeats in ((periodic, True), (plain, False)):
        a = wall[:, 40:200].copy()  # frame a sees x 40 … 200 of the wall
        b = wall[:, 70:230].copy()  # frame b 30 px further: a's x is b's x + 30
        noise = np.random.default_rng(2)
        a = np.clip(a + noise.normal(0, 2, a.shape), 0, 255).astype(np.uint8)
        b = np.clip(b + noise.normal(0, 2, b.shape), 0, 255).astype(np.uint8)
        rep = pair_repeat(a, b, _translation(-30.0))
        assert rep.registered_grey < 3.0  # the noise
        if repeats:
            assert not rep.decides
            periods = abs(rep.shift_px[0]) / 48.0  # one period off, or two
            assert periods >= 0.9
            assert periods == pytest.approx(round(periods), abs=0.05)
            assert abs(rep.shift_px[1]) < 2.0
        else:
            assert rep.decides


def test_a_peak_of_the_shrunk_frames_correlation_is_asked_again_at_their_size() -> None:
    """Frames 3 and 6 of the procedural facade, placed by their true homographies: its
    windows repeat 83 px apart, its bricks do not. Shrunk, the two correlate again one window
    off, within the candidates' margin; at their own size the bricks disagree there (the
    median difference well above the registered one's), so the pair decides."""
    from facadebot.sim.sequence import SequenceSpec, render_sequence

    seq = render_sequence(SequenceSpec(seed=1))
    a, b = (cv2.cvtColor(seq.frames[k], cv2.COLOR_BGR2GRAY) for k in (3, 6))
    h = np.linalg.inv(seq.to_reference[6]) @ seq.to_reference[3]
    peaks = coarse_peaks(a, b, h, margin=COARSE_MARGIN)
    assert any(abs(abs(dx) - 85.5) < 4.0 for _score, dx, _dy in peaks)
    rep = pair_repeat(a, b, h)
    assert rep.decides
    assert rep.ratio > 1.3


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_a_window_grid_without_priors_is_refused_not_kept_a_period_off(seed: int) -> None:
    """The window grid moving 0.9 of its period per frame, no priors: unchecked, every pair
    aliases alike and frames land up to 409 px off (four periods) with nothing said. Checked,
    no pair decides, and the registration asks for priors, naming every frame and the shift
    it agrees as well (or better) at. Priors that no gate trusts do not decide either. (Where
    some frames are decided, the others alone are left out: test_mosaic's frames 0–2 and
    14–16 of the procedural facade.)"""
    seq, priors = window_grid_sequence(seed)
    shape = seq.frames[0].shape
    unchecked = register(seq.frames, drop_unregistrable=True, repeat_check=False)
    ref = np.linalg.inv(seq.to_reference[unchecked.frames[unchecked.reference]])
    errors = [
        _error_px(h, ref @ seq.to_reference[f], shape)
        for h, f in zip(unchecked.to_reference, unchecked.frames, strict=True)
    ]
    assert max(errors) > 300
    with pytest.raises(RegistrationError) as raised:
        register(seq.frames, drop_unregistrable=True)
    words = str(raised.value)
    assert "8 of 9 frames cannot be placed by the images alone" in words
    assert "frame 0: the images do not decide where it goes" in words
    assert "to_reference" in words  # what to give instead
    with pytest.raises(RegistrationError):
        register(seq.frames, drop_unregistrable=True, priors=priors)  # no gate: not trusted


def test_frames_a_trusted_prior_places_are_not_asked(monkeypatch: pytest.MonkeyPatch) -> None:
    """Every frame anchored (the reference, or a prior the gate trusts): no pair compared.
    One frame not: only pairs reaching it are."""
    seq, _ = window_grid_sequence(1)
    greys = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in seq.frames]
    to_ref = [np.linalg.inv(seq.to_reference[4]) @ h for h in seq.to_reference]
    asked: list[tuple[int, int]] = []
    real = aliasing.pair_repeat

    def counting(a, b, h):  # type: ignore[no-untyped-def]
        asked.append((id(a), id(b)))
        return real(a, b, h)

    monkeypatch.setattr(aliasing, "pair_repeat", counting)
    frames = list(range(9))
    assert undecided_frames(greys, frames, 4, to_ref, set(frames)) == {}
    assert asked == []
    undecided_frames(greys, frames, 4, to_ref, set(frames) - {8})
    assert asked
    assert all(b == id(greys[8]) for _a, b in asked)


def test_the_cli_asks_for_priors_where_the_images_cannot_place_a_repeating_facade(
    cli, tmp_path: Path
) -> None:
    """`facadebot mosaic` on the grid's frames without frames.json: exit 2, the frames named
    and what to give; with `repeat_check = false` in the config, it mosaics them all (as the
    images put them, periods off)."""
    seq, _ = window_grid_sequence(2)
    frames = tmp_path / "frames"
    frames.mkdir()
    for k, f in enumerate(seq.frames):
        cv2.imwrite(str(frames / f"frame_{k:03d}.png"), f)
    result = cli("mosaic", frames, "-o", tmp_path / "out")
    assert result.code == 2
    assert "cannot be placed by the images alone" in result.err
    assert "frame 8: the images do not decide where it goes" in result.err
    config = tmp_path / "tools.toml"
    config.write_text("[mosaic]\nrepeat_check = false\n")
    off = cli("mosaic", frames, "-o", tmp_path / "out", "--config", config, "--json")
    assert off.code == 0, off.err
    assert json.loads(off.out)["dropped_frames"] == []  # the images trusted: a period off
