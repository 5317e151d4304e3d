"""The facade's lattice: how far along and across the wall its windows repeat.

Facades repeat — bays along the wall, storeys up it. :func:`detect_lattice` measures the two
periods on the (rectified) median mosaic from the pixels that are *known* (seen, not an
outlier), by the **masked normalised autocorrelation** (Padfield, "Masked object
registration in the Fourier domain", IEEE TIP 2012): for a shift d, the Pearson correlation of
the image with itself shifted by d over only the pixel pairs both known,

    NCC(d) = (S₁₂ − S₁S₂/N) / √((S₁₁ − S₁²/N)(S₂₂ − S₂²/N)),

N(d) = Σ m(x)m(x+d), S₁ = Σ m(x)m(x+d)f(x), S₂ = Σ m(x)m(x+d)f(x+d), S₁₁, S₂₂ the same with
f², S₁₂ = Σ m(x)m(x+d)f(x)f(x+d) — six correlations, each one FFT product (zero-padded, so
not circular). Holes drop out of every sum instead of correlating as zeros. f is the grey
image band-passed (a difference of masked Gaussians, BAND_SIGMAS_PX): the brick or plaster
grain and the light's slow gradient along the wall both leave, the windows stay.

Along each axis the period is read off the profile NCC(d, 0) (x) or NCC(0, d) (y), d in
[``min_period_px``, the longest shift whose overlap N(d) is still MIN_OVERLAP of N(0)]:

- the shortest local maximum at least SUBMULTIPLE_SHARE as high as the highest one (on a
  periodic wall the peaks at 2p, 3p, … are as high as at p; the lattice is the shortest);
- its **score** is the peak's *prominence*: NCC(p) minus the lowest NCC between p/2 and p
  (between the repeats), or minus 0 where that is negative (a score in [0, 1]). A wall that does not repeat along an axis has no prominent peak —
  plaster, a one-off shopfront — and one that is the same at every shift (a string course,
  horizontal bands, along x) has a high but flat profile: prominence near 0 in both cases.
  The prominence is weighed by √(N(p) / N(0)) (a correlation over fewer pairs is noisier), and
  is 0 where the shift 2p is in range but no peak near it reaches half NCC(p): a lattice
  repeats more than once where it has room to, a chance alignment of two stains does not.
  The axis repeats when the score is at least ``min_score`` (``[mosaic] lattice_min_score``);
- the period is refined to sub-pixel: a parabola through the peak and its neighbours, and
  then the least-squares fit p = Σ k·p_k / Σ k² over the refined peaks p_k near k·p (k ≥ 1)
  within the range — the longer shifts pin the period down k times more finely.

One axis may repeat without the other (a row of shops: along x only; a tower of bay windows:
along y only); neither repeating is "no lattice". The lattice is axis-aligned: on a rectified
mosaic the bays run along x and the storeys along y (a staggered or oblique lattice is not
detected). Where the canvas is the reference frame's perspective (no rectification), a
near-frontal view is close enough.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

BoolArray = npt.NDArray[np.bool_]
FloatArray = npt.NDArray[np.float64]

BAND_SIGMAS_PX = (1.5, 12.0)
"""The band-pass: the grey image blurred by the first σ, less its blur by the second (both
masked: normalised by the blurred mask, so holes do not darken their surroundings)."""
MIN_OVERLAP = 0.3
"""A shift is considered only while at least this share of the known pixel pairs overlap."""
SUBMULTIPLE_SHARE = 0.8
"""The period is the shortest peak whose NCC is at least this share of the highest peak's."""
MAX_HARMONICS = 6
"""At most this many multiples k·p refine the period."""


@dataclass(frozen=True)
class AxisPeriod:
    """One axis of the lattice: the refined period (px, ``None`` where it does not repeat),
    the score (the peak's prominence, NCC units, 0 where no peak was found) and the NCC at
    the peak."""

    period_px: float | None
    score: float
    ncc: float

    def to_dict(self) -> dict[str, object]:
        return {
            "period_px": None if self.period_px is None else round(self.period_px, 3),
            "score": round(self.score, 4),
            "ncc": round(self.ncc, 4),
        }


