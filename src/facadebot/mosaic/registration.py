"""Frame-to-frame homographies of the dominant plane, chained to a reference frame.

For each consecutive pair (t, t+1) we estimate H with H·x_t ≈ x_{t+1} (pixel coordinates,
0-based, OpenCV convention):

1. **KLT** (video-rate frames): ``goodFeaturesToTrack`` corners tracked by pyramidal
   Lucas–Kanade forward and backward; tracks whose round trip misses by more than
   :data:`FB_MAX_PX` are dropped.
2. **SIFT** (frames metres apart, where tracking fails): descriptors matched with Lowe's
   ratio test. ``method="auto"`` tries KLT and falls back to SIFT when KLT fails; the result
   says which was used.
3. **Robust fit**: ``cv2.findHomography`` with LO-RANSAC (USAC_DEFAULT) at
   :data:`RANSAC_PX`, on grey images brightness-matched first (:func:`brightness_matched`:
   an exposure change breaks tracking otherwise); where a second plane fits what the first
   left out (a far tree's many features can outnumber the wall's), the one that leaves the
   images less misaligned is taken. A fit is refused — and the next
   method tried, or :class:`RegistrationError` raised — with fewer than :data:`MIN_INLIERS`
   inliers, an inlier ratio below :data:`MIN_INLIER_RATIO`, or a degenerate or wildly
   scaled H (see :func:`homography_problem`).
4. **Direct refinement** (optional): ``cv2.findTransformECCWithMask`` (MOTION_HOMOGRAPHY)
   started from the feature homography, with the pixels that disagree after it (the worst
   :data:`OCCLUDER_QUANTILE`, where occluders move differently) masked out. The refined H
   is kept only where it lowers the robust photometric error (median absolute difference
   over the unmasked overlap); both errors are reported. A pair the features already fit
   within :data:`ECC_SKIP_PX` (step 6's check) is left as it is.

The reference frame is ref = ⌈N/2⌉ (1-based, as in the paper), index ⌈N/2⌉ − 1 here; frames
before it are chained forward (H_{t→ref} = H_{ref−1→ref} ⋯ H_{t→t+1}), frames after it
through the inverses.

0. **Bursts as one view** (``same_view_px``, :mod:`.views`): consecutive frames taken standing
   still are one view; one of them goes through the steps here, each other one is registered
   to it alone.

5. **Direct to the reference** (where the frames overlap it): chaining accumulates each
   pair's error (a few pixels after eight pairs). With the chained H as the initial guess,
   the reference's corners are tracked straight into frame t (Lucas–Kanade from the predicted
   positions, forward–backward checked) and H_{t→ref} is fitted again. The direct estimate
   replaces the chained one when it has enough inliers, its reprojection residual is not
   worse, and it leaves the two images no more misaligned (:func:`local_misalignment`: a
   grid of windows weighs the wall by area, where a fit can be swayed by a far tree's many
   features); the result records which was kept (``direct``).
6. **Checked on the images**: every pair's final H is measured by :func:`local_misalignment`,
   the shift still left between the two images in a grid of small windows after warping —
   independent of the features that fitted it (on the Oxford wall it tells our H, 0.25–0.46
   px, from the published ground truth, 0.60–1.35 px).
7. **Frames that cannot be registered** (``drop_unregistrable``): left out, with the reason,
   when the frames either side register to each other past them, or at the sequence's ends;
   where the sequence breaks into groups that do not register to each other (a wall seen
   from guards far apart), the largest group makes the mosaic and the others are left out
   with the break named.
8. **A prior where the images cannot say** (``priors``, e.g. a robot's pose prediction in
   frames.json's ``to_reference``): a pair that neither KLT nor SIFT registers — frames of a
   wall taken from two guards far apart, a blank stretch of plaster — is matched once more
   with SIFT after the second frame is warped by the homography the priors predict
   (:func:`guided_pair`: the prediction takes the perspective out, the features the
   prediction's error; method ``sift, guided by the prior``) — as is a pair SIFT did match,
   or KLT did with more than :data:`GUIDED_KLT_PX` of misalignment, where the guided match
   aligns the images no worse (across a wide baseline SIFT's own is 1–6 px off, the guided
   one 0.1–0.5 px); where that fails too it gets
   the homography the priors predict between the two frames, refined by ECC and kept only when the
   refinement converges and leaves the images no worse aligned than the prediction did
   (``method`` ``prior`` in the pair's record; its ``misalignment_px`` says how well).
   With ``prior_gate_px`` the priors are trusted that far: a pair the prediction says does
   not overlap at all is joined by it as predicted (nothing to refine or measure), instead of
   breaking the sequence into groups.
9. **Gated by the prior** (``prior_gate_px``): a frame whose H_{t→ref} lands farther than
   the gate from where its prior puts it — a repetitive facade registered one window period
   off matches itself on the images, so no image check can tell — is placed by its prior
   instead, re-fitted against the reference from there where they overlap (kept when it
   stays within the gate); ``Registration.placed_by_prior`` says which and why. Where the
   priors carry their own covariance (frames.json's ``to_reference_cov_px2``) the gate is a
   χ² test of the offset's Mahalanobis distance (:class:`PriorGate`) instead of the fixed
   px. With the joint fit a prior never overrules a frame whose pairs close their loops
   unless the images support it too (re-fitted from it on the reference, within the gate,
   matching better): otherwise the prior is refused (``Registration.prior_refused``).
10–12. **All pairs, loop checks, one joint fit** (``joint``, :mod:`.graph`): the chain above
   is only the first estimate; every frame is registered to its most-overlapping frames too,
   the pairs whose loops i → j → k → i do not close are rejected, and all the homographies
   are fitted at once over the rest (robust least squares, the reference fixed); a frame no
   consistent pair joins is placed by its prior or dropped, with the reason
   (``Registration.graph`` holds every pair with its checks).
13. **One camera pose per frame** (``cameras``, :mod:`.calibrated`): where every frame's
   intrinsics and prior pose are known, the joint fit's result is fitted again as camera
   poses — the pairs then hold over the whole wall, and a pair no camera poses give is
   rejected.
14. **Decided by the images, or by a prior** (``repeat_check``, :mod:`.aliasing`): a facade of
   identical windows moving near its period aliases every pair alike, and no loop closes any
   worse. Each frame must be joined to the reference (or to a frame a trusted prior places)
   by pairs whose images decide: shifted against each other to every other place their
   correlation peaks, they agree worse there (median difference) than where registered. A
   frame no such chain joins is left out with the reason — the images would place it as well
   a repeat off.
"""

from __future__ import annotations

import itertools
import logging
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .parallel import parallel_map

if TYPE_CHECKING:
    from .calibrated import CameraPrior

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[Any]
log = logging.getLogger(__name__)

FB_MAX_PX = 1.0
MIN_INLIERS = 12
MIN_INLIER_RATIO = 0.25
RANSAC_PX = 1.0
FIT_METHOD = cv2.USAC_DEFAULT
"""LO-RANSAC with a 1 px inlier threshold. KLT and SIFT positions are good to a fraction of a
pixel, so 1 px separates the wall's plane from a far tree's, whose features move a few pixels
differently between frames. A threshold of several pixels — or MAGSAC, which marginalises over
noise scales up to its threshold — counts both planes' features as inliers and returns a
compromise between them, off the wall by pixels (``bench/mosaic.py`` measures the error
against the true homographies)."""
OCCLUDER_QUANTILE = 0.2
ECC_SKIP_PX = 0.15
"""A pair the features already fit this well (:func:`local_misalignment`, median px) is not
refined by ECC: on the rendered sequences with true homographies ECC moves such a pair by
hundredths of a pixel (every sequence of bench/mosaic.py's registration section within 0.1 px
of its error with ECC everywhere), at 25 ms a pair at 360×240 and 0.1–0.4 s at 640×480."""
GUIDED_KLT_PX = 0.5
"""A KLT pair that leaves the images more misaligned than this (px, :func:`local_misalignment`)
is matched guided by the prior too (KLT across a guard's baseline: 2 px, its loops failing;
video-rate and burst pairs: 0.03 px)."""
GUIDED_TIE_PX = 0.1
"""A guided match is taken over a plain SIFT one unless the plain one leaves the images this
much (px, :func:`local_misalignment`) better aligned."""
CALIBRATION_MISFIT_PX = 1.5
"""The calibrated fit (step 13) is used only where it leaves the image pairs within this of
their own homographies (median over the pairs of each one's largest residual, px): on the
demo's walls 0.2–0.6 px; a camera whose intrinsics are wrong leaves them all off alike."""
MAX_SCALE = 6.0
"""|det| of the affine part of H outside [1/MAX_SCALE², MAX_SCALE²] is a wild scale."""


