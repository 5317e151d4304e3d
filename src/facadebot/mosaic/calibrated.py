"""The joint fit with the cameras' calibration: one pose per frame, not eight free numbers
(registration step 13, where the capture geometry is known).

Every frame of a wall sees one plane. Where the camera's intrinsics K and a prior of its pose
are known (a robot's frames.json: the PTZ's intrinsics, the EKF's pose, the head's angles),
the homography of frame t is not any 3 × 3 matrix: it is W_t = K_t [r₁ r₂ −R_t C_t], the
wall's plane (s along it, z up, metres) seen by a camera at C_t (wall coordinates) turned by
R_t — six numbers. The eight-number fit of :mod:`.graph` lets a chain of frames bend: each
pair holds where the two frames overlap and nowhere else, and along a 74 m wall seen
obliquely from 6–10 m the frames far from the reference drifted 10–60 px off the truth
though every pair was within 1–2 px of it where it was measured. With one pose per frame
a pair's homography W_j W_i⁻¹ holds over the whole plane by construction, and a pair whose
homography no pair of poses gives — features on a tree in front of the wall, an alias — is
found: it is left this far off where every other pair fits within a pixel.

:func:`pose_fit` fits every frame's pose to the surviving pairs by robust least squares (a
pair the priors joined weighs :data:`.graph.PRIOR_WEIGHT` and is not judged; it is left out
where the image pairs join its two frames, :func:`_not_redundant`) — the residual of
pair i → j at a grid of frame i's points that land in frame j is |W_j W_i⁻¹ x − H_ij x| in
frame j's pixels — with each pose
held to its prior by :data:`ANGLE_SIGMA_DEG` and :data:`POSITION_SIGMA_M` (the prior sets the
wall's frame, what the images cannot: where along the wall, how far, how big). The pair the
fit leaves farthest beyond :data:`INCONSISTENT_PX` is rejected and the fit run again, until
none is. A frame no surviving image pair joins to the reference is placed by its prior pose
alone (and says so). Each frame's σ comes from the fit's covariance, sampled
(:data:`SIGMA_SAMPLES`), in its own pixels relative to the reference.

Measured on the demo mission's stored frames (``make demo``, Hall A), each frame's error
against the true cameras (the largest over its pixels that see the wall), eight numbers per
frame → a pose per frame: wall 5 max 11.1 → 3.6 px, wall 6 4.3 → 0.9 px, wall 7 61 → 2.9 px,
with the priors' yaw put 3° off on purpose (the fit re-estimates the orientation; a compass
is good to a few degrees, the simulator's to 0.3°).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from .graph import PRIOR_WEIGHT, Edge, _apply, _is_bridge
from .registration import FloatArray

ANGLE_SIGMA_DEG = 3.0
"""How far a prior's orientation is trusted (1 σ, each axis): a compass is good to a few
degrees; the images fix the rest."""
POSITION_SIGMA_M = 0.5
"""How far a prior's camera position is trusted along the wall and away from it (1 σ): a GPS
fix near a building."""
HEIGHT_SIGMA_M = 0.05
"""The camera's height above the wall's foot (1 σ): the mount on level ground."""
INCONSISTENT_PX = 3.0
"""A pair the fit leaves farther off than this (max over its points, frame j's pixels) is
rejected: on the demo's walls good pairs are left within 1.5 px, a pair matched on a tree in
front of the wall 7–10 px."""
BRIDGE_INCONSISTENT_PX = 6.0
"""The same for a pair that alone joins its frames on the images: rejecting it leaves them to
their pose priors, tens of px off (a GPS fix near a building), so it goes only where it is
clearly worse than that. NE49's wall 0: a bridge left 3.3 px off (11.7 px from the truth at
its worst point) placed three views better than their priors did (majority-occluded region
15.9 against 10.9 dB); the demo's wall 1: one left 7–10 px off was 26 px from the truth."""
MAX_REJECTED = 8
"""At most this many pairs are rejected (one per refit)."""
POINT_GRID = (9, 7)
MAX_POINTS = 16
"""A pair is measured at up to this many points of a grid over frame i that land in frame j."""
MIN_POINTS = 4
SIGMA_SAMPLES = 64
"""Draws of the poses from the fit's covariance for each frame's σ."""


@dataclass(frozen=True)
class CameraPrior:
    """What a frame's capture says of its camera: intrinsics K and the wall → image homography
    W (wall coordinates (s, z, 1) in metres to pixels) of its prior pose."""

    k: FloatArray
    wall_to_image: FloatArray


