"""Criminisi–Pérez–Toyama exemplar inpainting, and timeline inpainting on top of it.

**CPT** (Criminisi, Pérez, Toyama, IEEE TIP 2004). The target region Ω is filled from its
border inward. The front pixel with the highest priority P(p) = C(p)·D(p) goes first:
C(p) is the mean confidence over the patch Ψp (known pixels start at 1, target pixels at 0;
a filled pixel takes the confidence of the patch it was filled in), D(p) = |∇I⊥(p)·n(p)| / α
the strength of the isophote hitting the front (n the front's normal, ∇I averaged over the
known pixels near p, α = 255). Its best exemplar is the source patch Ψq, entirely inside the
original source region Φ and within ``radius`` of p, with the smallest SSD over the pixels Ψp
already knows; Ψq's pixels are copied into Ψp's unknown ones.

Speed: the SSD of every candidate at once is ``cv2.matchTemplate(TM_SQDIFF, mask=…)`` over
the search window cropped to the radius; the map of valid source centres (patch fully in Φ)
is computed once by an erosion; confidence means, data terms and the front are updated only
in a small window around each filled patch. No Python loop visits pixels.

**Timeline inpainting** (Korah & Rasmussen). For a mosaic, every canvas pixel also has a
*timeline* — the registered frames that saw it. Stage 1 uses the same priority order, but
each target patch is copied from the one timeline patch Ψp^t most likely to be background
(the highest mean background likelihood over the patch's unknown pixels), and the filled
pixels' confidence becomes that likelihood. A patch whose timeline patches all fall below
``tau_back`` waits. When only waiting patches are left on the front, stage 2 — plain CPT on
what remains, from the stage-1 result — finishes the job.

**The lattice** (``lattice``: a :class:`~.lattice.Lattice` the facade repeats on). Stage 2 (and
:func:`cpt_inpaint`) then works in three steps: (1) every target pixel that the same lattice
position in a seen repeat reaches is copied from the repeats
(:func:`~.lattice.copy_from_repeats`: the best-agreeing ones' per-pixel median, from the
original source region only); (2) CPT on what is left, each patch's exemplar searched only
at the lattice's offsets from it (± LATTICE_JITTER_PX: the periods are measured, a rectified
wall is not perfectly regular); (3) plain CPT for a patch no lattice offset offers a source
patch to. Steps (1) and (2) mark their pixels ``LATTICE``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import GiveUpError, InputError

from .lattice import Lattice, copy_from_repeats
from .provenance import N_FULL, Provenance

FloatArray = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]
ALPHA = 255.0
STRIPE_ROWS = 8
DATA_EPS = 1e-3
"""Added to D(p) so that on flat texture the order still follows confidence."""
LATTICE_JITTER_PX = 2
"""CPT on the lattice searches each lattice offset's source patch within this many pixels."""

TimelinePatches = Callable[[int, int, int, int], tuple[FloatArray, BoolArray, FloatArray]]
"""(y0, y1, x0, x1) → (N, h, w, C) samples, (N, h, w) validity, (N, h, w) background likelihood."""


@dataclass
class InpaintResult:
    image: FloatArray
    confidence: FloatArray
    filled: BoolArray
    """Pixels that were target and are now filled."""
    steps: int
    timeline_steps: int = 0
    waiting: int = 0
    """Stage 1 only: target pixels left for stage 2."""
    stage1: FloatArray | None = None
    """Stage 1 only: the image after stage 1, before stage 2 filled the waiting pixels."""
    kept: int = 0
    """Stage 1 only: waiting pixels left as they were (``keep``) instead of stage 2."""
    unfilled: int = 0
    """Target pixels left as they came (the median) when stage 2 reached its step budget."""
    how: npt.NDArray[np.uint8] | None = None
    """Per pixel, how it got its value (:class:`~.provenance.Provenance` codes): ``TIMELINE``,
    ``LATTICE``, ``CPT``, ``BACKGROUND_MEDIAN`` (``keep``) or ``UNFILLED`` for target pixels,
    ``MEDIAN`` elsewhere (the caller marks what no frame saw)."""
    lattice_copied: int = 0
    """With a lattice: target pixels copied from the lattice's repeats (step 1 of stage 2)."""
    lattice_steps: int = 0
    """With a lattice: of ``steps``, the patches whose exemplar was at a lattice offset."""


