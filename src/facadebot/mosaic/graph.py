"""Every overlapping pair, loop checks and one joint fit of all homographies (registration
steps 10–12 of :mod:`.registration`).

Chaining consecutive pairs lets one bad pair — a repetitive facade registered one window
period off matches itself on the images — move every frame after it. Here:

10. **Every overlapping pair**: the overlap of every two frames is predicted from the current
    estimates (the chain; the priors where both frames have one), and each frame is paired
    with its :data:`NEIGHBOURS` most-overlapping frames (at least :data:`MIN_OVERLAP` of the
    frame), registered on the images without a guess (KLT, SIFT), so that an aliased chain
    does not bias them; where one disagrees with the chain, it is re-fitted from the chain
    and the images choose (:func:`against_estimate`). With priors and a gate a pair
    registered farther than the gate from the priors' prediction is re-fitted from the
    prediction (and from where the two frames match best within the gate of it), and
    rejected if that does not bring it within the gate.
11. **Loop checks**: for every triangle of pairs i → j → k → i the composed homography must
    be the identity: the mean displacement of frame i's points that all three frames see (a
    grid; frame i's corners where too few are) is at most
    :data:`LOOP_TOL_PX` (pairs the images could not register, joined by the priors, take no
    part). The pair with the most failed loops (more failed than passed; of pairs failing
    as many, the one its images say is the more misaligned) is rejected and the loops checked
    again, until no pair fails more loops than it passes; a pair then left alone joining its
    frames, its loops failed and none passed, goes too — unless the priors put it within their
    gate.
12. **Joint fit**: every frame's H_{t→ref} (the reference fixed; each parametrised by its
    four corners in the reference's pixels) fitted to all surviving pairs at once by robust
    least squares (``scipy.optimize.least_squares``, soft-L1 loss with a scale of
    :data:`FIT_SCALE_PX`): the residual of pair i → j at a point x of the two frames' overlap
    is |H_j⁻¹ H_i x − H_ij x| in frame j's pixels. A pair the fit leaves more than
    :data:`INCONSISTENT_PX` off at any of its points is rejected and the fit run again. The
    start is the product along a spanning tree of the surviving pairs (most inliers first)
    from the reference, not the chain. A frame that no surviving pair joins to the reference
    is dropped, with the reasons its pairs were rejected. Each frame placed gets its σ from
    the fit's covariance (:func:`placement_sigma_px`).
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix, diags

from .parallel import parallel_map
from .registration import (
    FloatArray,
    Image,
    PairResult,
    PriorGate,
    _direct_to_reference,
    brightness_matched,
    homography_problem,
    local_misalignment,
    photometric_error,
    prior_offset_px,
    refine_ecc,
)

NEIGHBOURS = 4
"""Each frame is paired with this many of its most-overlapping frames."""
MIN_OVERLAP = 0.2
"""A pair is measured only where the frames are predicted to share this share of a frame."""
LOOP_TOL_PX = 3.0
"""A loop i → j → k → i passes when it moves frame i's corners by at most this (mean, px).
Good pairs close their loops within 0.1–0.6 px on the rendered and real sequences; a pair
one window period off misses by the period (50–250 px)."""
FIT_SCALE_PX = 1.0
"""The soft-L1 loss is quadratic up to about this residual, linear beyond it."""
INCONSISTENT_PX = 3.0
"""A pair the joint fit leaves farther off than this (max over its points) is rejected."""
PRIOR_WEIGHT = 0.1
"""A pair the images could not register, joined by the priors' prediction (method
``prior``), weighs this much against a registered one: it places a frame nothing else
reaches, but does not pull frames the images place (a pose prior is good to tens of px)."""
EXTRA_WEIGHT = 0.25
"""An overlapping pair beyond the chain (not consecutive, not a direct re-fit to the
reference) weighs this much against a chain pair: those are refined on the images (ECC,
the misalignment check) over a larger overlap, and on a scene that is not one plane (a
set-back bay, a far tree) the others are off by 1–3 px where the chain's are within 0.5.
They check the chain (the loops) and carry a frame whose chain pair is rejected."""
MISALIGNED_PX = 0.5
"""A pair that leaves its two images this misaligned (:func:`.local_misalignment`) weighs
half as much as a perfect one: on du2018's fence a pair four frames apart is 1.7 px off."""
MAX_REFITS = 4
"""At most this many pairs are rejected by the joint fit (one per refit)."""
PLACEMENT_WARN_PX = 1.5
"""A frame the joint fit places only to within this (1 σ, its own pixels) is named in a
warning: the fit cannot say where it is any better (the issue's target for every frame)."""
POINT_SIGMA_PX = 1.0
"""The least a pair's H is taken to be off at its sample points (1 σ, px) for the frames' σ:
on the simulated mission's 74 m wall the pairs the fit kept were 0.1–0.9 px off the truth in
their overlaps and 1–5 px at the frames' far corners."""
COVARIANCE_MAX_PARAMS = 1600
"""Up to this many parameters (200 frames) the fit's covariance is computed (JᵀJ dense, its
pseudo-inverse about a second at this size); beyond it no frame gets a σ."""
EXACT_MAX_PARAMS = 800
"""Up to this many parameters (100 frames) the joint fit takes exact trust-region steps on
the dense Jacobian: 16–18 evaluations on the simulated mission's 26 views of a 74 m wall,
where the sparse iterative solver (lsmr) had not converged after 200 (and stopped at a
higher cost, frames far from the reference up to 225 px elsewhere in their flat valley);
beyond it, lsmr with the Jacobian's column scaling."""