@dataclass(frozen=True)
class PoseFit:
    to_ref: dict[int, FloatArray]
    """H_{t→ref} of every frame (input index), H[2, 2] = 1."""
    edges: list[Edge]
    """The edges given, the pairs this fit rejected marked so, each kept one's residual."""
    by_prior: set[int]
    """Frames no surviving image pair joins to the reference: placed by their prior alone."""
    sigma_px: dict[int, float]
    iterations: int
    misfit_px: float
    """The median, over the image pairs kept, of each one's largest residual (px): how well
    camera poses explain the images at all (0 without image pairs)."""
    left_out: int = 0
    """Pairs the priors joined between frames the image pairs join, not fitted
    (:func:`_not_redundant`)."""


def _pose_of(prior: CameraPrior) -> tuple[FloatArray, FloatArray]:
    """(R, C) of the prior: K⁻¹ W = λ [r₁ r₂ −R C], the sign making the wall ahead."""
    m = np.linalg.inv(prior.k) @ prior.wall_to_image
    scale = 0.5 * (np.linalg.norm(m[:, 0]) + np.linalg.norm(m[:, 1]))
    m = m / scale
    centre_px = np.array([prior.k[0, 2], prior.k[1, 2], 1.0])
    seen = np.linalg.solve(prior.wall_to_image, centre_px)
    if (m @ (seen / seen[2]))[2] < 0:  # the wall point at the image centre is behind: flip
        m = -m
    u, _s, vt = np.linalg.svd(m[:, :2], full_matrices=False)
    r12 = u @ vt
    rotation = np.column_stack([r12, np.cross(r12[:, 0], r12[:, 1])])
    return rotation, -rotation.T @ m[:, 2]


def _wall_to_image(k: FloatArray, rotation: FloatArray, centre: FloatArray) -> FloatArray:
    return np.asarray(k @ np.column_stack([rotation[:, 0], rotation[:, 1], -rotation @ centre]))


def _edge_points(e: Edge, shape: tuple[int, ...]) -> FloatArray:
    """Where pair ``e`` is measured: the points of frame i that land in frame j; for a pair the
    priors joined across frames that do not overlap (guards apart), frame i's middle — the
    priors' relative placement of the two holds for the plane, and errors the two priors
    share (a GPS bias) cancel in it."""
    pts = _pair_points(e.pair.homography, shape)
    if e.pair.method == "prior" and len(pts) < MIN_POINTS:
        return _inner_points(shape)
    return pts


def _pair_points(h: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    height, width = shape[:2]
    u, v = np.meshgrid(
        np.linspace(0, width - 1, POINT_GRID[0]), np.linspace(0, height - 1, POINT_GRID[1])
    )
    pts = np.stack([u.ravel(), v.ravel()], axis=1)
    there = _apply(h, pts)
    inside = (
        (there[:, 0] >= 0) & (there[:, 0] < width) & (there[:, 1] >= 0) & (there[:, 1] < height)
    )
    pts = pts[inside]
    if len(pts) > MAX_POINTS:
        pts = pts[np.round(np.linspace(0, len(pts) - 1, MAX_POINTS)).astype(int)]
    return np.asarray(pts, np.float64)


class _Problem:
    """The poses of ``frames`` (deltas from their priors: a rotation vector, then the centre
    in wall coordinates) against the ``alive`` pairs, measured at their ``points``
    (:func:`_edge_points`), and the priors."""

    def __init__(
        self,
        alive: list[Edge],
        points: list[FloatArray],
        frames: Sequence[int],
        priors: Sequence[CameraPrior | None],
    ) -> None:
        self.frames = list(frames)
        self.slot = {f: n for n, f in enumerate(self.frames)}
        self.k = np.stack([np.asarray(priors[f].k, float) for f in self.frames])  # type: ignore[union-attr]
        poses = [_pose_of(priors[f]) for f in self.frames]  # type: ignore[arg-type]
        self.r0 = np.stack([r for r, _c in poses])
        self.c0 = np.stack([c for _r, c in poses])
        pts = points
        width = MAX_POINTS
        self.pts = np.zeros((len(alive), width, 2))
        self.mask = np.zeros((len(alive), width), bool)
        self.targets = np.zeros((len(alive), width, 2))
        for n, (e, p) in enumerate(zip(alive, pts, strict=True)):
            self.pts[n, : len(p)] = p
            self.mask[n, : len(p)] = True
            self.targets[n, : len(p)] = _apply(e.pair.homography, p) if len(p) else p
        # A pair the images could not register, joined by the priors' prediction (ECC-refined
        # where that converged), links frames nothing else does but pulls little.
        self.weight = np.array([PRIOR_WEIGHT if e.pair.method == "prior" else 1.0 for e in alive])
        self.ei = np.array([self.slot[e.pair.i] for e in alive], int)
        self.ej = np.array([self.slot[e.pair.j] for e in alive], int)
        self.prior_scale = np.tile(
            [math.radians(ANGLE_SIGMA_DEG)] * 3
            + [POSITION_SIGMA_M, HEIGHT_SIGMA_M, POSITION_SIGMA_M],
            len(self.frames),
        )

    def walls(self, x: FloatArray) -> npt.NDArray[np.float64]:
        """W_t (frames × 3 × 3) at parameters ``x``."""
        d = x.reshape(-1, 6)
        out = np.empty((len(self.frames), 3, 3))
        for n in range(len(self.frames)):
            turn = cv2.Rodrigues(d[n, :3].reshape(3, 1))[0]
            out[n] = _wall_to_image(self.k[n], turn @ self.r0[n], self.c0[n] + d[n, 3:])
        return out

    def pair_residuals(self, x: FloatArray) -> npt.NDArray[np.float64]:
        """(edges, points, 2) residuals in frame j's pixels (0 at padding)."""
        w = self.walls(x)
        h = np.einsum("eab,ebc->eac", w[self.ej], np.linalg.inv(w[self.ei]))
        homog = np.concatenate([self.pts, np.ones((*self.pts.shape[:2], 1))], axis=2)
        y = np.einsum("eab,epb->epa", h, homog)
        with np.errstate(divide="ignore", invalid="ignore"):
            proj = y[..., :2] / y[..., 2:3]
        r = np.where(self.mask[..., None], proj - self.targets, 0.0)
        return np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6)

    def residuals(self, x: FloatArray) -> FloatArray:
        weighted = self.pair_residuals(x) * self.weight[:, None, None]
        return np.concatenate([weighted.ravel(), x / self.prior_scale])

    def sparsity(self) -> lil_matrix:
        n_pairs = self.pts.size  # two residuals a point slot, padding included
        sparse = lil_matrix((n_pairs + 6 * len(self.frames), 6 * len(self.frames)), dtype=int)
        rows = 2 * MAX_POINTS
        for n, (i, j) in enumerate(zip(self.ei, self.ej, strict=True)):
            for f in (i, j):
                sparse[n * rows : (n + 1) * rows, 6 * f : 6 * f + 6] = 1
        for c in range(6 * len(self.frames)):
            sparse[n_pairs + c, c] = 1
        return sparse

    def edge_max_px(self, x: FloatArray) -> FloatArray:
        return np.asarray(np.hypot(*self.pair_residuals(x).transpose(2, 0, 1)).max(axis=1))