class RegistrationError(InputError):
    """Two frames could not be registered (too little overlap or texture, or a bad fit)."""


@dataclass(frozen=True)
class PairResult:
    """H maps pixels of frame ``i`` to frame ``j`` (j = i + 1, or i + 2 past a dropped frame)."""

    i: int
    j: int
    homography: FloatArray
    method: str
    matches: int
    inliers: int
    residual_px: float
    """Median reprojection error of the inliers."""
    ecc: dict[str, Any] = field(default_factory=dict)
    misalignment_px: float = math.nan
    """:func:`local_misalignment` of the final H (NaN where no patch counted)."""
    misalignment_patches: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            "i": self.i,
            "j": self.j,
            "method": self.method,
            "matches": self.matches,
            "inliers": self.inliers,
            "residual_px": round(self.residual_px, 4),
            "ecc": self.ecc,
            "misalignment_px": (
                None if math.isnan(self.misalignment_px) else round(self.misalignment_px, 4)
            ),
            "misalignment_patches": self.misalignment_patches,
            "homography": np.round(self.homography, 10).tolist(),
        }


@dataclass(frozen=True)
class Registration:
    """The registered frames, indexed by their place among the frames used (which are all the
    frames unless some could not be registered and were dropped)."""

    reference: int
    """0-based index of the reference frame among the frames used."""
    to_reference: list[FloatArray]
    """H_{t→ref} for every frame used."""
    pairs: list[PairResult]
    """Consecutive used frames (of views, with ``same_view_px``), then each other frame of a
    view to its view's frame; their ``i`` and ``j`` are indices into the input frames."""
    direct: list[bool] = field(default_factory=list)
    """Per frame used: whether H_{t→ref} was re-fitted straight against the reference."""
    frames: list[int] = field(default_factory=list)
    """The input index of every frame used."""
    dropped: dict[int, str] = field(default_factory=dict)
    """Input frames left out because they could not be registered, with the reason."""
    placed_by_prior: dict[int, str] = field(default_factory=dict)
    """Input frames whose registration was replaced by their prior (the gate), and why."""
    graph: list[Any] = field(default_factory=list)
    """With the joint fit (steps 10–12): every pair measured, a :class:`.graph.Edge` with its
    loop checks, rejection and residual after the fit; empty when chained."""
    prior_refused: dict[int, str] = field(default_factory=dict)
    """Input frames whose prior the gate found inconsistent with a registration the loop
    checks vouch for, and which kept the registration, and why."""
    placement_sigma_px: dict[int, float] = field(default_factory=dict)
    """With the joint fit: input frame → 1 σ of its placement relative to the reference, in
    its own pixels (:func:`.graph.placement_sigma_px`; a frame of a view takes its view's);
    the frames placed by their prior after the fit have none."""
    calibrated: str = ""
    """With ``cameras`` (step 13): how the frames were fitted as camera poses, or why the
    eight-number fit was kept (the calibration does not fit the images); empty without."""


def gray(image: Image) -> Image:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def brightness_matched(image: Image, like: Image) -> Image:
    """``image`` (grey, uint8) with the mean and spread of ``like``: frames taken under another
    exposure (auto-exposure reacting to sky or shade, ±30 % and more) track and match as if
    taken under the same one — tracking assumes constant brightness. Gain and offset are
    global, as an exposure change is; the exposure stage of the pipeline fits them properly
    later, per channel, on the registered overlap."""
    x = image.astype(np.float32)
    mean, std = float(x.mean()), float(x.std())
    target_mean, target_std = float(like.mean()), float(like.std())
    if std < 1e-3:
        return image
    y = (x - mean) * (target_std / std) + target_mean
    return np.asarray(np.clip(y + 0.5, 0, 255), dtype=np.uint8)


def homography_problem(h: FloatArray, shape: tuple[int, ...]) -> str | None:
    """Why ``h`` cannot be a frame-to-frame motion of the facade, or ``None``."""
    if not np.all(np.isfinite(h)) or abs(h[2, 2]) < 1e-12:
        return "not finite"
    h = h / h[2, 2]
    det = float(np.linalg.det(h[:2, :2]))
    if not (1.0 / MAX_SCALE**2 < det < MAX_SCALE**2):
        return f"scale out of range (|A| = {det:.3g})"
    rows, cols = shape[:2]
    corners = np.array([[0, 0], [cols, 0], [cols, rows], [0, rows]], dtype=np.float64).reshape(
        -1, 1, 2
    )
    warped = cv2.perspectiveTransform(corners, h).reshape(-1, 2)
    w = np.hstack([corners.reshape(-1, 2), np.ones((4, 1))]) @ h[2]
    if np.any(w <= 0):
        return "the frame's corners go behind the camera"
    edges = np.roll(warped, -1, axis=0) - warped
    cross = (
        edges[:, 0] * np.roll(edges, -1, axis=0)[:, 1]
        - edges[:, 1] * np.roll(edges, -1, axis=0)[:, 0]
    )
    if not (np.all(cross > 0) or np.all(cross < 0)):
        return "the warped frame is not convex (a fold)"
    return None


def _fit(
    src: FloatArray,
    dst: FloatArray,
    shape: tuple[int, ...],
    images: tuple[Image, Image] | None = None,
) -> tuple[FloatArray, int, float] | str:
    """The robust homography of the matches, or why there is none. With ``images`` (the two
    frames), a second plane fitted to what the first left out — a far tree with many features
    can outnumber the wall's — is taken instead when it has at least a quarter of the first's
    inliers and leaves the images less misaligned (:func:`local_misalignment` weighs by area)."""
    if len(src) < MIN_INLIERS:
        return f"{len(src)} matches, fewer than {MIN_INLIERS}"
    first = _plane(src, dst, shape)
    if isinstance(first, str):
        return first
    h, inl = first
    n = int(inl.sum())
    if n < MIN_INLIERS or n < MIN_INLIER_RATIO * len(src):
        return f"{n} inliers of {len(src)} matches"
    enough = max(MIN_INLIERS, n // 4)
    if images is not None and (~inl).sum() >= enough:
        second = _plane(src[~inl], dst[~inl], shape)
        if not isinstance(second, str) and second[1].sum() >= enough:
            a, b = images
            if local_misalignment(a, b, second[0])[0] < local_misalignment(a, b, h)[0]:
                rest = ~inl
                h, inl = second[0], np.zeros_like(inl)
                inl[rest] = second[1]
                n = int(inl.sum())
    proj = cv2.perspectiveTransform(src[inl].reshape(-1, 1, 2), h).reshape(-1, 2)
    residual = float(np.median(np.hypot(*(proj - dst[inl]).T)))
    return h, n, residual


def _plane(
    src: FloatArray, dst: FloatArray, shape: tuple[int, ...]
) -> tuple[FloatArray, npt.NDArray[np.bool_]] | str:
    """One robust homography fit and its inlier mask, or why it failed."""
    h, mask = cv2.findHomography(src, dst, FIT_METHOD, RANSAC_PX, maxIters=5000, confidence=0.999)
    if h is None or mask is None:
        return "no homography fits the matches"
    problem = homography_problem(h, shape)
    if problem:
        return problem
    return h / h[2, 2], mask.ravel().astype(bool)


def klt_matches(a: Image, b: Image) -> tuple[FloatArray, FloatArray]:
    """Corners of ``a`` tracked into ``b`` with a forward–backward check."""
    if a.shape != b.shape:  # tracking needs frames of one size; descriptors do not
        return np.zeros((0, 2)), np.zeros((0, 2))
    pts = cv2.goodFeaturesToTrack(
        a, maxCorners=1500, qualityLevel=0.005, minDistance=6, blockSize=7
    )
    if pts is None:
        return np.zeros((0, 2)), np.zeros((0, 2))
    params: dict[str, Any] = {
        "winSize": (21, 21),
        "maxLevel": 4,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    }
    fwd, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, pts, None, **params)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, fwd, None, **params)
    ok = (
        (st1.ravel() == 1)
        & (st2.ravel() == 1)
        & (np.hypot(*(back - pts).reshape(-1, 2).T) < FB_MAX_PX)
    )
    return pts.reshape(-1, 2)[ok].astype(np.float64), fwd.reshape(-1, 2)[ok].astype(np.float64)