@dataclass(frozen=True)
class Edge:
    """One measured pair in the graph: H maps frame ``i``'s pixels to frame ``j``'s (input
    indices; ``i`` > ``j`` for a frame re-fitted straight to the reference after it)."""

    pair: PairResult
    loops_passed: int = 0
    loops_failed: int = 0
    rejected: str | None = None
    fit_residual_px: float = math.nan
    """The joint fit's largest residual at the pair's points (px, frame j)."""
    worst_loop_px: float = math.nan
    """The largest corner displacement of the loops the pair is in (NaN: in none)."""
    backbone: bool = False
    """A pair of the chain: consecutive frames, or a frame re-fitted straight to the
    reference."""
    within_gate: bool = False
    """The priors put it within their gate (:func:`gated`): no alias a window period off."""

    @property
    def key(self) -> tuple[int, int]:
        return (min(self.pair.i, self.pair.j), max(self.pair.i, self.pair.j))

    def to_dict(self) -> dict[str, object]:
        return {
            **self.pair.to_dict(),
            "loops_passed": self.loops_passed,
            "loops_failed": self.loops_failed,
            "chain": self.backbone,
            "within_gate": self.within_gate,
            "worst_loop_px": None
            if math.isnan(self.worst_loop_px)
            else round(self.worst_loop_px, 3),
            "rejected": self.rejected,
            "fit_residual_px": (
                None if math.isnan(self.fit_residual_px) else round(self.fit_residual_px, 4)
            ),
        }


def corners_of(shape: tuple[int, ...]) -> FloatArray:
    rows, cols = shape[:2]
    return np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], np.float64)


def _apply(h: FloatArray, pts: FloatArray) -> FloatArray:
    p = np.column_stack([pts, np.ones(len(pts))]) @ h.T
    return np.asarray(p[:, :2] / p[:, 2:3], dtype=np.float64)