def _joined(edges: list[Edge], root: int) -> set[int]:
    neighbours: dict[int, set[int]] = {}
    for e in edges:
        neighbours.setdefault(e.pair.i, set()).add(e.pair.j)
        neighbours.setdefault(e.pair.j, set()).add(e.pair.i)
    seen, todo = {root}, [root]
    while todo:
        for g in neighbours.get(todo.pop(), ()):
            if g not in seen:
                seen.add(g)
                todo.append(g)
    return seen


def pose_fit(
    edges: list[Edge],
    frames: Sequence[int],
    root: int,
    priors: Sequence[CameraPrior | None],
    shape: tuple[int, ...],
) -> PoseFit:
    """The module docstring's fit of ``frames`` (input indices, each with a prior; ``root``
    the reference) over ``edges`` (:mod:`.graph`'s, with their rejections)."""
    used = set(frames)
    edges = list(edges)
    points = {
        n: _edge_points(e, shape)
        for n, e in enumerate(edges)
        if e.rejected is None and e.pair.i in used and e.pair.j in used
    }
    measured = [n for n, pts in points.items() if len(pts) >= MIN_POINTS]
    x = np.zeros(6 * len(frames))
    evaluations = 0
    for round_ in range(MAX_REJECTED + 1):
        usable = _not_redundant(edges, measured)
        problem = _Problem([edges[n] for n in usable], [points[n] for n in usable], frames, priors)
        fit = least_squares(
            problem.residuals,
            x,
            jac_sparsity=problem.sparsity(),
            loss="soft_l1",
            f_scale=1.0,
            method="trf",
            x_scale="jac",
            max_nfev=200,
        )
        x, evaluations = fit.x, evaluations + int(fit.nfev)
        worst = problem.edge_max_px(x)
        for n, px in zip(usable, worst, strict=True):
            edges[n] = replace(edges[n], fit_residual_px=float(px))
        # The priors' pairs are as good as the priors: tens of px; they are not judged here.
        joining = {edges[n].key: edges[n] for n in usable if edges[n].pair.method != "prior"}
        limit = np.array(
            [
                math.inf
                if edges[n].pair.method == "prior"
                else BRIDGE_INCONSISTENT_PX
                if _is_bridge(edges[n].key, joining)
                else INCONSISTENT_PX
                for n in usable
            ]
        )
        excess = worst - limit
        if not len(usable) or excess.max() <= 0 or round_ == MAX_REJECTED:
            break
        k = int(np.argmax(excess))
        bad = usable[k]
        edges[bad] = replace(
            edges[bad],
            rejected=f"no camera poses give it: the calibrated fit leaves it {worst[k]:.1f} px "
            f"off (limit {limit[k]:g} px{' for a pair that alone joins its frames' if limit[k] == BRIDGE_INCONSISTENT_PX else ''}; "
            "features off the wall's plane, or an alias)",
        )
    walls = problem.walls(x)
    ref = walls[problem.slot[root]]
    to_ref = {}
    for f in frames:
        h = ref @ np.linalg.inv(walls[problem.slot[f]])
        to_ref[f] = h / h[2, 2]
    images = [edges[n] for n in usable if edges[n].pair.method != "prior"]
    return PoseFit(
        to_ref,
        edges,
        set(frames) - _joined(images, root),
        _sigma_px(problem, fit, to_ref, root, shape),
        evaluations,
        float(np.median([e.fit_residual_px for e in images])) if images else 0.0,
        len(measured) - len(usable) - sum(edges[n].rejected is not None for n in measured),
    )