_SIFT = threading.local()  # one detector per thread (pairs are registered side by side)


def sift_matches(
    a: Image, b: Image, mask_a: Image | None = None, mask_b: Image | None = None
) -> tuple[FloatArray, FloatArray]:
    """SIFT keypoints of ``a`` and ``b`` (within the uint8 masks, where given) matched with
    Lowe's ratio test (0.75)."""
    sift = getattr(_SIFT, "detector", None)
    if sift is None:
        sift = _SIFT.detector = cv2.SIFT_create(nfeatures=0)  # type: ignore[attr-defined]
    ka, da = sift.detectAndCompute(a, mask_a)
    kb, db = sift.detectAndCompute(b, mask_b)
    if da is None or db is None or len(ka) < 2 or len(kb) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m for m, n in (p for p in pairs if len(p) == 2) if m.distance < 0.75 * n.distance]
    src = np.array([ka[m.queryIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    dst = np.array([kb[m.trainIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    # OpenCV's SIFT finds keypoints in threads and lists them in the order the threads
    # finish; RANSAC draws from the list by position, so an order fixed by the points
    # themselves makes the fit the same from one run to the next.
    order = np.lexsort((dst[:, 1], dst[:, 0], src[:, 1], src[:, 0]))
    return src[order], dst[order]


def match_pair(a: Image, b: Image, *, method: str = "auto", i: int = 0, j: int = 1) -> PairResult:
    """The homography from frame ``a`` to frame ``b`` (see the module docstring)."""
    ga, gb = gray(a), gray(b)
    methods = {"auto": ["klt", "sift"], "klt": ["klt"], "sift": ["sift"]}.get(method)
    if methods is None:
        raise InputError(f"unknown registration method {method!r} (auto, klt or sift)")
    reasons = []
    for name in methods:
        src, dst = klt_matches(ga, gb) if name == "klt" else sift_matches(ga, gb)
        fit = _fit(src, dst, ga.shape, (ga, gb))
        if isinstance(fit, str):
            reasons.append(f"{name}: {fit}")
            continue
        h, inliers, residual = fit
        return PairResult(i, j, h, name, len(src), inliers, residual)
    raise RegistrationError(f"frames {i} and {j} could not be registered ({'; '.join(reasons)})")


def _onto(b: Image, h: FloatArray, shape: tuple[int, ...]) -> tuple[Image, npt.NDArray[np.bool_]]:
    """``b`` warped onto an image of ``shape`` by ``h`` (which maps that image's pixels into
    ``b``), bilinear, and where ``b`` covers it."""
    rows, cols = shape[:2]
    flags = cv2.WARP_INVERSE_MAP
    warped = cv2.warpPerspective(b, h, (cols, rows), flags=cv2.INTER_LINEAR | flags)
    ones = np.ones(b.shape[:2], np.uint8)
    valid = cv2.warpPerspective(ones, h, (cols, rows), flags=cv2.INTER_NEAREST | flags) > 0
    return warped, valid


def photometric_error(a: Image, b: Image, h: FloatArray, mask: Image | None = None) -> float:
    """Median |a − b∘H| over the overlap (and ``mask``), grey levels."""
    ga = gray(a).astype(np.float32)
    warped, valid = _onto(gray(b).astype(np.float32), h, ga.shape)
    if mask is not None:
        valid &= mask > 0
    if not np.any(valid):
        return math.inf
    return float(np.median(np.abs(ga - warped)[valid]))


def local_misalignment(
    a: Image,
    b: Image,
    h: FloatArray | None,
    *,
    patch: int = 31,
    min_std: float = 8.0,
) -> tuple[float, int]:
    """How far ``b`` warped onto ``a`` by ``h`` (None: not warped, the identity) still is from
    ``a``, measured on the images themselves, not on the features that fitted ``h``: the
    median residual shift (px) of a grid of ``patch`` × ``patch`` windows, each a
    translation found by iterative Lucas–Kanade (one window, no pyramid beyond two levels,
    forward–backward checked; windows with a grey-level spread below ``min_std`` are
    skipped), and the number of windows that counted. ``(nan, 0)`` where none counts."""
    ga = gray(a)
    rows, cols = ga.shape
    if h is None:
        warped, valid = gray(b), np.ones(ga.shape, bool)
    else:
        warped, valid = _onto(gray(b), h, ga.shape)
    half = patch // 2
    ys = np.arange(half + 1, rows - half - 1, patch)
    xs = np.arange(half + 1, cols - half - 1, patch)
    if not len(xs) or not len(ys):
        return math.nan, 0
    # Per window: wholly inside the warped frame (its box grown by a pixel) and textured.
    inside = cv2.erode(valid.astype(np.uint8), np.ones((patch + 2, patch + 2), np.uint8)) > 0
    g = ga.astype(np.float32)
    mean = cv2.boxFilter(g, -1, (patch, patch), borderType=cv2.BORDER_REPLICATE)
    mean_sq = cv2.boxFilter(g * g, -1, (patch, patch), borderType=cv2.BORDER_REPLICATE)
    std = np.sqrt(np.maximum(mean_sq - mean * mean, 0.0))
    grid = np.ix_(ys, xs)
    ok_at = inside[grid] & (std[grid] >= min_std)
    cy, cx = np.nonzero(ok_at)
    if not len(cx):
        return math.nan, 0
    pts = np.stack([xs[cx], ys[cy]], axis=1).astype(np.float32).reshape(-1, 1, 2)
    params: dict[str, Any] = {
        "winSize": (patch, patch),
        "maxLevel": 2,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 0.001),
    }
    fwd, st1, _ = cv2.calcOpticalFlowPyrLK(ga, warped, pts, None, **params)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(warped, ga, fwd, None, **params)
    shift = (fwd - pts).reshape(-1, 2)
    ok = (
        (st1.ravel() == 1)
        & (st2.ravel() == 1)
        & (np.hypot(*(back - pts).reshape(-1, 2).T) < 0.5 * FB_MAX_PX)
    )
    if not ok.any():
        return math.nan, 0
    return float(np.median(np.hypot(*shift[ok].T))), int(ok.sum())


def refine_ecc(pair: PairResult, a: Image, b: Image) -> PairResult:
    """Direct refinement of ``pair`` by masked ECC; kept only where it lowers the error."""
    ga, gb = gray(a).astype(np.float32), gray(b).astype(np.float32)
    h = pair.homography
    warped, valid = _onto(gb, h, ga.shape)
    diff = np.abs(ga - warped)
    if valid.sum() < 100:
        return pair
    cut = float(np.quantile(diff[valid], 1.0 - OCCLUDER_QUANTILE))
    mask = (valid & (diff <= cut)).astype(np.uint8)
    before = float(
        np.median(diff[mask > 0])
    )  # photometric_error(a, b, h, mask), already warped above
    warp = h.astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-6)
    try:
        rho, refined = cv2.findTransformECCWithMask(
            ga, gb, mask, np.ones_like(mask), warp, cv2.MOTION_HOMOGRAPHY, criteria, 5
        )
    except cv2.error as err:
        return replace(
            pair,
            ecc={
                "used": False,
                "reason": f"ECC did not converge ({str(err).splitlines()[-1][:80]})",
                "error_before": round(before, 4),
            },
        )
    refined = refined.astype(np.float64)
    refined /= refined[2, 2]
    if homography_problem(refined, ga.shape):
        return replace(
            pair,
            ecc={
                "used": False,
                "reason": "ECC result degenerate",
                "error_before": round(before, 4),
            },
        )
    after = photometric_error(a, b, refined, mask)
    info = {
        "used": after < before,
        "rho": round(float(rho), 5),
        "error_before": round(before, 4),
        "error_after": round(after, 4),
    }
    if after < before:
        return replace(pair, homography=refined, ecc=info)
    return replace(pair, ecc=info)


def reference_index(n_frames: int) -> int:
    """0-based index of the paper's reference frame ⌈N/2⌉ (1-based)."""
    return max(0, math.ceil(n_frames / 2) - 1)


def register(
    frames: list[Image],
    *,
    method: str = "auto",
    ecc: bool = True,
    direct_to_reference: bool = True,
    reference: int | None = None,
    drop_unregistrable: bool = False,
    priors: Sequence[FloatArray | None] | None = None,
    prior_gate_px: float | None = None,
    prior_cov_px2: Sequence[FloatArray | None] | None = None,
    prior_gate_confidence: float = 0.999,
    joint: bool = True,
    same_view_px: float = 0.0,
    guided_matching: bool = True,
    cameras: Sequence[CameraPrior | None] | None = None,
    repeat_check: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> Registration:
    """Register consecutive frames and chain every frame to the reference (0-based input
    ``reference``; the paper's ⌈N/2⌉ of the frames used by default). ``progress(done,
    total)`` is called after every pair and every direct re-fit.

    With ``drop_unregistrable`` a frame that cannot be registered to the one before it (motion
    blur, a thumb over the lens) is left out when the frame after it registers to that one
    instead — or, at the ends of the sequence, when it is the first or the last; the result
    says which were dropped and why. Two bad frames in a row, or fewer than two frames left,
    are still a :class:`RegistrationError`.

    With ``joint`` (steps 10–12, :mod:`.graph`) the chain is only the first estimate: every
    overlapping pair is registered, pairs whose loops do not close are rejected, and all the
    homographies are fitted at once over the pairs left; a frame no pair joins any more is
    placed by its prior (with a gate) or dropped, with the reason.

    ``prior_cov_px2`` (per frame, 2 × 2 px², or None) is each prior's own uncertainty: frames
    that both have one are gated by it (:class:`PriorGate`, χ² at ``prior_gate_confidence``)
    instead of by ``prior_gate_px``.

    With ``same_view_px`` (step 0, :mod:`.views`) a run of frames still within that of each
    other — a burst — is registered as one view: one of its frames takes part in the steps
    above, each other frame is registered to that one alone.

    With ``guided_matching`` (step 8) and priors, a pair that SIFT matched, that KLT matched
    leaving more than :data:`GUIDED_KLT_PX` of misalignment, or that the images alone do not
    register, is matched again guided by the priors (:func:`guided_pair`); the guided match is
    taken where it aligns the images no worse, before the priors' H itself is.

    With ``cameras`` (per frame, its intrinsics and prior pose, :class:`.calibrated.CameraPrior`;
    step 13) and the joint fit, where every frame registered has one, the frames' H are fitted
    as one camera pose each (:func:`.calibrated.pose_fit`) instead of eight free numbers: the
    priors' own uncertainty weighs them there, and the prior gate does not move frames after.

    With ``repeat_check`` (step 14, :mod:`.aliasing`) a frame whose placement no chain of
    pairs decides — each of them agreeing as well one facade repeat off — and that no trusted
    prior places (the gate, or the calibrated fit) is left out with the reason; fewer than two
    frames left, or any without ``drop_unregistrable``, is a :class:`RegistrationError`."""
    from .views import same_views, with_view_frames

    n = len(frames)
    if n < 2:
        raise InputError(f"registration needs at least 2 frames (got {n})")
    if reference is not None and not 0 <= reference < n:
        raise InputError(f"reference frame {reference} is not one of the {n} frames")

    greys = [gray(f) for f in frames]
    if prior_cov_px2 is not None and len(prior_cov_px2) != n:
        raise InputError(f"{len(prior_cov_px2)} prior covariances for {n} frames")
    has_cov = prior_cov_px2 is not None and any(c is not None for c in prior_cov_px2)
    gate = (
        PriorGate(prior_gate_px, prior_cov_px2, chi2_2dof(prior_gate_confidence))
        if priors is not None and (prior_gate_px is not None or has_cov)
        else None
    )
    priors_trusted = gate is not None  # the calibrated fit, below, trusts them too
    views = same_views(greys, same_view_px, reference)
    order = [v.frame for v in views]
    if len(order) == 1:  # every frame one view: its frame is the reference
        return with_view_frames(Registration(0, [np.eye(3)], [], [False], order), views)
    steps = [0, (len(order) - 1) * (2 if direct_to_reference else 1)]  # done, total (estimate)
    lock = threading.Lock()

    def step() -> None:
        with lock:
            steps[0] += 1
            if progress is not None:
                progress(min(steps[0], steps[1]), steps[1])

    def attempt(ij: tuple[int, int]) -> PairResult | RegistrationError:
        i, j = ij
        a, b = greys[i], brightness_matched(greys[j], greys[i])
        pair: PairResult | None = None
        failure: RegistrationError | None = None
        try:
            pair = match_pair(a, b, method=method, i=i, j=j)
        except RegistrationError as err:
            failure = err
        measured = local_misalignment(a, b, pair.homography) if pair is not None else None
        plain_is_enough = (
            pair is not None
            and measured is not None
            and pair.method != "sift"
            and measured[0] <= GUIDED_KLT_PX  # NaN: nothing measured, not enough
        )
        if guided_matching and priors is not None and not plain_is_enough:
            pair, measured = _guided_if_better(
                pair, measured, _prior_pair(priors, i, j, a, b), a, b
            )
        if pair is None:
            prior = _prior_pair(priors, i, j, a, b, joins_apart=gate is not None)
            if prior is None:
                assert failure is not None
                return failure
            log.info("frames %d and %d registered from the prior (%s)", i, j, failure)
            pair, measured = prior, None
        px, patches = measured or local_misalignment(a, b, pair.homography)
        if ecc and not px <= ECC_SKIP_PX:  # NaN: nothing measured, refine
            pair = refine_ecc(pair, a, b)
            px, patches = local_misalignment(a, b, pair.homography)
        step()
        return replace(pair, misalignment_px=px, misalignment_patches=patches)

    # The consecutive pairs side by side; the chain takes them in order (and registers a
    # pair past a frame it drops when it needs one).
    consecutive = list(itertools.pairwise(order))
    measured = dict(zip(consecutive, parallel_map(attempt, consecutive), strict=True))

    def pair_of(i: int, j: int) -> PairResult:
        got = measured.pop((i, j), None) or attempt((i, j))
        if isinstance(got, RegistrationError):
            raise got
        return got

    used, pairs, dropped = _consecutive_pairs(order, pair_of, drop_unregistrable)
    if reference is not None and reference in dropped:
        raise RegistrationError(
            f"the reference frame {reference} could not be registered ({dropped[reference]})"
        )
    subset = [greys[i] for i in used]
    ref = reference_index(len(used)) if reference is None else used.index(reference)
    to_ref = _chained_to_reference(pairs, ref)
    direct = [False] * len(used)
    if direct_to_reference:
        others = [t for t in range(len(used)) if t != ref]

        def direct_fit(t: int) -> FloatArray | None:
            better = _direct_if_better(subset[ref], subset[t], to_ref[t])
            step()
            return better

        for t, better in zip(others, parallel_map(direct_fit, others), strict=True):
            if better is not None:
                to_ref[t], direct[t] = better, True
    placed: dict[int, str] = {}
    calibrated = ""
    edges: list[Any] = []
    verified: set[int] = set()  # frames a surviving pair whose loops closed vouches for
    sigma: dict[int, float] = {}
    if joint and len(used) > 2:
        from .graph import jointly

        def measure(i: int, j: int) -> PairResult | None:
            # ECC too: without it, on the recessed bay or a far tree, the extra pairs are
            # 1–3 px off and pull the fit (half the joint step's time)
            got = attempt((i, j))
            return None if isinstance(got, RegistrationError) else got

        chained = list(to_ref)
        solved = jointly(greys, used, ref, pairs, to_ref, direct, priors, gate, measure, ecc)
        edges, unplaced = solved.edges, solved.unplaced
        sigma = dict(solved.fit.sigma_px)
        for t, frame in enumerate(used):
            if frame in solved.to_ref:
                to_ref[t] = solved.to_ref[frame]
                direct[t] = frame in solved.direct
        if cameras is not None and all(cameras[f] is not None for f in used):
            from .calibrated import pose_fit

            posed = pose_fit(edges, used, used[ref], cameras, greys[0].shape)
            if posed.misfit_px > CALIBRATION_MISFIT_PX:
                calibrated = (
                    f"not used: the cameras' calibration does not fit the images (it leaves the "
                    f"pairs {posed.misfit_px:.1f} px off, median, beyond "
                    f"{CALIBRATION_MISFIT_PX:g} px: the intrinsics or the wall wrong?); each "
                    "frame's homography fitted free"
                )
                log.warning("calibrated fit %s", calibrated)
            else:
                newly = sum(
                    e.rejected is not None and before.rejected is None
                    for e, before in zip(posed.edges, edges, strict=True)
                )
                calibrated = (
                    f"{len(used)} views fitted as camera poses over "
                    f"{sum(e.rejected is None for e in posed.edges) - posed.left_out} pairs (the "
                    f"image pairs left {posed.misfit_px:.2f} px off, median), {newly} pair(s) "
                    f"rejected, {len(posed.by_prior)} view(s) placed by their pose prior alone, "
                    f"{posed.left_out} pair(s) the priors joined left out (the images join "
                    "their frames)"
                )
                edges, sigma, unplaced = posed.edges, dict(posed.sigma_px), {}
                priors_trusted = True
                for t, frame in enumerate(used):
                    to_ref[t], direct[t] = posed.to_ref[frame], False
                for frame in sorted(posed.by_prior):
                    placed[frame] = (
                        "no image pair the calibrated fit kept joins it to the reference: placed "
                        "by its camera's pose prior (as far off as the prior's position is)"
                    )
                    log.warning("frame %d %s", frame, placed[frame])
                gate = None  # the fit weighed the priors by their own uncertainty
        if gate is not None and priors is not None:
            moved = _moved_by_priors(used, ref, chained, to_ref, priors, gate, greys[0].shape)
            placed.update(moved)
            verified = {
                f
                for e in edges
                if e.rejected is None and e.pair.method != "prior" and e.loops_passed > 0
                for f in (e.pair.i, e.pair.j)
            }
        for frame, why in unplaced.items():
            t = used.index(frame)
            by_prior = None
            if gate is not None and priors is not None:
                by_prior = _place_by_prior(subset, used, ref, t, priors, gate)
            if by_prior is None:
                dropped[frame] = why
                log.warning("frame %d left out: %s", frame, why)
                continue
            to_ref[t], direct[t], how = by_prior
            placed[frame] = f"{why}: placed by {how}"
            log.warning("frame %d %s", frame, placed[frame])
        keep = [t for t, f in enumerate(used) if f not in dropped]
        ref = keep.index(ref)
        to_ref, direct = [to_ref[t] for t in keep], [direct[t] for t in keep]
        used, subset = [used[t] for t in keep], [subset[t] for t in keep]
    refused: dict[int, str] = {}
    if priors is not None and gate is not None:
        gated_placed, refused = _gate_by_priors(
            subset, used, ref, to_ref, direct, priors, gate, verified if edges else set()
        )
        placed.update(gated_placed)
        for frame in refused:
            placed.pop(frame, None)
        for frame in gated_placed:  # placed by a prior after the fit: its σ is not theirs
            sigma.pop(frame, None)
    if repeat_check:
        from .aliasing import undecided_frames

        anchored = (
            {f for f in used if priors[f] is not None}
            if priors is not None and priors_trusted
            else set()
        )
        undecided = undecided_frames(greys, used, ref, to_ref, anchored)
        if undecided and (not drop_unregistrable or len(used) - len(undecided) < 2):
            named = "; ".join(f"frame {f}: {why}" for f, why in sorted(undecided.items()))
            raise RegistrationError(
                f"{len(undecided)} of {len(used)} frames cannot be placed by the images alone "
                f"({named}) — give each frame's predicted homography (frames.json's "
                "to_reference, a robot's pose) to place them"
            )
        for frame, why in sorted(undecided.items()):
            dropped[frame] = why
            placed.pop(frame, None)
            sigma.pop(frame, None)
            log.warning("frame %d left out: %s", frame, why)
        if undecided:
            keep = [t for t, f in enumerate(used) if f not in undecided]
            ref = keep.index(ref)
            to_ref, direct = [to_ref[t] for t in keep], [direct[t] for t in keep]
            used = [used[t] for t in keep]
    return with_view_frames(
        Registration(
            ref, to_ref, pairs, direct, used, dropped, placed, edges, refused, sigma, calibrated
        ),
        views,
    )


def _predicted(
    used: list[int], ref: int, priors: Sequence[FloatArray | None]
) -> list[tuple[int, int, FloatArray]]:
    """(t, input index, H_{t→ref} the priors predict) of every frame used but the reference
    that has a prior, where the reference has one."""
    p_ref = priors[used[ref]]
    if p_ref is None:
        return []
    base = np.linalg.inv(np.asarray(p_ref, float))
    found = []
    for t, frame in enumerate(used):
        prior = priors[frame]
        if t != ref and prior is not None:
            h = base @ np.asarray(prior, float)
            found.append((t, frame, h / h[2, 2]))
    return found


def _moved_by_priors(
    used: list[int],
    ref: int,
    chained: list[FloatArray],
    to_ref: list[FloatArray],
    priors: Sequence[FloatArray | None],
    gate: PriorGate,
    shape: tuple[int, ...],
) -> dict[int, str]:
    """The frames the images alone (the chain) placed beyond the gate from their prior and
    the joint fit, over pairs re-fitted from the priors, placed within it (input index →
    why): placed by their prior, and said so."""
    moved: dict[int, str] = {}
    root = used[ref]
    for t, frame, predicted in _predicted(used, ref, priors):
        before_ok, before = gate.check(chained[t], predicted, shape, frame, root)
        if not before_ok and gate.check(to_ref[t], predicted, shape, frame, root)[0]:
            moved[frame] = (
                f"registered {before} from where its prior puts it ({gate.describe(frame, root)}"
                "): placed by its prior, its pairs re-fitted from the priors and fitted jointly"
            )
            log.warning("frame %d %s", frame, moved[frame])
    return moved


def _place_by_prior(
    subset: list[Image],
    used: list[int],
    ref: int,
    t: int,
    priors: Sequence[FloatArray | None],
    gate: PriorGate,
) -> tuple[FloatArray, bool, str] | None:
    """Frame ``t`` (among ``used``) placed by its prior: re-fitted against the reference from
    the prediction where that stays within the gate, else as predicted — H_{t→ref}, whether it
    was re-fitted, and how; None without a prior for it and the reference."""
    p_ref, prior = priors[used[ref]], priors[used[t]]
    if p_ref is None or prior is None:
        return None
    predicted = np.linalg.inv(np.asarray(p_ref, float)) @ np.asarray(prior, float)
    predicted = predicted / predicted[2, 2]
    refit = _direct_to_reference(subset[ref], brightness_matched(subset[t], subset[ref]), predicted)
    shape = subset[ref].shape
    if refit is not None and gate.check(refit, predicted, shape, used[t], used[ref])[0]:
        return refit, True, "its prior, re-fitted on the reference"
    return predicted, False, "its prior as predicted"


def _gate_by_priors(
    subset: list[Image],
    used: list[int],
    ref: int,
    to_ref: list[FloatArray],
    direct: list[bool],
    priors: Sequence[FloatArray | None],
    gate: PriorGate,
    verified: set[int],
) -> tuple[dict[int, str], dict[int, str]]:
    """Step 9 of the module docstring, in place on ``to_ref`` and ``direct``: the frames
    placed by their prior, and the frames whose prior was refused (input index → why).

    A frame in ``verified`` (a surviving pair of it closes its loops, :mod:`.graph`) is
    placed by its prior only where the images support the prior too: re-fitted on the
    reference from the prediction it stays within the gate and matches the reference no
    worse than the registration does (an alias one window period off matches worse wherever
    the facade is not perfectly periodic). Otherwise the prior is what is inconsistent — a
    prior 42 px off with σ 8 px must not move a frame its loops place right — and the
    registration stays, the prior refused and named."""
    shape = subset[ref].shape
    placed: dict[int, str] = {}
    refused: dict[int, str] = {}
    root = used[ref]
    for t, frame, predicted in _predicted(used, ref, priors):
        ok, off = gate.check(to_ref[t], predicted, shape, frame, root)
        if ok:
            continue
        by_prior = _place_by_prior(subset, used, ref, t, priors, gate)
        assert by_prior is not None  # both priors exist
        h, refitted, how = by_prior
        why = f"registered {off} from where its prior puts it ({gate.describe(frame, root)})"
        if frame in verified:
            a = subset[ref]
            b = brightness_matched(subset[t], a)
            images_prefer_prior = refitted and photometric_error(a, b, _inv(h)) < photometric_error(
                a, b, _inv(to_ref[t])
            )
            if not images_prefer_prior:
                refused[frame] = (
                    f"{why}, but its loops close and the images do not support the prior "
                    f"({'no re-fit from it within the gate' if not refitted else 'they match the registration better'}"
                    "): the registration kept, the prior refused"
                )
                log.warning("frame %d %s", frame, refused[frame])
                continue
        to_ref[t], direct[t] = h, refitted
        placed[frame] = f"{why}: placed by {how}"
        log.warning("frame %d %s", frame, placed[frame])
    return placed, refused


MAX_SCALE_RATIO = 4.0
"""A frame whose pixels cover more than this many times (or less than its inverse) their own
area in the reference's pixels is left out: a wall seen at a grazing angle, or from much
nearer or farther, would stretch the canvas without adding detail the reference's view can
hold."""
COARSE_KEEP_RATIO = 8.0
"""On a wall-rectified canvas, a frame coarser than :data:`MAX_SCALE_RATIO` but not than this
is kept where the images place it (:data:`COARSE_KEEP_SIGMA_PX`): it blurs what finer frames
see too, but it may be the one view from another standpoint of what an occluder hides from
the rest — the background model's parallax and the median's second witness."""
COARSE_KEEP_SIGMA_PX = 5.0
"""1 σ of a coarse frame's placement (the joint fit's, in its own pixels) within which it is
kept; one placed by its pose prior, or further off, is left out: as far off as the GPS, a
coarse view misleads the parallax and the median rather than adds to them. (On the demo's
Hall A, coarse views a chain of image pairs placed came out at ±2.1–3.6 px, those the pose
priors placed at ±14–28 px.)"""


def local_scale(h: FloatArray, shape: tuple[int, ...]) -> float:
    """Area ratio of H at the frame's centre: |det J| of the mapping there."""
    cy, cx = (shape[0] - 1) / 2.0, (shape[1] - 1) / 2.0
    p = h @ np.array([cx, cy, 1.0])
    w = p[2]
    if abs(w) < 1e-12:
        return math.inf
    jac = (h[:2, :2] * w - np.outer(p[:2], h[2, :2])) / (w * w)
    return float(abs(np.linalg.det(jac)))


def keep_in_scale(
    reg: Registration, shape: tuple[int, ...], rectify: FloatArray | None = None
) -> Registration:
    """``reg`` less the frames whose scale in the reference is beyond :data:`MAX_SCALE_RATIO`
    (dropped with the reason); the reference itself always stays. With ``rectify`` (the
    reference's pixels → a wall-rectified canvas) only the frames far coarser than the
    canvas are dropped: a finer one is sampled down onto it, and one up to
    :data:`COARSE_KEEP_RATIO` is kept where the joint fit places it within
    :data:`COARSE_KEEP_SIGMA_PX`."""
    keep, dropped = [], dict(reg.dropped)
    for t, h in enumerate(reg.to_reference):
        if rectify is None:
            s = local_scale(h, shape)
            ok = 1.0 / MAX_SCALE_RATIO <= s <= MAX_SCALE_RATIO
            why = (
                f"seen at {s:.2g}× the reference's scale (beyond ×{MAX_SCALE_RATIO:g}): a view "
                "too different from the reference's to mosaic in its perspective"
            )
        else:  # on the wall, a finer frame is only sampled down; a much coarser one blurs
            s = local_scale(rectify @ h, shape)
            frame = reg.frames[t]
            sigma = reg.placement_sigma_px.get(frame, math.inf)
            placed = frame not in reg.placed_by_prior and sigma <= COARSE_KEEP_SIGMA_PX
            ok = s <= MAX_SCALE_RATIO or (s <= COARSE_KEEP_RATIO and placed)
            why = (
                f"one of its pixels covers {s:.2g} canvas pixels (beyond {MAX_SCALE_RATIO:g}): "
                "too coarse a view of the wall for the canvas's scale"
            )
            if s <= COARSE_KEEP_RATIO:
                how = (
                    "by its pose prior"
                    if frame in reg.placed_by_prior
                    else f"only to ±{sigma:.2g} px"
                    if math.isfinite(sigma)
                    else "without the joint fit's uncertainty"
                )
                why += (
                    f", and placed {how} (a view that coarse is kept where the images place it "
                    f"within ±{COARSE_KEEP_SIGMA_PX:g} px)"
                )
        if t == reg.reference or ok:
            keep.append(t)
        else:
            dropped[reg.frames[t]] = why
    if len(keep) == len(reg.to_reference):
        return reg
    return replace(
        reg,
        reference=keep.index(reg.reference),
        to_reference=[reg.to_reference[t] for t in keep],
        direct=[reg.direct[t] for t in keep],
        frames=[reg.frames[t] for t in keep],
        dropped=dropped,
        placed_by_prior={f: why for f, why in reg.placed_by_prior.items() if f not in dropped},
        prior_refused={f: why for f, why in reg.prior_refused.items() if f not in dropped},
        placement_sigma_px={f: px for f, px in reg.placement_sigma_px.items() if f not in dropped},
    )


def _prior_pair(
    priors: Sequence[FloatArray | None] | None,
    i: int,
    j: int,
    a: Image,
    b: Image,
    *,
    joins_apart: bool = False,
) -> PairResult | None:
    """H_{i→j} from the priors' H_{i→ref} and H_{j→ref}, when both exist and it is a
    plausible homography for these images; with ``joins_apart`` also where it says the two
    do not overlap (see the module docstring, 8)."""
    if priors is None or priors[i] is None or priors[j] is None:
        return None
    pi, pj = np.asarray(priors[i], float), np.asarray(priors[j], float)
    try:
        h = np.linalg.inv(pj) @ pi
    except np.linalg.LinAlgError:
        return None
    h = h / h[2, 2]
    if not np.all(np.isfinite(h)):
        return None
    _warped, valid = _onto(b, h, a.shape)
    if valid.sum() < 0.05 * valid.size:  # the prediction says the frames hardly overlap
        # (joined as a matrix product: frame j's view of frame i's corners may be oblique)
        return PairResult(i, j, h, "prior", 0, 0, math.nan) if joins_apart else None
    if homography_problem(h, a.shape):
        return None
    return PairResult(i, j, h, "prior", 0, 0, math.nan)


def guided_pair(prior: PairResult, a: Image, b: Image) -> PairResult | None:
    """The pair matched again with ``b`` warped into ``a`` by the prior's H first: between two
    guards metres apart the wall is seen at angles SIFT cannot match across (the demo's views
    of one wall from guards 5–10 m apart: no homography, or a degenerate one), while the
    prediction, though tens of pixels off (the pose's GPS error), takes the perspective out —
    what is left is a small motion SIFT matches (0.2–0.9 px from the truth where the prior
    was 7–14 px off). Repeated windows give ambiguous descriptors, which the ratio test drops;
    the prior gate still judges the result. ``None`` where that fails too."""
    warped, valid = _onto(b, prior.homography, a.shape)
    # Not within 8 px of the warped frame's edge: its border is an edge a does not have.
    inside = cv2.erode(valid.astype(np.uint8) * 255, np.ones((17, 17), np.uint8))
    src, dst = sift_matches(a, warped, inside, inside)
    fit = _fit(src, dst, a.shape, (a, warped))
    if isinstance(fit, str):
        log.debug("frames %d and %d: guided by the prior: %s", prior.i, prior.j, fit)
        return None
    residual_h, inliers, residual = fit
    h = prior.homography @ residual_h
    h = h / h[2, 2]
    if homography_problem(h, a.shape):
        return None
    return PairResult(prior.i, prior.j, h, "sift, guided by the prior", len(src), inliers, residual)


def _guided_if_better(
    pair: PairResult | None,
    measured: tuple[float, int] | None,
    prior: PairResult | None,
    a: Image,
    b: Image,
) -> tuple[PairResult | None, tuple[float, int] | None]:
    """The guided match (:func:`guided_pair`) where ``pair`` is none, or where it leaves the
    images no more misaligned than ``pair`` does (``measured``, its :func:`local_misalignment`;
    within :data:`GUIDED_TIE_PX`): SIFT across a wide baseline matches at 1–6 px (views 4–6 m
    apart at 30–35° to the wall, against their true H), guided 0.1–0.5 px; on a repetitive
    facade the tie goes to the match the prior supports. Returned with its misalignment."""
    guided = guided_pair(prior, a, b) if prior is not None else None
    if guided is None:
        return pair, measured
    guided_measured = local_misalignment(a, b, guided.homography)
    if measured is not None and not guided_measured[0] <= measured[0] + GUIDED_TIE_PX:
        return pair, measured  # NaN either side: nothing to compare, keep the plain match
    return guided, guided_measured


def _consecutive_pairs(
    order: Sequence[int], pair_of: Callable[[int, int], PairResult], drop_unregistrable: bool
) -> tuple[list[int], list[PairResult], dict[int, str]]:
    """Each frame of ``order`` (input indices) registered to the last one kept: the frames
    kept, their pairs and the frames dropped with the reason (see :func:`register`)."""
    n = len(order)
    used, pairs, dropped = [order[0]], [], {}
    groups: list[tuple[list[int], list[PairResult], str]] = []
    k = 1
    while k < n:
        frame = order[k]
        try:
            pairs.append(pair_of(used[-1], frame))
        except RegistrationError as err:
            if not drop_unregistrable:
                raise
            if k + 1 < n:  # is this frame the bad one? the next frame to the last good one
                try:
                    pairs.append(pair_of(used[-1], order[k + 1]))
                except RegistrationError:
                    pass
                else:
                    dropped[frame] = str(err)
                    used.append(order[k + 1])
                    k += 2
                    continue
            if len(used) == 1:  # the first frame is the bad one: start again from this one
                dropped[used[0]] = str(err)
                used = [frame]
            elif k == n - 1:  # the last frame is
                dropped[frame] = str(err)
            else:  # the sequence breaks here: a new group of frames starts at this one
                groups.append((used, pairs, f"between frames {used[-1]} and {frame}: {err}"))
                used, pairs = [frame], []
            k += 1
            continue
        used.append(frame)
        k += 1
    groups.append((used, pairs, ""))
    # Several groups that do not register to each other: the largest makes the mosaic.
    used, pairs, _ = max(groups, key=lambda g: len(g[0]))
    for other, _pairs, _why in groups:
        if other is not used:
            breaks = "; ".join(g[2] for g in groups if g[2])
            for f in other:
                dropped[f] = f"not registered to the largest group of frames ({breaks})"
    if len(used) < 2:
        raise RegistrationError(
            f"fewer than 2 of the {n} frames could be registered ({'; '.join(dropped.values())})"
        )
    return used, pairs, dropped


def _chained_to_reference(pairs: list[PairResult], ref: int) -> list[FloatArray]:
    """H_{t→ref} of every frame from the consecutive pairs: forward products before the
    reference, inverses after it."""
    m = len(pairs) + 1
    to_ref: list[FloatArray] = [np.eye(3) for _ in range(m)]
    for t in range(ref - 1, -1, -1):
        to_ref[t] = to_ref[t + 1] @ pairs[t].homography
    for t in range(ref + 1, m):
        to_ref[t] = to_ref[t - 1] @ np.linalg.inv(pairs[t - 1].homography)
    return [h / h[2, 2] for h in to_ref]


def _direct_if_better(ref_img: Image, frame_img: Image, chained: FloatArray) -> FloatArray | None:
    """H_{t→ref} re-fitted straight against the reference, where it leaves the two images less
    misaligned than the chained one (else ``None``)."""
    frame = brightness_matched(frame_img, ref_img)
    better = _direct_to_reference(ref_img, frame, chained)
    if better is None:
        return None
    # Chain and direct fit can each lock onto a far tree where its features outnumber the
    # wall's; the images decide: the one that leaves less shift in a grid of windows — area,
    # not feature count — is the wall (NaN: keep the chain).
    left_chain = local_misalignment(ref_img, frame, _inv(chained))[0]
    left_direct = local_misalignment(ref_img, frame, _inv(better))[0]
    return better if left_direct <= left_chain else None


def _inv(h: FloatArray) -> FloatArray:
    return np.asarray(np.linalg.inv(h), dtype=np.float64)


def _direct_to_reference(ref_img: Image, frame: Image, chained: FloatArray) -> FloatArray | None:
    """H_{t→ref} fitted from reference corners tracked into ``frame`` from the chained guess."""
    a, b = gray(ref_img), gray(frame)
    if a.shape != b.shape:
        return None
    pts = cv2.goodFeaturesToTrack(
        a, maxCorners=1500, qualityLevel=0.005, minDistance=6, blockSize=7
    )
    if pts is None:
        return None
    guess = cv2.perspectiveTransform(pts.astype(np.float64), np.linalg.inv(chained)).astype(
        np.float32
    )
    params: dict[str, Any] = {
        "winSize": (21, 21),
        "maxLevel": 2,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 0.01),
    }
    fwd, st1, _ = cv2.calcOpticalFlowPyrLK(
        a, b, pts, guess.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **params
    )
    back, st2, _ = cv2.calcOpticalFlowPyrLK(
        b, a, fwd, pts.copy(), flags=cv2.OPTFLOW_USE_INITIAL_FLOW, **params
    )
    rows, cols = b.shape
    inside = (
        (fwd[:, 0, 0] >= 0) & (fwd[:, 0, 0] < cols) & (fwd[:, 0, 1] >= 0) & (fwd[:, 0, 1] < rows)
    )
    ok = (
        (st1.ravel() == 1)
        & (st2.ravel() == 1)
        & inside
        & (np.hypot(*(back - pts).reshape(-1, 2).T) < FB_MAX_PX)
    )
    src = fwd.reshape(-1, 2)[ok].astype(np.float64)  # frame t
    dst = pts.reshape(-1, 2)[ok].astype(np.float64)  # reference
    fit = _fit(src, dst, b.shape)
    if isinstance(fit, str):
        return None
    h, _inliers, residual = fit
    chained_res = float(
        np.median(
            np.hypot(
                *(cv2.perspectiveTransform(src.reshape(-1, 1, 2), chained).reshape(-1, 2) - dst).T
            )
        )
    )
    return h if residual <= chained_res else None


def grid_error(
    h_est: FloatArray,
    h_true: FloatArray,
    shape: tuple[int, ...],
    target_shape: tuple[int, ...],
    n: int = 20,
) -> float:
    """Median distance over an n × n grid of the source image whose true image lands in the target."""
    rows, cols = shape[:2]
    gx, gy = np.meshgrid(np.linspace(0, cols - 1, n), np.linspace(0, rows - 1, n))
    pts = np.column_stack([gx.ravel(), gy.ravel()]).reshape(-1, 1, 2)
    a = cv2.perspectiveTransform(pts, h_est).reshape(-1, 2)
    b = cv2.perspectiveTransform(pts, h_true).reshape(-1, 2)
    inside = (
        (b[:, 0] >= 0) & (b[:, 0] < target_shape[1]) & (b[:, 1] >= 0) & (b[:, 1] < target_shape[0])
    )
    return float(np.median(np.hypot(*(a - b)[inside].T))) if np.any(inside) else math.inf


GRID_N = 20
"""The prior offsets' grid: n × n points over the frame."""


def prior_offset_px(
    h: FloatArray, predicted: FloatArray, shape: tuple[int, ...], n: int = GRID_N
) -> float:
    """How far ``h`` (a frame → the reference) places the frame from where ``predicted`` does,
    in the frame's own pixels: the median over an n × n grid of the frame of |x − P⁻¹ H x|
    (points either maps behind the reference's camera left out; inf where all are). Unlike a
    distance in the reference's pixels it stays finite and comparable for a frame that does
    not overlap the reference (a long wall), where the reference's perspective magnifies."""
    d = _prior_displacements(h, predicted, shape, n)
    return math.inf if d is None else float(np.median(np.hypot(*d)))


def _prior_displacements(
    h: FloatArray, predicted: FloatArray, shape: tuple[int, ...], n: int
) -> FloatArray | None:
    """(2, k) P⁻¹ H x − x over an n × n grid of the frame, the points either maps behind the
    reference's camera left out; None where all are."""
    rows, cols = shape[:2]
    gx, gy = np.meshgrid(np.linspace(0, cols - 1, n), np.linspace(0, rows - 1, n))
    pts = np.vstack([gx.ravel(), gy.ravel(), np.ones(n * n)])
    there = h @ pts
    back = np.linalg.inv(predicted) @ there
    ok = (there[2] > 0) & ((predicted @ pts)[2] > 0) & (np.abs(back[2]) > 1e-12)
    if not np.any(ok):
        return None
    return np.asarray(back[:2, ok] / back[2, ok] - pts[:2, ok], np.float64)


def chi2_2dof(confidence: float) -> float:
    """The χ² bound with 2 degrees of freedom at ``confidence``: −2 ln(1 − p) (the χ²₂
    distribution is exponential with mean 2), e.g. 13.82 at 0.999 — a radius of 3.72 σ."""
    return -2.0 * math.log1p(-confidence)


def _local_jacobian(h: FloatArray, pt: FloatArray) -> FloatArray:
    """The 2 × 2 Jacobian of the mapping ``h`` at the point ``pt`` (px)."""
    p = h @ np.array([pt[0], pt[1], 1.0])
    return np.asarray((h[:2, :2] * p[2] - np.outer(p[:2], h[2, :2])) / (p[2] * p[2]), np.float64)


@dataclass(frozen=True)
class PriorGate:
    """How far a registration may land from what the priors predict (steps 8–10).

    Per frame, the priors may carry a covariance (frames.json's ``to_reference_cov_px2``,
    px²): that of the displacement of the frame's points, in its own pixels, by its own
    prediction's error. A frame i registered to a frame j (the reference, or its partner in
    a pair) is compared with the priors' P_j⁻¹ P_i by the offset d = median(P⁻¹ H x − x)
    over the frame (:func:`_prior_displacements`) and the two frames' covariances summed in
    frame i's pixels, C = C_i + J C_j Jᵀ (J the Jacobian of frame j → frame i at frame i's
    centre: to first order, P⁻¹ H x = x − δ_i + J δ_j) — it passes when dᵀ C⁻¹ d ≤
    :attr:`chi2` (the bound at the configured confidence, 2 degrees of freedom). Frames'
    errors are taken as independent: a robot's pose errors are correlated from frame to
    frame, which makes the sum too wide, never too tight. Where either frame has none, the
    fixed :attr:`px` gate (median |P⁻¹ H x − x|) holds; without it, such frames are not
    gated."""

    px: float | None
    cov_px2: Sequence[FloatArray | None] | None = None
    chi2: float = 13.815510557964274  # chi2_2dof(0.999)

    def covariance(
        self, i: int, j: int, predicted: FloatArray, shape: tuple[int, ...]
    ) -> FloatArray | None:
        """C of the offset of frame i against frame j (``predicted``: i → j), or None."""
        if not self._has_cov(i, j):
            return None
        assert self.cov_px2 is not None
        rows, cols = shape[:2]
        centre = np.array([(cols - 1) / 2.0, (rows - 1) / 2.0])
        there = predicted @ np.array([centre[0], centre[1], 1.0])
        back = np.asarray(np.linalg.inv(predicted), np.float64)
        jac = _local_jacobian(back, np.asarray(there[:2] / there[2], np.float64))
        ci, cj = np.asarray(self.cov_px2[i], float), np.asarray(self.cov_px2[j], float)
        return np.asarray(ci + jac @ cj @ jac.T, np.float64)

    def _has_cov(self, i: int, j: int) -> bool:
        return self.cov_px2 is not None and (
            self.cov_px2[i] is not None and self.cov_px2[j] is not None
        )

    def applies(self, i: int, j: int) -> bool:
        """Whether frames i and j are gated at all."""
        return self._has_cov(i, j) or self.px is not None

    def check(
        self, h: FloatArray, predicted: FloatArray, shape: tuple[int, ...], i: int, j: int
    ) -> tuple[bool, str]:
        """Whether ``h`` (frame i → frame j) passes against ``predicted``, and the offset as
        words (``42 px``; with covariances ``42 px, 3.8 σ``)."""
        shifts = _prior_displacements(h, predicted, shape, GRID_N)
        off = math.inf if shifts is None else float(np.median(np.hypot(*shifts)))
        cov = self.covariance(i, j, predicted, shape)
        if cov is None:
            return self.px is None or off <= self.px, f"{off:.0f} px"
        if shifts is None:
            return False, f"{off:.0f} px"
        d = np.median(shifts, axis=1)
        m2 = float(d @ np.linalg.solve(cov, d))
        return m2 <= self.chi2, f"{off:.0f} px, {math.sqrt(m2):.1f} σ"

    def radius_px(self, i: int, j: int, predicted: FloatArray, shape: tuple[int, ...]) -> float:
        """The gate's reach (px) along its widest axis: how far to search for a re-fit."""
        cov = self.covariance(i, j, predicted, shape)
        if cov is None:
            return self.px if self.px is not None else math.inf
        return math.sqrt(self.chi2 * float(np.linalg.eigvalsh(cov).max()))

    def describe(self, i: int, j: int) -> str:
        """The gate in words, for a reason."""
        if self._has_cov(i, j):
            return f"gate {math.sqrt(self.chi2):.2f} σ of the priors' covariance"
        return f"gate {self.px:g} px"


def corner_error(h_est: FloatArray, h_true: FloatArray, shape: tuple[int, ...]) -> float:
    """Mean distance between the image corners mapped by the estimate and by the truth."""
    rows, cols = shape[:2]
    corners = np.array(
        [[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], np.float64
    ).reshape(-1, 1, 2)
    a = cv2.perspectiveTransform(corners, h_est).reshape(-1, 2)
    b = cv2.perspectiveTransform(corners, h_true).reshape(-1, 2)
    return float(np.mean(np.hypot(*(a - b).T)))