def overlap_polygon(h: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    """The part of frame a (``shape``) that ``h`` (a → b, b of the same shape) maps into
    frame b, as a polygon in a's pixels (empty where none, or where h is implausible)."""
    back = np.asarray(np.linalg.inv(h), np.float64)
    if homography_problem(back, shape) is not None:
        return np.zeros((0, 2))
    rect = corners_of(shape)
    other = _apply(back, rect)
    if not np.all(np.isfinite(other)):
        return np.zeros((0, 2))
    area, poly = cv2.intersectConvexConvex(rect.astype(np.float32), other.astype(np.float32))
    if poly is None or area <= 0:
        return np.zeros((0, 2))
    return np.asarray(poly.reshape(-1, 2), dtype=np.float64)


def overlap_fraction(h: FloatArray, shape: tuple[int, ...]) -> float:
    poly = overlap_polygon(h, shape)
    if len(poly) < 3:
        return 0.0
    rows, cols = shape[:2]
    return float(cv2.contourArea(poly.astype(np.float32))) / float((rows - 1) * (cols - 1))


def candidate_pairs(
    to_ref: Sequence[FloatArray],
    frames: Sequence[int],
    shape: tuple[int, ...],
    priors: Sequence[FloatArray | None] | None,
    neighbours: int = NEIGHBOURS,
) -> list[tuple[int, int]]:
    """(i, j), i < j input indices: each frame with its ``neighbours`` most-overlapping
    frames, overlap predicted by the priors where both frames have one, else by ``to_ref``."""
    m = len(frames)
    share = np.zeros((m, m))
    for s in range(m):
        for t in range(s + 1, m):
            ps = priors[frames[s]] if priors is not None else None
            pt = priors[frames[t]] if priors is not None else None
            if ps is not None and pt is not None:
                h = np.linalg.inv(np.asarray(pt, float)) @ np.asarray(ps, float)
            else:
                h = np.linalg.inv(to_ref[t]) @ to_ref[s]
            share[s, t] = share[t, s] = overlap_fraction(h / h[2, 2], shape)
    chosen: set[tuple[int, int]] = set()
    for s in range(m):
        order = [t for t in np.argsort(-share[s], kind="stable") if t != s]
        for t in order[:neighbours]:
            if share[s, t] >= MIN_OVERLAP:
                chosen.add((frames[min(s, t)], frames[max(s, t)]))
    return sorted(chosen)


def _directed(edges: dict[tuple[int, int], Edge], a: int, b: int) -> FloatArray:
    e = edges[(min(a, b), max(a, b))]
    h = e.pair.homography
    return h if (e.pair.i, e.pair.j) == (a, b) else np.asarray(np.linalg.inv(h), np.float64)


LOOP_GRID = (9, 7)
"""Frame a's pixels a loop is measured at (columns × rows), where all three frames see them."""
LOOP_MIN_POINTS = 4


def _seen_by_all(
    h_ab: FloatArray, h_bc: FloatArray, shape: tuple[int, ...]
) -> npt.NDArray[np.float64] | None:
    """The points of a :data:`LOOP_GRID` of frame a that ``h_ab`` maps into frame b and
    ``h_ab`` then ``h_bc`` into frame c, in front of both (None when fewer than
    :data:`LOOP_MIN_POINTS`)."""
    rows, cols = shape[:2]
    u, v = np.meshgrid(
        np.linspace(0, cols - 1, LOOP_GRID[0]), np.linspace(0, rows - 1, LOOP_GRID[1])
    )
    pts = np.column_stack([u.ravel(), v.ravel()])
    keep = np.ones(len(pts), bool)
    h = np.eye(3)
    for step in (h_ab, h_bc):
        h = step @ h
        with np.errstate(all="ignore"):
            p = np.column_stack([pts, np.ones(len(pts))]) @ h.T
            xy = p[:, :2] / p[:, 2:3]
        keep &= (p[:, 2] > 0) & np.all(np.isfinite(xy), axis=1)
        keep &= (xy[:, 0] >= 0) & (xy[:, 0] <= cols - 1) & (xy[:, 1] >= 0) & (xy[:, 1] <= rows - 1)
    return pts[keep] if keep.sum() >= LOOP_MIN_POINTS else None


def loop_error_px(
    h_ab: FloatArray, h_bc: FloatArray, h_ca: FloatArray, shape: tuple[int, ...]
) -> float:
    """Mean displacement by the loop a → b → c → a (px) of frame a's points that all three
    frames see (:func:`_seen_by_all`), else of frame a's corners. Between views metres apart a
    frame's corners may see the sky or the ground beyond the wall's horizon in another frame:
    there the pairs' H are extrapolated, and three pairs each within half a pixel of the
    truth on the wall had loops failing by 20 px at the corners."""
    pts = _seen_by_all(h_ab, h_bc, shape)
    if pts is None:
        pts = corners_of(shape)
    with np.errstate(all="ignore"):
        moved = _apply(h_ca @ h_bc @ h_ab, pts)
    d = np.hypot(*(moved - pts).T)
    return float(d.mean()) if np.all(np.isfinite(d)) else math.inf


def check_loops(edges: list[Edge], shape: tuple[int, ...]) -> list[Edge]:
    """Step 11 of the module docstring: ``edges`` with their loop counts, the pairs whose
    loops fail rejected (with the reason). A pair the priors put within their gate
    (``within_gate``) left joining its frames alone, its failed loops all through partners
    rejected since, stays for the joint fit (no alias a window period off is within a pose
    prior's gate)."""
    current = {e.key: e for e in edges}
    ever_failed: dict[tuple[int, int], float] = {}  # pair → the worst loop it failed
    while True:
        # A pair joined by the priors alone (method "prior") is no measurement: it neither
        # tests nor is tested (a pose prior is tens of px off; it would fail good loops).
        alive = {
            k: e for k, e in current.items() if e.rejected is None and e.pair.method != "prior"
        }
        adjacent: dict[int, set[int]] = {}
        for a, b in alive:
            adjacent.setdefault(a, set()).add(b)
            adjacent.setdefault(b, set()).add(a)
        passed = dict.fromkeys(alive, 0)
        failed = dict.fromkeys(alive, 0)
        worst_loop: dict[tuple[int, int], float] = dict.fromkeys(alive, math.nan)
        for a, b in alive:
            for c in adjacent[a] & adjacent[b]:
                if c <= b:
                    continue  # each triangle a < b < c once
                err = loop_error_px(
                    _directed(alive, a, b), _directed(alive, b, c), _directed(alive, c, a), shape
                )
                for k in ((a, b), (b, c), (a, c)):
                    if err <= LOOP_TOL_PX:
                        passed[k] += 1
                    else:
                        failed[k] += 1
                    worst_loop[k] = err if math.isnan(worst_loop[k]) else max(worst_loop[k], err)
        for k in alive:
            current[k] = replace(
                current[k],
                loops_passed=passed[k],
                loops_failed=failed[k],
                worst_loop_px=worst_loop[k],
            )
        for k in alive:
            if failed[k]:
                ever_failed[k] = max(ever_failed.get(k, 0.0), worst_loop[k])
        bad = [k for k in alive if failed[k] > passed[k]]
        if not bad:
            # A pair whose loops failed and none passed — its partners rejected before it,
            # now in no loop — is not vouched for by any loop: rejected too where it alone
            # would join its frames (a bridge: a frame whose every pair is a different alias
            # keeps the last of them). Where other pairs join them too it stays, for the
            # joint fit to judge against them: a right pair beside the reference can fail
            # loops only with re-fitted pairs 1–2 px off that are rejected before it.
            for k, worst in ever_failed.items():
                vouched = current[k].within_gate
                if k in alive and passed[k] == 0 and not vouched and _is_bridge(k, alive):
                    current[k] = replace(
                        current[k],
                        rejected=f"its loops failed (up to {worst:.1f} px, tolerance "
                        f"{LOOP_TOL_PX:g} px) and none passed",
                    )
            return list(current.values())
        # The pair with the most net failures goes first (then the one its images say is the
        # more misaligned, then the one with fewer inliers): its neighbours' loops may pass
        # once it is gone (the demo's 74 m wall: a KLT pair re-fitted from the chain, 3.1 px
        # misaligned, and a guided SIFT pair 0.3 px off the truth, each failing their one
        # loop; the SIFT pair went first, and its half of the wall with it).
        k = max(
            bad,
            key=lambda k: (
                failed[k] - passed[k],
                _misaligned(current[k]),
                -current[k].pair.inliers,
            ),
        )
        current[k] = replace(
            current[k],
            rejected=(
                f"failed {failed[k]} of its {failed[k] + passed[k]} loop checks (up to "
                f"{worst_loop[k]:.1f} px, tolerance {LOOP_TOL_PX:g} px)"
            ),
        )


def _misaligned(e: Edge) -> float:
    """How misaligned pair ``e`` leaves its images (px; 0 where unmeasured, a direct re-fit)."""
    mis = e.pair.misalignment_px
    return 0.0 if math.isnan(mis) else float(mis)


def _is_bridge(key: tuple[int, int], alive: dict[tuple[int, int], Edge]) -> bool:
    """Whether the pair ``key`` alone joins its two frames among the ``alive`` pairs."""
    a, b = key
    adjacent: dict[int, set[int]] = {}
    for s, t in alive:
        if (s, t) != key:
            adjacent.setdefault(s, set()).add(t)
            adjacent.setdefault(t, set()).add(s)
    seen, todo = {a}, [a]
    while todo:
        for n in adjacent.get(todo.pop(), set()) - seen:
            if n == b:
                return False
            seen.add(n)
            todo.append(n)
    return True


def spanning_start(edges: list[Edge], frames: Sequence[int], ref: int) -> dict[int, FloatArray]:
    """H_{t→ref} (input index t) of every frame the surviving edges join to the reference
    ``frames[ref]``: products along a maximum spanning tree by inliers, from the reference."""
    alive = {e.key: e for e in edges if e.rejected is None}
    adjacent: dict[int, list[int]] = {}
    for a, b in alive:
        adjacent.setdefault(a, []).append(b)
        adjacent.setdefault(b, []).append(a)
    root = frames[ref]
    placed: dict[int, FloatArray] = {root: np.eye(3)}
    heap: list[tuple[int, int, int]] = []

    def push(a: int) -> None:
        for b in adjacent.get(a, []):
            if b not in placed:
                heapq.heappush(heap, (-alive[(min(a, b), max(a, b))].pair.inliers, a, b))

    push(root)
    while heap:
        _w, a, b = heapq.heappop(heap)
        if b in placed:
            continue
        h = placed[a] @ _directed(alive, b, a)  # b → a → ref
        placed[b] = h / h[2, 2]
        push(b)
    return placed


def _from_corners(
    params: FloatArray, src: FloatArray
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """(m, 3, 3) homographies taking the four ``src`` corners to ``params`` (m × 8), and
    (m, 8, 8) the derivative of each one's first eight entries (row-major; the ninth is 1)
    by its eight parameters.

    With A h = p the direct linear system of the four correspondences (rows
    [x, y, 1, 0, 0, 0, −u x, −u y] · h = u and [0, 0, 0, x, y, 1, −v x, −v y] · h = v for
    the corner (x, y) → (u, v)), u and v appear in their two rows only: A dh = e (1 + h₆ x +
    h₇ y) for a change of either, so ∂h/∂p = A⁻¹ diag(w) with w the corner's projective
    denominator under H."""
    dst = params.reshape(-1, 4, 2)
    m = len(dst)
    a = np.zeros((m, 8, 8))
    rhs = np.zeros((m, 8))
    for k in range(4):
        x, y = src[k]
        u, v = dst[:, k, 0], dst[:, k, 1]
        a[:, 2 * k, 0:3] = [x, y, 1.0]
        a[:, 2 * k, 6] = -u * x
        a[:, 2 * k, 7] = -u * y
        a[:, 2 * k + 1, 3:6] = [x, y, 1.0]
        a[:, 2 * k + 1, 6] = -v * x
        a[:, 2 * k + 1, 7] = -v * y
        rhs[:, 2 * k], rhs[:, 2 * k + 1] = u, v
    a_inv = np.linalg.inv(a)
    h = np.einsum("mab,mb->ma", a_inv, rhs)
    w = h[:, 6:7] * src[:, 0] + h[:, 7:8] * src[:, 1] + 1.0  # (m, 4)
    dh = a_inv * np.repeat(w, 2, axis=1)[:, None, :]
    return np.concatenate([h, np.ones((m, 1))], axis=1).reshape(m, 3, 3), dh


def _sample_points(e: Edge, shape: tuple[int, ...], count: int = 12) -> FloatArray:
    """``count`` points of frame i where pair ``e`` constrains it: the corners and centre of
    its overlap with frame j, where the pair was measured, and frame i's own corners — a pair's
    H holds for the whole plane, and without them the fit may bend a frame's far side, which
    only that frame's pairs see, to settle small disagreements in the overlaps."""
    poly = overlap_polygon(e.pair.homography, shape)
    if len(poly) < 3:
        poly = np.zeros((0, 2))
    centre = poly.mean(axis=0, keepdims=True) if len(poly) else np.zeros((0, 2))
    pts = np.vstack([poly, centre, corners_of(shape)])
    idx = np.round(np.linspace(0, len(pts) - 1, count)).astype(int)
    return np.asarray(pts[idx], np.float64)


@dataclass(frozen=True)
class JointFit:
    to_ref: dict[int, FloatArray]
    """H_{t→ref} of every frame placed, by input index."""
    edges: list[Edge]
    cost: float
    iterations: int
    sigma_px: dict[int, float] = field(default_factory=dict)
    """How well the fit places each frame (input index; the reference 0): 1 σ of its
    corners, in its own pixels, from the fit's covariance (:func:`placement_sigma_px`)."""


def joint_fit(
    edges: list[Edge], frames: Sequence[int], ref: int, shape: tuple[int, ...]
) -> JointFit:
    """Step 12 of the module docstring."""
    for round_ in range(MAX_REFITS + 1):
        start = spanning_start(edges, frames, ref)
        alive = [e for e in edges if e.rejected is None and e.pair.i in start and e.pair.j in start]
        if len(start) < 2 or not alive:
            return JointFit(start, edges, 0.0, 0)
        placed, fitted, cost, nfev, solution = _fit_once(alive, start, frames[ref], shape)
        edges = [replace(e, fit_residual_px=fitted.get(e.key, math.nan)) for e in edges]
        worst = max(fitted, key=lambda k: fitted[k])
        if fitted[worst] <= INCONSISTENT_PX or round_ == MAX_REFITS:
            sigma = placement_sigma_px(*solution, placed)
            return JointFit(placed, edges, cost, nfev, sigma)
        # Only the worst pair per round: the others may fit once it is gone.
        edges = [
            e
            if e.key != worst
            else replace(
                e,
                rejected=f"the joint fit leaves it {fitted[worst]:.1f} px off (inconsistent "
                f"with the other pairs; limit {INCONSISTENT_PX:g} px)",
            )
            for e in edges
        ]
    raise AssertionError("unreachable")


def _weight(e: Edge) -> float:
    """How much pair ``e`` weighs in the joint fit (before its overlap's share): less as the
    images say it leaves them misaligned (:data:`MISALIGNED_PX`)."""
    if e.pair.method == "prior":
        return PRIOR_WEIGHT
    mis = e.pair.misalignment_px
    images = 1.0 if math.isnan(mis) else 1.0 / (1.0 + (mis / MISALIGNED_PX) ** 2)
    return (1.0 if e.backbone else EXTRA_WEIGHT) * images


class PairProblem:
    """The joint fit's least-squares problem over the ``alive`` pairs: the parameters (the
    four corners, in the reference's pixels, of every frame of ``start`` but ``root``), the
    weighted residuals |H_j⁻¹ H_i x − H_ij x| at each pair's sample points (frame j's pixels)
    and their Jacobian, in closed form (a finite-difference one cost 30–40 residual
    evaluations a step: 93 s of a 21-frame wall's 124 s registration)."""

    def __init__(
        self, alive: list[Edge], start: dict[int, FloatArray], root: int, shape: tuple[int, ...]
    ) -> None:
        self.free = [f for f in start if f != root]
        self.slot = {f: k for k, f in enumerate(self.free)}
        self.src = corners_of(shape)
        self.x0 = np.concatenate([_apply(start[f], self.src).ravel() for f in self.free])
        pts = np.stack([_sample_points(e, shape) for e in alive])  # (E, P, 2) in frame i
        self.targets = np.stack(
            [_apply(e.pair.homography, p) for e, p in zip(alive, pts, strict=True)]
        )
        self.homog = np.concatenate([pts, np.ones((*pts.shape[:2], 1))], axis=2)
        weight = np.array([_weight(e) * overlap_fraction(e.pair.homography, shape) for e in alive])
        self.n_edges, self.n_pts = pts.shape[:2]
        self.weights = np.repeat(np.maximum(weight, 1e-3), self.n_pts * 2)
        self.ei = np.array([self.slot.get(e.pair.i, -1) for e in alive])  # −1: the reference
        self.ej = np.array([self.slot.get(e.pair.j, -1) for e in alive])
        self.rows_of = np.arange(self.n_edges * self.n_pts * 2).reshape(self.n_edges, -1)

    def homographies(
        self, params: FloatArray
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Every free frame's H_{t→ref}, then the reference's identity (index −1), and the
        free frames' ∂h/∂params (:func:`_from_corners`)."""
        hs, dh = _from_corners(params, self.src)
        return np.concatenate([hs, np.eye(3)[None]]), dh

    def _mapped(self, hs: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], ...]:
        """Per pair frame j's inverse, and each point mapped into frame j (homogeneous)."""
        hj_inv = np.linalg.inv(hs)[self.ej]
        z = np.einsum("eab,epb->epa", hs[self.ei], self.homog)  # in the reference
        return hj_inv, np.einsum("eab,epb->epa", hj_inv, z)

    def residuals(self, params: FloatArray) -> FloatArray:
        _hj_inv, y = self._mapped(self.homographies(params)[0])
        proj = y[..., :2] / y[..., 2:3]
        return np.asarray((proj - self.targets).ravel() * self.weights, np.float64)

    def jacobian(self, params: FloatArray) -> csr_matrix:
        """∂residuals/∂params: with y = H_j⁻¹ H_i x̃ and d proj = P dy (P = [I₂ | −proj] / y₂,
        Q = P H_j⁻¹), ∂proj/∂H_i[a, b] = Q[:, a] x̃_b and ∂proj/∂H_j[a, b] = −Q[:, a] y_b;
        then through ∂h/∂params of each frame."""
        hs, dh = self.homographies(params)
        hj_inv, y = self._mapped(hs)
        proj = y[..., :2] / y[..., 2:3]
        eye = np.broadcast_to(np.eye(2), (*proj.shape[:2], 2, 2))
        p_mat = np.concatenate([eye, -proj[..., None]], axis=3) / y[..., 2:3, None]
        q = np.einsum("epcd,eda->epca", p_mat, hj_inv)
        lead = (self.n_edges, self.n_pts, 2, 9)
        by_hi = np.einsum("epca,epb->epcab", q, self.homog).reshape(lead)[..., :8]
        by_hj = -np.einsum("epca,epb->epcab", q, y).reshape(lead)[..., :8]
        rows_w = self.weights.reshape(self.n_edges, -1)
        data, rows, cols = [], [], []
        for slots, by_h in ((self.ei, by_hi), (self.ej, by_hj)):
            has = slots >= 0
            if not has.any():
                continue
            block = np.einsum("epch,ehk->epck", by_h[has], dh[slots[has]])
            block = block.reshape(int(has.sum()), -1, 8) * rows_w[has][..., None]
            data.append(block.ravel())
            rows.append(np.repeat(self.rows_of[has], 8, axis=1).ravel())
            col = 8 * slots[has][:, None, None] + np.arange(8)
            cols.append(np.repeat(col, self.n_pts * 2, axis=1).ravel())
        shape = (len(self.weights), len(self.x0))
        if not data:
            return csr_matrix(shape)
        return coo_matrix(
            (np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=shape
        ).tocsr()


def _fit_once(
    alive: list[Edge], start: dict[int, FloatArray], root: int, shape: tuple[int, ...]
) -> tuple[
    dict[int, FloatArray],
    dict[tuple[int, int], float],
    float,
    int,
    tuple[PairProblem, FloatArray],
]:
    """One robust fit of the frames in ``start`` (their first estimates) over the ``alive``
    pairs: the frames' H_{t→ref}, each pair's largest residual (px), the cost, the number
    of evaluations, and the problem with its solution (for :func:`placement_sigma_px`)."""
    problem = PairProblem(alive, start, root, shape)
    exact = len(problem.x0) <= EXACT_MAX_PARAMS  # dense trust-region steps

    def dense(x: FloatArray) -> FloatArray:
        return np.asarray(problem.jacobian(x).toarray())

    fit = least_squares(
        problem.residuals,
        problem.x0,
        jac=dense if exact else problem.jacobian,
        loss="soft_l1",
        f_scale=FIT_SCALE_PX,
        method="trf",
        max_nfev=200,
        tr_solver="exact" if exact else "lsmr",
        x_scale=1.0 if exact else "jac",
    )
    unweighted = problem.residuals(fit.x) / problem.weights
    per_edge = np.hypot(*unweighted.reshape(len(alive), problem.n_pts, 2).transpose(2, 0, 1))
    fitted = {e.key: float(w) for e, w in zip(alive, per_edge.max(axis=1), strict=True)}
    hs = problem.homographies(fit.x)[0]
    slot = problem.slot
    placed = {root: np.eye(3), **{f: hs[slot[f]] / hs[slot[f]][2, 2] for f in problem.free}}
    return placed, fitted, float(fit.cost), int(fit.nfev), (problem, fit.x)


def placement_sigma_px(
    problem: PairProblem, x: FloatArray, placed: dict[int, FloatArray]
) -> dict[int, float]:
    """1 σ of where the fit at ``x`` puts each frame, in the frame's own pixels: the largest
    over its four corners of the covariance's major axis, the covariance s² (JᵀJ)⁻¹ of the
    corners in the reference's pixels (J the Jacobian with the soft-L1 loss's weights at the
    solution, s² the weighted residuals' variance) carried into the frame by H_{t→ref}⁻¹.
    Each pair is a little uncertain and a frame far from the reference along a chain of them
    inherits the sum: on the simulated mission's 74 m wall the frames' σ were 0.5–25 px where
    they were 0.2–21 px off the truth. It is what the pairs' disagreement and
    :data:`POINT_SIGMA_PX` allow, a lower bound where the pairs err alike (on two shorter
    walls frames 3–14 px off had σ a third to a tenth of that). The reference is 0; empty
    where the problem is too large (:data:`COVARIANCE_MAX_PARAMS`)."""
    n = len(x)
    if n == 0 or n > COVARIANCE_MAX_PARAMS:
        return {}
    r = problem.residuals(x)
    jac = problem.jacobian(x)
    z = (r / FIT_SCALE_PX) ** 2
    root_w = (1.0 + z) ** -0.25  # √ρ'(z) of the soft-L1 loss
    jw = diags(root_w) @ jac  # sparse: beyond EXACT_MAX_PARAMS a dense J would not fit
    rw = r * root_w
    dof = max(len(r) - n, 1)
    # No better than :data:`POINT_SIGMA_PX` at a pair of median weight: with few pairs and
    # no loops the residuals are 0 whatever the pairs' errors.
    floor = (POINT_SIGMA_PX * float(np.median(problem.weights))) ** 2
    s2 = max(float(rw @ rw) / dof, floor)
    cov = np.linalg.pinv((jw.T @ jw).toarray()) * s2
    sigma = {f: 0.0 for f in placed if f not in problem.slot}
    for f, k in problem.slot.items():
        h_inv = np.linalg.inv(placed[f])
        worst = 0.0
        for c in range(4):
            block = cov[8 * k + 2 * c : 8 * k + 2 * c + 2, 8 * k + 2 * c : 8 * k + 2 * c + 2]
            p = x[8 * k + 2 * c : 8 * k + 2 * c + 2]
            y = h_inv @ np.array([p[0], p[1], 1.0])
            u = y[:2] / y[2]
            d = (h_inv[:2, :2] - np.outer(u, h_inv[2, :2])) / y[2]  # ∂frame px / ∂reference px
            worst = max(worst, float(np.linalg.eigvalsh(d @ block @ d.T).max()))
        sigma[f] = math.sqrt(max(worst, 0.0))
    return sigma


def measure_graph(
    initial: Sequence[Edge],
    to_ref: Sequence[FloatArray],
    frames: Sequence[int],
    greys: Sequence[Image],
    priors: Sequence[FloatArray | None] | None,
    measure: Callable[[int, int], PairResult | None],
    neighbours: int = NEIGHBOURS,
) -> list[Edge]:
    """``initial`` (the consecutive pairs and direct re-fits already measured) and every
    candidate pair (:func:`candidate_pairs`) ``measure`` registers (None: it could not), each
    checked against the current estimate (:func:`against_estimate`)."""
    shape = greys[frames[0]].shape
    have = {e.key for e in initial}
    where = {f: t for t, f in enumerate(frames)}
    todo = [
        ij for ij in candidate_pairs(to_ref, frames, shape, priors, neighbours) if ij not in have
    ]

    def measured(ij: tuple[int, int]) -> Edge | None:  # side by side (parallel_map)
        i, j = ij
        pair = measure(i, j)
        if pair is None:
            return None
        estimate = np.linalg.inv(to_ref[where[j]]) @ to_ref[where[i]]
        return Edge(against_estimate(pair, estimate / estimate[2, 2], greys))

    return list(initial) + [e for e in parallel_map(measured, todo) if e is not None]


def against_estimate(pair: PairResult, estimate: FloatArray, greys: Sequence[Image]) -> PairResult:
    """``pair`` as registered without a guess, or — where it lands farther than
    :data:`LOOP_TOL_PX` from what the current estimate (the chain) says — re-fitted from the
    estimate, when the images prefer that (a lower photometric error). Tracking from no guess
    converges on the alias nearest no motion: for frames more than half a window period
    apart that is a wrong one, and such pairs, all aliased alike, would outvote the right
    chain in the loop checks. An alias matches worse than the truth wherever the facade is
    not perfectly periodic (bricks, weathering: 7.1 against 3.1 grey levels on the window
    grid), so the images can choose; where they prefer the pair as registered, it stays, to
    be judged by its loops."""
    i, j = pair.i, pair.j
    shape = greys[i].shape
    if prior_offset_px(pair.homography, estimate, shape) <= LOOP_TOL_PX:
        return pair
    refit = _direct_to_reference(greys[j], brightness_matched(greys[i], greys[j]), estimate)
    if refit is None:
        return pair
    a, b = greys[i], brightness_matched(greys[j], greys[i])
    if photometric_error(a, b, refit) > photometric_error(a, b, pair.homography):
        return pair
    px, patches = local_misalignment(a, b, refit)
    return replace(
        pair,
        homography=refit,
        method=f"{pair.method}, re-fitted from the chain (the images prefer it)",
        misalignment_px=px,
        misalignment_patches=patches,
    )


def searched_start(a: Image, b: Image, predicted: FloatArray, gate_px: float) -> FloatArray | None:
    """``predicted`` (frame a → frame b) moved by the translation, within ``gate_px``, at which
    frame a warped by it best matches frame b (normalised cross-correlation of the overlap's
    core against b, one ``cv2.matchTemplate``); None where the overlap is too small."""
    if not math.isfinite(gate_px):
        return None
    g = math.ceil(gate_px)
    rows, cols = b.shape[:2]
    warped = cv2.warpPerspective(a, predicted, (cols, rows), flags=cv2.INTER_LINEAR)
    valid = cv2.warpPerspective(np.ones_like(a), predicted, (cols, rows), flags=cv2.INTER_NEAREST)
    ys, xs = np.nonzero(cv2.erode(valid, np.ones((5, 5), np.uint8)))
    if not len(xs):
        return None
    # The core: the overlap's box, shrunk so that any shift within the gate stays inside b.
    x0, x1 = max(int(xs.min()), g), min(int(xs.max()), cols - 1 - g)
    y0, y1 = max(int(ys.min()), g), min(int(ys.max()), rows - 1 - g)
    if x1 - x0 < 32 or y1 - y0 < 32 or not valid[y0:y1, x0:x1].all():
        return None
    template = warped[y0:y1, x0:x1].astype(np.float32)
    region = b[y0 - g : y1 + g, x0 - g : x1 + g].astype(np.float32)
    score = cv2.matchTemplate(region, template, cv2.TM_CCOEFF_NORMED)
    _lo, _hi, _lo_at, (bx, by) = cv2.minMaxLoc(score)
    shift = np.array([[1.0, 0.0, bx - g], [0.0, 1.0, by - g], [0.0, 0.0, 1.0]])
    return np.asarray(shift @ predicted, np.float64)


def gated(
    e: Edge,
    greys: Sequence[Image],
    priors: Sequence[FloatArray | None],
    gate: PriorGate,
    shape: tuple[int, ...],
    refine: bool = True,
) -> Edge:
    """``e`` checked against the priors (step 10): as it is within the ``gate`` of their
    prediction (or without priors for both frames), re-fitted from the prediction where it is
    not and the re-fit is within the gate, else rejected."""
    i, j = e.pair.i, e.pair.j
    pi, pj = priors[i], priors[j]
    if pi is None or pj is None or e.rejected is not None or not gate.applies(i, j):
        return e
    predicted = np.linalg.inv(np.asarray(pj, float)) @ np.asarray(pi, float)
    predicted = predicted / predicted[2, 2]
    ok, off = gate.check(e.pair.homography, predicted, shape, i, j)
    if ok:
        return replace(e, within_gate=True)
    a, b = greys[i], brightness_matched(greys[j], greys[i])
    # Where the images disagree with the priors, the re-fit starts from the prediction
    # moved to where frame i best matches frame j within the gate — a pose prior is 10–30
    # px off, and started from it alone LK can settle on a sub-period of the texture (half a
    # window) — and from the prediction itself; the images choose between the two.
    found: list[tuple[float, FloatArray]] = []
    searched = searched_start(greys[i], greys[j], predicted, gate.radius_px(i, j, predicted, shape))
    for start in [predicted] if searched is None else [searched, predicted]:
        refit = _direct_to_reference(greys[j], brightness_matched(greys[i], greys[j]), start)
        if refit is not None and gate.check(refit, predicted, shape, i, j)[0]:
            found.append((photometric_error(a, b, refit), refit))
    if found:
        refit = min(found, key=lambda f: f[0])[1]
        pair = replace(
            e.pair,
            homography=refit,
            method=f"{e.pair.method}, re-fitted from the priors ({off} off them)",
        )
        if refine:
            pair = refine_ecc(pair, a, b)
        # A prior the images contradict does not overrule them: where the pair as registered
        # matches the two images better than the re-fit from the priors, it stays, for its
        # loops and the joint fit to judge (an alias one period off matches worse wherever
        # the facade is not perfectly periodic; on one that is, the tie goes to the priors).
        if photometric_error(a, b, e.pair.homography) < photometric_error(a, b, pair.homography):
            return replace(
                e,
                pair=replace(
                    e.pair,
                    method=f"{e.pair.method}, kept {off} off the priors (the images prefer it "
                    "to the re-fit from them)",
                ),
            )
        px, patches = local_misalignment(a, b, pair.homography)
        return replace(
            e,
            pair=replace(pair, misalignment_px=px, misalignment_patches=patches),
            within_gate=gate.check(pair.homography, predicted, shape, i, j)[0],  # after ECC
        )
    return replace(
        e,
        rejected=f"registered {off} from the priors' prediction ({gate.describe(i, j)}), "
        "and not re-fitted within it",
    )


@dataclass(frozen=True)
class Solved:
    to_ref: dict[int, FloatArray]
    """H_{t→ref} of every frame the joint fit placed (input index t)."""
    direct: set[int]
    """The frames placed with a direct re-fit to the reference among their pairs."""
    edges: list[Edge]
    unplaced: dict[int, str]
    """Frames no surviving pair joins to the reference, and why."""
    fit: JointFit


def jointly(
    greys: Sequence[Image],
    used: Sequence[int],
    ref: int,
    pairs: Sequence[PairResult],
    to_ref: Sequence[FloatArray],
    direct: Sequence[bool],
    priors: Sequence[FloatArray | None] | None,
    gate: PriorGate | None,
    measure: Callable[[int, int], PairResult | None],
    refine: bool = True,
) -> Solved:
    """Steps 10–12 of the module docstring over the frames ``used`` (input indices; ``ref``
    indexes it), from the consecutive ``pairs`` and the chained (or directly re-fitted)
    ``to_ref``: the frames placed, the pairs with their checks, the frames left unplaced."""
    shape = greys[used[0]].shape
    root = used[ref]
    initial = [Edge(p, backbone=True) for p in pairs]
    for t, frame in enumerate(used):
        key = (min(frame, root), max(frame, root))
        if direct[t] and t != ref:  # the direct re-fit is a pair too
            direct_pair = PairResult(frame, root, to_ref[t], "direct", 0, 0, math.nan)
            # Beside the reference it replaces the consecutive pair: the chain took it for
            # leaving the two images less misaligned.
            initial = [e for e in initial if e.key != key]
            initial.append(Edge(direct_pair, backbone=True))
    edges = measure_graph(initial, to_ref, used, greys, priors, measure)
    if gate is not None and priors is not None:
        edges = parallel_map(lambda e: gated(e, greys, priors, gate, shape, refine), edges)
    edges = check_loops(edges, shape)
    fit = joint_fit(edges, used, ref, shape)
    unplaced = {}
    for frame in used:
        if frame in fit.to_ref:
            continue
        why = [
            f"{e.pair.i}–{e.pair.j} {e.rejected}"
            for e in fit.edges
            if frame in (e.pair.i, e.pair.j) and e.rejected is not None
        ]
        unplaced[frame] = (
            "no consistent registration joins it to the reference ("
            + ("; ".join(why) if why else "no pair of it registered")
            + ")"
        )
    direct_now = {
        e.pair.i
        for e in fit.edges
        if e.rejected is None and e.pair.method.startswith("direct") and e.pair.i in fit.to_ref
    }
    return Solved(fit.to_ref, direct_now, fit.edges, unplaced, fit)