@dataclass(frozen=True)
class Lattice:
    """The facade's lattice (module docstring): periods along x (across the canvas's
    columns, along the wall) and y (up the wall), each ``None`` where that axis does not
    repeat."""

    x: AxisPeriod
    y: AxisPeriod
    min_score: float

    @property
    def found(self) -> bool:
        """At least one axis repeats."""
        return self.x.period_px is not None or self.y.period_px is not None

    @property
    def confidence(self) -> float:
        """The best axis's score (0 where neither axis shows a peak)."""
        return max(self.x.score, self.y.score)

    def offsets(self, max_dx: float, max_dy: float) -> list[tuple[float, float]]:
        """Every lattice vector (k·px, l·py) but (0, 0) with |dx| ≤ ``max_dx`` and |dy| ≤
        ``max_dy``, nearest first (px, py = 0 on an axis that does not repeat: k = 0)."""
        px, py = self.x.period_px, self.y.period_px
        ks = range(-int(max_dx // px), int(max_dx // px) + 1) if px else range(1)
        ls = range(-int(max_dy // py), int(max_dy // py) + 1) if py else range(1)
        out = [(k * (px or 0.0), m * (py or 0.0)) for k in ks for m in ls if (k, m) != (0, 0)]
        return sorted(out, key=lambda d: (d[0] ** 2 + d[1] ** 2, d[1], d[0]))

    def to_dict(self) -> dict[str, object]:
        return {
            "found": self.found,
            "x": self.x.to_dict(),
            "y": self.y.to_dict(),
            "confidence": round(self.confidence, 4),
            "min_score": self.min_score,
        }


def _masked_blur(values: FloatArray, mask: FloatArray, sigma: float) -> FloatArray:
    num = cv2.GaussianBlur(values * mask, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    den = cv2.GaussianBlur(mask, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
    return np.asarray(num / np.maximum(den, 1e-6))


def band_passed(
    image: npt.NDArray[np.floating] | npt.NDArray[np.uint8], known: BoolArray
) -> FloatArray:
    """The grey image's band (BAND_SIGMAS_PX) from its known pixels; 0 elsewhere."""
    grey = np.asarray(image, np.float64)
    if grey.ndim == 3:
        grey = grey.mean(axis=2)
    m = known.astype(np.float64)
    fine, coarse = BAND_SIGMAS_PX
    band = _masked_blur(grey, m, fine) - _masked_blur(grey, m, coarse)
    return np.where(known, band, 0.0)


def masked_autocorrelation(values: FloatArray, known: BoolArray) -> tuple[FloatArray, FloatArray]:
    """NCC(d) and the overlap N(d) for every shift d = (dy, dx), |dy| < H, |dx| < W (module
    docstring), as (2H − 1) × (2W − 1) arrays with d = 0 at the centre (H − 1, W − 1)."""
    rows, cols = known.shape
    shape = (2 * rows - 1, 2 * cols - 1)
    fshape = (cv2.getOptimalDFTSize(shape[0]), cv2.getOptimalDFTSize(shape[1]))
    m = known.astype(np.float64)
    f = np.where(known, values, 0.0)

    def spectrum(a: FloatArray) -> npt.NDArray[np.complex128]:
        return np.fft.rfft2(a, fshape)

    def corr(a: npt.NDArray[np.complex128], b: npt.NDArray[np.complex128]) -> FloatArray:
        """Σ_x a(x)·b(x + d), d = (dy, dx), centred."""
        full = np.fft.irfft2(np.conj(a) * b, fshape)
        full = np.roll(full, (rows - 1, cols - 1), axis=(0, 1))
        return np.asarray(full[: shape[0], : shape[1]])

    fm, ff, ff2 = spectrum(m), spectrum(f), spectrum(f * f)
    n = np.round(corr(fm, fm))
    s1, s2 = corr(ff, fm), corr(fm, ff)
    s11, s22 = corr(ff2, fm), corr(fm, ff2)
    s12 = corr(ff, ff)
    nn = np.maximum(n, 1.0)
    var1 = np.maximum(s11 - s1 * s1 / nn, 0.0)
    var2 = np.maximum(s22 - s2 * s2 / nn, 0.0)
    denom = np.sqrt(var1 * var2)
    ncc = np.where((n >= 1) & (denom > 1e-9), (s12 - s1 * s2 / nn) / np.maximum(denom, 1e-9), 0.0)
    return np.clip(ncc, -1.0, 1.0), n


def _parabola(profile: FloatArray, i: int) -> float:
    """Sub-sample position of the peak at ``i`` (a parabola through it and its neighbours)."""
    if i <= 0 or i >= len(profile) - 1:
        return float(i)
    a, b, c = profile[i - 1], profile[i], profile[i + 1]
    den = a - 2 * b + c
    return float(i) if den >= 0 else float(i + 0.5 * (a - c) / den)


def _is_peak(profile: FloatArray, i: int) -> bool:
    return (
        0 < i < len(profile) - 1 and profile[i] >= profile[i - 1] and profile[i] >= profile[i + 1]
    )


def axis_period(profile: FloatArray, overlap: FloatArray, min_period_px: int) -> AxisPeriod:
    """The period along one axis from NCC(d) and N(d) for d = 0, 1, 2, … (module docstring);
    the score is 0 and the period ``None`` where the profile has no peak in range."""
    if len(profile) < 3 or overlap[0] <= 0:
        return AxisPeriod(None, 0.0, 0.0)
    usable = np.nonzero(overlap >= MIN_OVERLAP * overlap[0])[0]
    last = int(usable.max()) if len(usable) else 0
    lo = max(2, min_period_px)
    if last - 1 < lo:
        return AxisPeriod(None, 0.0, 0.0)
    peaks = [i for i in range(lo, last) if _is_peak(profile, i)]
    if not peaks:
        return AxisPeriod(None, 0.0, 0.0)
    top = max(profile[i] for i in peaks)
    # The shortest peak nearly as high as the highest: on a periodic wall the peaks at 2p,
    # 3p, … are as high as at p (higher, by chance or a facade's pairs of bays).
    best = min(i for i in peaks if profile[i] >= SUBMULTIPLE_SHARE * top)
    trough = float(profile[max(1, best // 2) : best + 1].min())
    # A correlation over fewer pairs is noisier: the prominence is weighed by √(overlap share).
    score = (float(profile[best]) - max(trough, 0.0)) * float(np.sqrt(overlap[best] / overlap[0]))
    period = _parabola(profile, best)
    # Refine with the multiples k·p that are peaks within the range.
    ks, ps = [1.0], [period]
    for k in range(2, MAX_HARMONICS + 1):
        centre = k * period
        if centre >= last - 1:
            break
        r0, r1 = max(lo, int(centre - 0.1 * period)), min(last, int(centre + 0.1 * period) + 1)
        window = [i for i in range(r0, r1) if _is_peak(profile, i)]
        if not window:
            continue
        i = max(window, key=lambda j: profile[j])
        if profile[i] < 0.5 * profile[best]:
            continue
        ks.append(float(k))
        ps.append(_parabola(profile, i))
    if 2 * period < last - 1 and 2.0 not in ks:
        # Room for a second repeat and none there: one chance alignment, not a lattice.
        score = 0.0
    k_arr, p_arr = np.array(ks), np.array(ps)
    refined = float((k_arr * p_arr).sum() / (k_arr * k_arr).sum())
    return AxisPeriod(refined, score, float(profile[best]))


def detect_lattice(
    image: npt.NDArray[np.floating] | npt.NDArray[np.uint8],
    known: BoolArray,
    *,
    min_period_px: int = 16,
    min_score: float = 0.2,
) -> Lattice:
    """The lattice of ``image`` (H × W or H × W × C) from its ``known`` pixels (module
    docstring): each axis's period where its score reaches ``min_score``."""
    if image.shape[:2] != known.shape:
        raise InputError(f"image {image.shape[:2]} and mask {known.shape} differ in size")
    if min_period_px < 2:
        raise InputError(f"the shortest lattice period must be at least 2 px (got {min_period_px})")
    if not 0.0 < min_score <= 1.0:
        raise InputError(f"the lattice score threshold must be in (0, 1] (got {min_score})")
    rows, cols = known.shape
    if known.sum() < 2 * min_period_px**2:
        nothing = AxisPeriod(None, 0.0, 0.0)
        return Lattice(nothing, nothing, min_score)
    ncc, overlap = masked_autocorrelation(band_passed(image, known), known)
    cy, cx = rows - 1, cols - 1
    axes = []
    for profile, count in (
        (ncc[cy, cx:], overlap[cy, cx:]),
        (ncc[cy:, cx], overlap[cy:, cx]),
    ):
        found = axis_period(profile, count, min_period_px)
        if found.score < min_score:
            found = AxisPeriod(None, found.score, found.ncc)
        axes.append(found)
    return Lattice(axes[0], axes[1], min_score)


AGREEMENT_SIGMA_SHARE = 0.25
"""The repeat-copy's agreement map is blurred by this share of the longer period."""
AGREEMENT_SLACK = 2.0
"""A repeat takes part in a pixel's copy while its local disagreement is at most this × the
best repeat's there."""
SCALE = 4
"""The agreement maps are computed at 1/SCALE of the canvas's resolution (they are smooth)."""


@dataclass
class RepeatCopy:
    """What :func:`copy_from_repeats` gives: per pixel the copied value, whether it was
    copied, how many repeats took part and their spread (the median absolute deviation of the
    repeats' values from the copy, summed over channels, grey levels)."""

    values: npt.NDArray[np.float32]
    copied: BoolArray
    repeats: npt.NDArray[np.int32]
    spread: npt.NDArray[np.float32]


def _shifted(
    a: npt.NDArray[np.float32],
    dx: float,
    dy: float,
    border: float,
    box: tuple[int, int, int, int] | None = None,
) -> npt.NDArray[np.float32]:
    """a(x + dx, y + dy) by bilinear interpolation, ``border`` outside; over ``box`` (y0, y1,
    x0, x1) of ``a``'s pixels only, where given."""
    y0, y1, x0, x1 = (0, a.shape[0], 0, a.shape[1]) if box is None else box
    m = np.array([[1.0, 0.0, dx + x0], [0.0, 1.0, dy + y0]])
    out = cv2.warpAffine(
        a,
        m,
        (x1 - x0, y1 - y0),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=border,
    )
    return np.asarray(out, np.float32).reshape((y1 - y0, x1 - x0, *a.shape[2:]))


def _smooth(values: npt.NDArray[np.float32], sigma: float) -> npt.NDArray[np.float32]:
    """A wide Gaussian blur, computed at 1/SCALE resolution."""
    rows, cols = values.shape[:2]
    small = cv2.resize(
        values, (max(1, cols // SCALE), max(1, rows // SCALE)), interpolation=cv2.INTER_AREA
    )
    small = cv2.GaussianBlur(small, (0, 0), max(sigma / SCALE, 0.5), borderType=cv2.BORDER_REFLECT)
    return np.asarray(cv2.resize(small, (cols, rows), interpolation=cv2.INTER_LINEAR), np.float32)


def _target_boxes(
    target: BoolArray, margin: int
) -> list[tuple[tuple[int, int, int, int], BoolArray]]:
    """The target's parts, each grown by ``margin`` px (the agreement maps' reach) and those
    that then touch merged: per part its box (y0, y1, x0, x1; the origin on the SCALE grid,
    as the agreement maps are computed) and its target pixels within the box. Each lattice
    vector is then warped over the boxes, not the whole canvas: a canvas of a 74 m wall
    has a thousand lattice vectors, and its trees and people cover a fraction of it."""
    size = 2 * margin + 1
    grown = cv2.dilate(target.astype(np.uint8), np.ones((size, size), np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(grown, connectivity=8)
    rows, cols = target.shape
    out = []
    for k in range(1, count):
        x, y, w, h = (int(v) for v in stats[k, :4])
        x0, y0 = (x // SCALE) * SCALE, (y // SCALE) * SCALE
        x1 = min(cols, -(-(x + w) // SCALE) * SCALE)
        y1 = min(rows, -(-(y + h) // SCALE) * SCALE)
        inside = target[y0:y1, x0:x1] & (labels[y0:y1, x0:x1] == k)
        if inside.any():
            out.append(((y0, y1, x0, x1), inside))
    return out


def copy_from_repeats(
    image: npt.NDArray[np.floating],
    target: BoolArray,
    source: BoolArray,
    lattice: Lattice,
    *,
    max_repeats: int = 3,
) -> RepeatCopy:
    """Each ``target`` pixel from the same lattice position in the repeats that were seen.

    For every lattice vector d (:meth:`Lattice.offsets`, the whole canvas), the repeat's
    value at x is image(x + d) (bilinear: the periods are sub-pixel), usable where x + d is
    ``source`` (all four neighbours). How well the repeat agrees with the wall *around* x is
    its local disagreement e_d(x): the summed |image(x) − image(x + d)| over the pixels where
    both are source, averaged by a Gaussian of AGREEMENT_SIGMA_SHARE × the longer period (so
    it reaches into the hole from its ring: a storey whose balconies the hole's storey does
    not have disagrees there). At each target pixel the repeats within AGREEMENT_SLACK × the
    best one's disagreement take part, the ``max_repeats`` best of them; the copy is their
    per-pixel, per-channel median (one repeat's odd blind or reflection is outvoted). A target
    pixel with no usable repeat is not copied. The maps are computed over the target's parts
    (:func:`_target_boxes`), each with the maps' reach around it."""
    if max_repeats < 1:
        raise InputError(f"the repeats per lattice copy must be at least 1 (got {max_repeats})")
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[..., None]
    rows, cols, channels = img.shape
    copied = np.zeros((rows, cols), bool)
    values = img.copy()
    repeats = np.zeros((rows, cols), np.int32)
    spread = np.zeros((rows, cols), np.float32)
    if not lattice.found or not target.any():
        return RepeatCopy(values, copied, repeats, spread)
    periods = [p for p in (lattice.x.period_px, lattice.y.period_px) if p is not None]
    sigma = AGREEMENT_SIGMA_SHARE * max(periods)
    src = source.astype(np.float32)
    offsets = lattice.offsets(cols, rows)
    sum_channels = np.ones((1, channels), np.float32)
    img = np.ascontiguousarray(img)
    for box, inside in _target_boxes(target, math.ceil(4 * sigma) + SCALE):
        y0, y1, x0, x1 = box
        ys, xs = np.nonzero(inside)
        n, every = len(ys), np.arange(len(ys))
        # The max_repeats best-agreeing repeats so far at each target pixel, kept as the
        # vectors go by (a later one displaces the worst kept only when it agrees better):
        # a long wall has hundreds of vectors, and all their samples of every target pixel
        # would not fit in memory.
        kept_err = np.full((max_repeats, n), np.inf, np.float32)
        kept = np.zeros((max_repeats, n, channels), np.float32)
        for dx, dy in offsets:
            ok = _shifted(src, dx, dy, 0.0, box) >= 0.999
            if not ok[ys, xs].any():
                continue
            shifted = _shifted(img, dx, dy, 0.0, box).reshape(y1 - y0, x1 - x0, channels)
            both = (ok & source[y0:y1, x0:x1]).astype(np.float32)
            # Σ over channels of |image − repeat| by OpenCV (NumPy's sum over a last axis of
            # three is eight times slower), where both are source.
            diff = cv2.transform(cv2.absdiff(img[y0:y1, x0:x1], shifted), sum_channels)
            diff = diff.reshape(y1 - y0, x1 - x0) * both
            den = _smooth(both, sigma)[ys, xs]
            num = _smooth(diff, sigma)[ys, xs]
            with np.errstate(divide="ignore", invalid="ignore"):
                e = np.where((den > 1e-3) & ok[ys, xs], num / np.maximum(den, 1e-3), np.inf)
            worst = np.argmax(kept_err, axis=0)
            better = np.flatnonzero(e < kept_err[worst, every])
            kept_err[worst[better], better] = e[better]
            kept[worst[better], better] = shifted[ys[better], xs[better]]
        best = kept_err.min(axis=0)
        use = np.isfinite(kept_err) & (kept_err <= AGREEMENT_SLACK * best + 1e-6)
        any_used = use.any(axis=0)
        if not any_used.any():
            continue
        picked = np.where(use[..., None], kept, np.nan)[:, any_used]
        with np.errstate(all="ignore"):
            med = np.nanmedian(picked, axis=0)
            dev = np.nanmedian(np.abs(picked - med[None]), axis=0).sum(axis=1)
        yy, xx = ys[any_used] + y0, xs[any_used] + x0
        values[yy, xx] = med
        copied[yy, xx] = True
        repeats[yy, xx] = use[:, any_used].sum(axis=0)
        spread[yy, xx] = dev
    return RepeatCopy(values, copied, repeats, spread)