class _Fill:
    """Shared state of a fill: image, known pixels, confidence, and the priority maps."""

    def __init__(
        self,
        image: npt.NDArray[Any],
        target: BoolArray,
        patch: int,
        source: BoolArray | None,
        confidence: FloatArray | None,
    ) -> None:
        if patch < 3 or patch % 2 == 0:
            raise InputError(f"patch size must be odd and at least 3 (got {patch})")
        if image.shape[:2] != target.shape:
            raise InputError(f"image {image.shape[:2]} and mask {target.shape} differ in size")
        self.img = image.astype(np.float32).copy()
        if self.img.ndim == 2:
            self.img = self.img[..., None]
        self.h = patch // 2
        self.patch = patch
        self.known = ~target.astype(bool)
        if source is not None:
            self.known &= source
        self.source = self.known.copy()
        """The original source region (what a lattice repeat may be copied from)."""
        self.lattice_steps = 0
        self.target = target.astype(bool).copy()
        self.start_target = self.target.copy()
        self.conf = (
            confidence.astype(np.float32).copy()
            if confidence is not None
            else self.known.astype(np.float32)
        )
        self.conf[self.target] = 0.0
        self.how = np.where(self.target, Provenance.UNFILLED, Provenance.MEDIAN).astype(np.uint8)
        src = self.known.astype(np.uint8)
        kernel = np.ones((patch, patch), np.uint8)
        self.valid_source = (
            cv2.erode(src, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
        )
        rows, cols = self.target.shape
        # Priorities in stripes of STRIPE_ROWS rows, padded with −1, and each stripe's maximum:
        # the highest-priority pixel is found in one stripe, not the whole canvas (the first
        # stripe holding the maximum holds its first occurrence in row-major order, the pixel
        # a whole-canvas argmax would pick).
        stripes = -(-rows // STRIPE_ROWS)
        self.priority = np.full((stripes * STRIPE_ROWS, cols), -1.0, np.float32)
        self.stripe_max = np.full(stripes, -1.0, np.float32)
        self.waiting = np.zeros((rows, cols), bool)
        self._update(0, rows, 0, cols)

    # The priority maps, recomputed in a window (with a margin for the filters' support).
    def _update(self, y0: int, y1: int, x0: int, x1: int) -> None:
        """Recompute priorities of every pixel whose patch or front status a change in
        (y0:y1, x0:x1) can affect: the rectangle grown by h + 1."""
        rows, cols = self.target.shape
        g = self.h + 1
        y0, y1, x0, x1 = max(0, y0 - g), min(rows, y1 + g), max(0, x0 - g), min(cols, x1 + g)
        m = self.h + 3
        ya, yb, xa, xb = max(0, y0 - m), min(rows, y1 + m), max(0, x0 - m), min(cols, x1 + m)
        known = self.known[ya:yb, xa:xb]
        kf = known.astype(np.float32)
        conf_mean = cv2.boxFilter(
            self.conf[ya:yb, xa:xb],
            -1,
            (self.patch, self.patch),
            normalize=True,
            borderType=cv2.BORDER_CONSTANT,
        )
        gray = self.img[ya:yb, xa:xb].mean(axis=2)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)
        good = (
            cv2.erode(known.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        )  # gradient from known pixels only
        gx, gy = np.where(good, gx, 0), np.where(good, gy, 0)
        cnt = cv2.boxFilter(good.astype(np.float32), -1, (5, 5), normalize=False)
        mgx = cv2.boxFilter(gx, -1, (5, 5), normalize=False) / np.maximum(cnt, 1)
        mgy = cv2.boxFilter(gy, -1, (5, 5), normalize=False) / np.maximum(cnt, 1)
        blur = cv2.GaussianBlur(kf, (5, 5), 1.0)
        nx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)
        ny = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)
        norm = np.maximum(np.hypot(nx, ny), 1e-6)
        data = np.abs(-mgy * nx / norm + mgx * ny / norm) / (
            4.0 * ALPHA
        )  # isophote ⟂ gradient, Sobel gain 4
        dil = cv2.dilate(known.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        front = self.target[ya:yb, xa:xb] & dil & ~self.waiting[ya:yb, xa:xb]
        pri = np.where(front, conf_mean * (data + DATA_EPS), -1.0)
        # write back only the inner window, whose filters saw their whole support
        iy0, iy1 = y0 - ya, y0 - ya + (y1 - y0)
        ix0, ix1 = x0 - xa, x0 - xa + (x1 - x0)
        self.priority[y0:y1, x0:x1] = pri[iy0:iy1, ix0:ix1]
        self._restripe(y0, y1)

    def _restripe(self, y0: int, y1: int) -> None:
        s0, s1 = y0 // STRIPE_ROWS, -(-y1 // STRIPE_ROWS)
        block = self.priority[s0 * STRIPE_ROWS : s1 * STRIPE_ROWS].reshape(s1 - s0, -1)
        self.stripe_max[s0:s1] = block.max(axis=1)

    def next_front(self) -> tuple[int, int] | None:
        s = int(np.argmax(self.stripe_max))
        if self.stripe_max[s] < 0:
            return None
        stripe = self.priority[s * STRIPE_ROWS : (s + 1) * STRIPE_ROWS]
        dy, x = divmod(int(np.argmax(stripe)), stripe.shape[1])
        return s * STRIPE_ROWS + dy, x

    def patch_bounds(self, py: int, px: int) -> tuple[int, int, int, int]:
        rows, cols = self.target.shape
        return (
            max(0, py - self.h),
            min(rows, py + self.h + 1),
            max(0, px - self.h),
            min(cols, px + self.h + 1),
        )

    def confidence_at(self, y0: int, y1: int, x0: int, x1: int) -> float:
        return float(self.conf[y0:y1, x0:x1].mean())

    def copy_in(
        self,
        y0: int,
        y1: int,
        x0: int,
        x1: int,
        pixels: npt.NDArray[Any],
        conf: FloatArray | float,
        how: Provenance,
    ) -> None:
        holes = self.target[y0:y1, x0:x1].copy()
        self.img[y0:y1, x0:x1][holes] = pixels[holes]
        self.how[y0:y1, x0:x1][holes] = how
        c = conf if np.isscalar(conf) else np.asarray(conf)[holes]
        self.conf[y0:y1, x0:x1][holes] = c
        self.known[y0:y1, x0:x1] |= holes
        self.target[y0:y1, x0:x1] &= ~holes
        self.waiting[y0:y1, x0:x1] &= ~holes
        self._update(y0, y1, x0, x1)

    def copy_mask(
        self, mask: BoolArray, pixels: npt.NDArray[Any], conf: FloatArray, how: Provenance
    ) -> int:
        """Copy ``pixels`` into the target pixels of ``mask`` (whole-canvas arrays) at once;
        how many there were."""
        take = self.target & mask
        self.img[take] = pixels.reshape(self.img.shape)[take]
        self.how[take] = how
        self.conf[take] = conf[take]
        self.known[take] = True
        self.target[take] = False
        self.waiting[take] = False
        rows, cols = self.target.shape
        self._update(0, rows, 0, cols)
        return int(take.sum())

    def wait(self, py: int, px: int) -> None:
        self.waiting[py, px] = True
        self.priority[py, px] = -1.0
        self._restripe(py, py + 1)

    def release_waiting(self) -> None:
        self.waiting[:] = False
        rows, cols = self.target.shape
        self._update(0, rows, 0, cols)

    def settle(self, mask: BoolArray, confidence: float) -> int:
        """Accept the image as it is at the target pixels in ``mask``; how many there were."""
        take = self.target & mask
        self.how[take] = Provenance.BACKGROUND_MEDIAN
        self.target[take] = False
        self.known[take] = True
        self.conf[take] = confidence
        rows, cols = self.target.shape
        self._update(0, rows, 0, cols)
        return int(take.sum())


def _template(st: _Fill, y0: int, y1: int, x0: int, x1: int) -> tuple[FloatArray, FloatArray]:
    """The target patch (y0:y1, x0:x1) and its mask of known pixels, per channel."""
    template = st.img[y0:y1, x0:x1]
    tmask = np.repeat(st.known[y0:y1, x0:x1, None].astype(np.float32), template.shape[2], axis=2)
    return template, tmask


def _best_exemplar(
    st: _Fill,
    y0: int,
    y1: int,
    x0: int,
    x1: int,
    py: int,
    px: int,
    radius: int,
    patch: tuple[FloatArray, FloatArray],
) -> tuple[int, int] | None:
    """Centre of the best source patch for the target patch (y0:y1, x0:x1) around (py, px)
    (``patch``: its :func:`_template`)."""
    rows, cols = st.target.shape
    template, tmask = patch
    th, tw = y1 - y0, x1 - x0
    for r in (radius, max(rows, cols)):
        wy0, wy1 = max(0, py - r - st.h), min(rows, py + r + st.h + 1)
        wx0, wx1 = max(0, px - r - st.h), min(cols, px + r + st.h + 1)
        window = st.img[wy0:wy1, wx0:wx1]
        if window.shape[0] < th or window.shape[1] < tw:
            continue
        ssd = cv2.matchTemplate(window, template, cv2.TM_SQDIFF, mask=tmask)
        # template top-left (i, j) in the window ↔ source centre (wy0 + i + py − y0, wx0 + j + px − x0)
        cy = wy0 + np.arange(ssd.shape[0])[:, None] + (py - y0)
        cx = wx0 + np.arange(ssd.shape[1])[None, :] + (px - x0)
        inside = (cy < rows) & (cx < cols)
        ok = inside & st.valid_source[np.minimum(cy, rows - 1), np.minimum(cx, cols - 1)]
        ok &= (cy - py) ** 2 + (cx - px) ** 2 <= r * r
        ssd = np.where(ok & np.isfinite(ssd), ssd, np.inf)
        best = int(np.argmin(ssd))
        if np.isfinite(ssd.flat[best]):
            i, j = divmod(best, ssd.shape[1])
            return int(cy[i, 0]), int(cx[0, j])
    return None


def _lattice_exemplar(
    st: _Fill,
    y0: int,
    y1: int,
    x0: int,
    x1: int,
    py: int,
    px: int,
    offsets: Sequence[tuple[float, float]],
    patch: tuple[FloatArray, FloatArray],
) -> tuple[int, int] | None:
    """Centre of the best source patch at one of the lattice's ``offsets`` from (py, px)
    (± LATTICE_JITTER_PX), or None where no offset offers one."""
    rows, cols = st.target.shape
    template, tmask = patch
    j = LATTICE_JITTER_PX
    best, best_ssd = None, np.inf
    for dx, dy in offsets:
        qy, qx = round(py + dy), round(px + dx)
        wy0, wx0 = qy - j - (py - y0), qx - j - (px - x0)
        wy1, wx1 = qy + j + (y1 - py), qx + j + (x1 - px)
        if wy0 < 0 or wx0 < 0 or wy1 > rows or wx1 > cols:
            continue
        ok = st.valid_source[qy - j : qy + j + 1, qx - j : qx + j + 1]
        if not ok.any():
            continue
        ssd = cv2.matchTemplate(st.img[wy0:wy1, wx0:wx1], template, cv2.TM_SQDIFF, mask=tmask)
        ssd = np.where(ok & np.isfinite(ssd), ssd, np.inf)
        k = int(np.argmin(ssd))
        if ssd.flat[k] < best_ssd:
            i, m = divmod(k, ssd.shape[1])
            best, best_ssd = (qy - j + i, qx - j + m), float(ssd.flat[k])
    return best


def _run_cpt(
    st: _Fill,
    radius: int,
    progress: Callable[[int, int], None] | None,
    total: int,
    max_steps: int | None = None,
    lattice: Lattice | None = None,
) -> int:
    steps = 0
    rows, cols = st.target.shape
    offsets = None if lattice is None else lattice.offsets(cols, rows)
    while True:
        if max_steps is not None and steps >= max_steps:
            return steps  # the rest of the target keeps what it came with
        p = st.next_front()
        if p is None:
            if st.target.any():
                raise GiveUpError(
                    f"{int(st.target.sum())} target pixels cannot be reached from any known pixel"
                )
            return steps
        py, px = p
        y0, y1, x0, x1 = st.patch_bounds(py, px)
        patch = _template(st, y0, y1, x0, x1)
        q = None
        if offsets is not None:
            q = _lattice_exemplar(st, y0, y1, x0, x1, py, px, offsets, patch)
        how, conf = Provenance.LATTICE, st.confidence_at(y0, y1, x0, x1) / N_FULL
        if q is None:
            q = _best_exemplar(st, y0, y1, x0, x1, py, px, radius, patch)
            how, conf = Provenance.CPT, st.confidence_at(y0, y1, x0, x1)
        else:
            st.lattice_steps += 1
        if q is None:
            raise GiveUpError(
                "no source patch lies fully in the known region: the hole is too large for the patch size"
            )
        qy, qx = q
        src = st.img[qy - (py - y0) : qy + (y1 - py), qx - (px - x0) : qx + (x1 - px)]
        st.copy_in(y0, y1, x0, x1, src, conf, how)
        steps += 1
        if progress is not None and steps % 25 == 0:
            progress(total - int(st.target.sum()), total)


def cpt_inpaint(
    image: npt.NDArray[Any],
    target: BoolArray,
    *,
    patch: int = 11,
    radius: int = 150,
    source: BoolArray | None = None,
    lattice: Lattice | None = None,
    lattice_repeats: int = 3,
    lattice_tau: float = 1.0,
    progress: Callable[[int, int], None] | None = None,
) -> InpaintResult:
    """Fill ``target`` in ``image`` by CPT exemplar inpainting (see the module docstring).

    ``source`` (optional) restricts where exemplars come from, e.g. to canvas pixels that a
    frame saw. With a ``lattice`` (that found a period), the lattice's repeats first, then CPT
    on its offsets, then plain CPT (the module docstring; ``lattice_repeats`` and
    ``lattice_tau`` as for :func:`timeline_inpaint`).
    """
    st = _Fill(image, target, patch, source, None)
    total = int(st.target.sum())
    use = lattice if lattice is not None and lattice.found else None
    copied = _lattice_copy(st, use, lattice_repeats, lattice_tau) if use is not None else 0
    steps = _run_cpt(st, radius, progress, total, lattice=use)
    return InpaintResult(
        st.img,
        st.conf,
        st.start_target,
        steps,
        how=st.how,
        lattice_copied=copied,
        lattice_steps=st.lattice_steps,
    )


def _lattice_copy(st: _Fill, lattice: Lattice, repeats: int, tau: float) -> int:
    """Step 1 of stage 2 with a lattice: the target pixels the repeats reach, copied from
    them with their confidence (:mod:`.provenance`: support × agreement)."""
    copy = copy_from_repeats(st.img, st.target, st.source, lattice, max_repeats=repeats)
    support = np.minimum(copy.repeats, N_FULL).astype(np.float32) / N_FULL
    agree = 1.0 / (1.0 + np.square(copy.spread / (2.0 * max(tau, 1e-6))))
    return st.copy_mask(copy.copied, copy.values, support * agree, Provenance.LATTICE)


def timeline_inpaint(
    image: npt.NDArray[Any],
    target: BoolArray,
    timeline: TimelinePatches,
    *,
    tau_back: float = 0.5,
    patch: int = 11,
    radius: int = 150,
    source: BoolArray | None = None,
    stage2: bool = True,
    keep: BoolArray | None = None,
    max_steps: int | None = None,
    lattice: Lattice | None = None,
    lattice_repeats: int = 3,
    lattice_tau: float = 1.0,
    progress: Callable[[int, int], None] | None = None,
) -> InpaintResult:
    """Stage 1 from the timelines, then (``stage2``) plain CPT on what is left — except the
    pixels in ``keep``, which keep the value they came with (the pipeline passes the pixels
    whose median looks like background: flagged by parallax or misregistration, not hidden
    by an occluder, they are better left as the median than rebuilt from elsewhere). Stage 2
    takes at most ``max_steps`` patches; what is left then keeps its value (``unfilled``).

    With a ``lattice`` that found a period, stage 2 first copies from the lattice's repeats
    (at most ``lattice_repeats`` of them a pixel; ``lattice_tau``: the noise rule's flat
    threshold, grey levels summed over channels, that their spread is measured against),
    then runs CPT on the lattice's offsets, then plain CPT (the module docstring)."""
    st = _Fill(image, target, patch, source, None)
    total = int(st.target.sum())
    t_steps = 0
    while True:
        p = st.next_front()
        if p is None:
            break
        py, px = p
        y0, y1, x0, x1 = st.patch_bounds(py, px)
        samples, valid, p_back = timeline(y0, y1, x0, x1)
        holes = st.target[y0:y1, x0:x1]
        if len(samples) == 0 or not holes.any():
            st.wait(py, px)
            continue
        covers = np.all(
            valid | ~holes[None], axis=(1, 2)
        )  # the frame saw every hole pixel of the patch
        score = np.where(covers, (p_back * holes[None]).sum(axis=(1, 2)) / holes.sum(), -1.0)
        best = int(np.argmax(score))
        if score[best] < tau_back:
            st.wait(py, px)
            continue
        st.copy_in(y0, y1, x0, x1, samples[best], p_back[best], Provenance.TIMELINE)
        t_steps += 1
        if progress is not None and t_steps % 25 == 0:
            progress(total - int(st.target.sum()), total)
    waiting = int(st.target.sum())
    stage1 = st.img.copy()
    steps = 0
    kept = st.settle(keep, 0.5) if keep is not None and waiting else 0
    copied = 0
    if stage2 and waiting - kept:
        st.release_waiting()
        use = lattice if lattice is not None and lattice.found else None
        if use is not None:
            copied = _lattice_copy(st, use, lattice_repeats, lattice_tau)
        steps = _run_cpt(st, radius, progress, total, max_steps, lattice=use)
    unfilled = int(st.target.sum())
    return InpaintResult(
        st.img,
        st.conf,
        st.start_target,
        steps,
        t_steps,
        waiting,
        stage1,
        kept,
        unfilled,
        st.how,
        copied,
        st.lattice_steps,
    )