def _not_redundant(edges: list[Edge], measured: list[int]) -> list[int]:
    """The pairs of ``measured`` the fit uses: those not rejected, less each pair the priors
    joined (method ``prior``) between two frames the image pairs among them already join,
    directly or through others. Each frame's own pose prior holds it already, and such a pair
    is as far off as the priors' relative error (12–17 px between guards on the demo's 74 m
    wall), which shared GPS errors make alike for every frame of a guard: eight of them
    between two guards pulled the one image pair across the joint 10–15 px off, and every
    frame beyond it (the 74 m wall 9 px off the true cameras, median, where without them
    2.9). Where an image pair across is rejected its frames come apart and the priors' pairs
    between them count again."""
    images = [
        edges[n] for n in measured if edges[n].rejected is None and edges[n].pair.method != "prior"
    ]
    group: dict[int, int] = {}
    for e in images:
        if e.pair.i not in group:
            for f in _joined(images, e.pair.i):
                group[f] = e.pair.i
    return [
        n
        for n in measured
        if edges[n].rejected is None
        and (
            edges[n].pair.method != "prior"
            or edges[n].pair.i not in group
            or group[edges[n].pair.i] != group.get(edges[n].pair.j)
        )
    ]


def _inner_points(shape: tuple[int, ...]) -> FloatArray:
    """A 3 × 3 grid over the middle half of a frame: where it sees the wall, not the sky by
    its corners (where the plane's image thins to its horizon, any error is magnified)."""
    height, width = shape[:2]
    u, v = np.meshgrid(
        np.linspace(0.25, 0.75, 3) * (width - 1), np.linspace(0.25, 0.75, 3) * (height - 1)
    )
    return np.stack([u.ravel(), v.ravel()], axis=1)


def _sigma_px(
    problem: _Problem,
    fit: object,
    to_ref: dict[int, FloatArray],
    root: int,
    shape: tuple[int, ...],
) -> dict[int, float]:
    """Each frame's σ in its own pixels: the RMS over draws of the poses from the fit's
    covariance s² (JᵀJ)⁻¹ (scipy's J at the solution already carries the soft-L1 loss's
    weights) of how far its middle moves relative to the reference."""
    x = np.asarray(fit.x)  # type: ignore[attr-defined]
    jac = fit.jac  # type: ignore[attr-defined]
    info = jac.T @ jac
    info = np.asarray(info.todense() if hasattr(info, "todense") else info)
    dof = max(len(fit.fun) - len(x), 1)  # type: ignore[attr-defined]
    s2 = max(2.0 * float(fit.cost) / dof, 1.0)  # type: ignore[attr-defined]
    cov = np.linalg.pinv(info) * s2
    rng = np.random.default_rng(0)
    try:
        draws = rng.multivariate_normal(x, cov, size=SIGMA_SAMPLES, method="eigh")
    except (np.linalg.LinAlgError, ValueError):
        return {}
    pts = _inner_points(shape)
    spread: dict[int, list[float]] = {f: [] for f in to_ref}
    for sample in draws:
        walls = problem.walls(sample)
        ref = walls[problem.slot[root]]
        for f, h in to_ref.items():
            moved = np.linalg.inv(ref @ np.linalg.inv(walls[problem.slot[f]])) @ h
            back = _apply(moved, pts)
            spread[f].append(float(np.linalg.norm(back - pts, axis=1).max()))
    return {
        f: 0.0 if f == root else float(np.sqrt(np.mean(np.square(v)))) for f, v in spread.items()
    }
