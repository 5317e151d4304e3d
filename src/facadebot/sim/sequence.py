"""Rendering a camera moving along a textured facade, with occluders at other depths.

The world: the wall is the plane z = ``wall_depth_m`` (x right, y up, z away from the camera's
start), textured by a real facade photo or a procedural one at ``metres_per_px``. Occluders
are textured cut-outs on their own planes z = depth: a *near tree* (large parallax, so it
covers each wall point briefly), a *far tree* close to the wall (little parallax, so it hides
the same wall area in most frames — the case the temporal median cannot fix), a *sign*, and
optionally a *walking person*. A pinhole camera (horizontal FOV, width × height) translates
along x and pans slightly about the vertical axis; frame t sees

    x_img ≅ K Rₜᵀ M (texture column, row, 1)ᵀ,  M = [[s, 0, X₀ − cₓ], [0, −s, Y₁ − c_y], [0, 0, d − c_z]]

for a plane at depth d with texture scale s, so every plane maps to the image by an exact
homography and the wall's frame-to-reference homographies are known. Frames get Gaussian
noise, a per-frame exposure gain and optional radial distortion (k₁). Everything is seeded.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]


@dataclass(frozen=True)
class SequenceSpec:
    width: int = 360
    height: int = 240
    n_frames: int = 17
    fov_h_deg: float = 60.0
    wall_depth_m: float = 15.0
    travel_m: float = 8.0
    """Total camera translation along the wall."""
    pan_deg: float = 4.0
    """The camera pans from −pan_deg/2 to +pan_deg/2 over the sequence."""
    metres_per_px: float | None = None
    """Texture scale; default: the texture's width spans the wall seen over the whole travel, × 1.15."""
    noise_sigma: float = 2.0
    exposure_jitter: float = 0.04
    distortion_k1: float = 0.0
    person: bool = False
    occluders: bool = True
    """False renders the wall alone: a clean sequence, which occlusion removal must leave be."""
    setback_m: float = 0.0
    """> 0: an opening in the wall, SETBACK_BOX_M, through which a recessed bay's back wall is
    seen this much behind the wall plane (a loggia, a set-back storey): part of the scene, not
    an occluder — it is in ``clean_reference`` and in no occluder mask — and off the wall's
    plane, so it moves with its own parallax in the registered frames, within the opening's
    fixed outline (where the median is about right and a rebuild from the wall is not)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.n_frames < 2:
            raise InputError(f"a sequence needs at least 2 frames (got {self.n_frames})")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise InputError(f"frame size {self.width} × {self.height} is out of range")
        if not 1.0 < self.fov_h_deg < 170.0:
            raise InputError(f"fov_h_deg must be in (1, 170) (got {self.fov_h_deg})")
        if not 0.0 <= self.setback_m <= 10 * self.wall_depth_m:
            raise InputError(
                f"setback_m must be in [0, {10 * self.wall_depth_m:g}] (got {self.setback_m})"
            )


SETBACK_BOX_M = (0.0, 1.8, 4.0, 3.2)
"""The recessed bay (``SequenceSpec.setback_m``): left x, bottom y, width, height in metres on
the wall (the camera's track at y = 0, x = 0 mid-way)."""


@dataclass
class Sequence:
    frames: list[Image]
    occluder_masks: list[npt.NDArray[np.bool_]]
    """Per frame: True where an occluder covers the wall."""
    clean_reference: Image
    """The wall alone, as the reference frame sees it (no noise, no occluders)."""
    to_reference: list[FloatArray]
    """True wall homographies, frame pixels → reference-frame pixels."""
    reference: int
    meta: dict[str, Any] = field(default_factory=dict)
    setback_reference: npt.NDArray[np.bool_] | None = None
    """With ``setback_m``: the reference view's pixels that see the recessed bay."""


def majority_occluded(seq: Sequence) -> npt.NDArray[np.bool_]:
    """The reference view's pixels that an occluder hid in more than half of the frames that
    saw them (each frame's true mask warped into the reference view by its true homography):
    where the temporal median is wrong and only inpainting can help."""
    h, w = seq.clean_reference.shape[:2]
    covered = np.zeros((h, w), np.float32)
    seen = np.zeros((h, w), np.float32)
    for mask, hom in zip(seq.occluder_masks, seq.to_reference, strict=True):
        covered += cv2.warpPerspective(
            mask.astype(np.float32), hom, (w, h), flags=cv2.INTER_NEAREST
        )
        seen += cv2.warpPerspective(
            np.ones_like(mask, np.float32), hom, (w, h), flags=cv2.INTER_NEAREST
        )
    return np.asarray((seen > 0) & (covered > seen / 2))


def procedural_facade(width_px: int, height_px: int, rng: np.random.Generator) -> Image:
    """A brick facade with a regular grid of windows and some stucco bands (BGR)."""
    img = np.zeros((height_px, width_px, 3), np.uint8)
    base = np.array([60, 80, 150], float) + rng.uniform(-15, 15, 3)
    img[:] = base.astype(np.uint8)
    brick_h, brick_w = 9, 24
    for r in range(0, height_px, brick_h):
        shift = (r // brick_h % 2) * brick_w // 2
        for c in range(-shift, width_px, brick_w):
            tone = np.clip(base + rng.normal(0, 14, 3), 0, 255)
            cv2.rectangle(
                img, (c + 1, r + 1), (c + brick_w - 2, r + brick_h - 2), tone.tolist(), -1
            )
    for y in range(height_px // 6, height_px, height_px // 3):
        cv2.rectangle(img, (0, y), (width_px, y + 6), (200, 205, 210), -1)
    win_w, win_h = width_px // 14, height_px // 6
    for row in range(3):
        for col in range(7):
            x = col * width_px // 7 + width_px // 28
            y = row * height_px // 3 + height_px // 12
            cv2.rectangle(img, (x - 3, y - 3), (x + win_w + 3, y + win_h + 3), (225, 225, 225), -1)
            glass = (110 + rng.integers(-20, 20), 90 + rng.integers(-20, 20), 60)
            cv2.rectangle(img, (x, y), (x + win_w, y + win_h), tuple(int(v) for v in glass), -1)
            cv2.line(img, (x + win_w // 2, y), (x + win_w // 2, y + win_h), (225, 225, 225), 2)
    return img


def window_grid_facade(
    columns: int, rows: int, period_px: int, rng: np.random.Generator, brick_tone: float = 14.0
) -> Image:
    """A facade of ``columns`` × ``rows`` identical windows on a strict lattice of
    ``period_px`` (BGR, ``columns · period_px`` wide): the case that aliases a registration —
    shifted by one period the windows match themselves exactly. Only the bricks between them
    differ (each brick's tone drawn with a spread of ``brick_tone`` grey levels; 0: a
    perfectly periodic facade, which no image can place)."""
    width, height = columns * period_px, rows * period_px
    img = np.zeros((height, width, 3), np.uint8)
    base = np.array([60, 80, 150], float)
    img[:] = base.astype(np.uint8)
    brick_h, brick_w = max(3, period_px // 16), max(6, period_px // 6)
    for r in range(0, height, brick_h):
        shift = (r // brick_h % 2) * brick_w // 2
        for c in range(-shift, width, brick_w):
            tone = np.clip(base + rng.normal(0, brick_tone, 3), 0, 255)
            cv2.rectangle(
                img, (c + 1, r + 1), (c + brick_w - 2, r + brick_h - 2), tone.tolist(), -1
            )
    win_w, win_h = period_px // 2, int(period_px * 0.6)
    for row in range(rows):
        for col in range(columns):
            x, y = col * period_px + period_px // 4, row * period_px + period_px // 5
            cv2.rectangle(img, (x - 4, y - 4), (x + win_w + 4, y + win_h + 4), (225, 225, 225), -1)
            cv2.rectangle(img, (x, y), (x + win_w, y + win_h), (120, 95, 60), -1)
            cv2.line(img, (x + win_w // 2, y), (x + win_w // 2, y + win_h), (225, 225, 225), 3)
    return img


def _tree(rng: np.random.Generator, size: int) -> tuple[Image, npt.NDArray[np.float32]]:
    tex = np.zeros((size, size, 3), np.uint8)
    alpha = np.zeros((size, size), np.float32)
    cv2.rectangle(
        alpha, (size // 2 - size // 18, size // 2), (size // 2 + size // 18, size - 1), 1.0, -1
    )
    tex[alpha > 0] = (30, 50, 70)
    crown = np.zeros((size, size), np.float32)
    for _ in range(14):
        cx, cy = rng.integers(size // 4, 3 * size // 4), rng.integers(size // 8, size // 2)
        cv2.circle(crown, (int(cx), int(cy)), int(rng.integers(size // 8, size // 4)), 1.0, -1)
    leaves = rng.integers(0, 255, (size, size)).astype(np.uint8)
    leaves = cv2.GaussianBlur(leaves, (5, 5), 1.5)
    green = np.stack([20 + leaves // 6, 80 + leaves // 3, 30 + leaves // 8], axis=2).astype(
        np.uint8
    )
    tex[crown > 0] = green[crown > 0]
    return tex, np.maximum(alpha, crown)


def _sign(rng: np.random.Generator, size: int) -> tuple[Image, npt.NDArray[np.float32]]:
    tex = np.zeros((size, size, 3), np.uint8)
    alpha = np.zeros((size, size), np.float32)
    cv2.rectangle(alpha, (size // 2 - 3, size // 2), (size // 2 + 3, size - 1), 1.0, -1)
    tex[alpha > 0] = (90, 90, 90)
    cv2.rectangle(alpha, (size // 8, size // 6), (7 * size // 8, size // 2), 1.0, -1)
    cv2.rectangle(tex, (size // 8, size // 6), (7 * size // 8, size // 2), (40, 140, 230), -1)
    for k in range(3):
        y = size // 6 + (k + 1) * size // 12
        cv2.line(tex, (size // 5, y), (4 * size // 5, y), (250, 250, 250), 3)
    return tex, alpha


def _person(size: int) -> tuple[Image, npt.NDArray[np.float32]]:
    tex = np.zeros((size, size, 3), np.uint8)
    alpha = np.zeros((size, size), np.float32)
    cv2.circle(alpha, (size // 2, size // 8), size // 12, 1.0, -1)
    cv2.rectangle(
        alpha, (size // 2 - size // 9, size // 5), (size // 2 + size // 9, size - 1), 1.0, -1
    )
    tex[alpha > 0] = (60, 40, 140)
    return tex, alpha


@dataclass(frozen=True)
class _Occluder:
    """A textured cut-out on its own plane: centre x, bottom y and height in metres (the camera
    at y = 0), at ``depth_m``; ``walk_mps`` moves it along x per frame (a walking person)."""

    name: str
    texture: Image
    alpha: npt.NDArray[np.float32]
    x_m: float
    bottom_m: float
    height_m: float
    depth_m: float
    walk_mps: float = 0.0


def _occluders(spec: SequenceSpec, rng: np.random.Generator) -> list[_Occluder]:
    d = spec.wall_depth_m
    # Drawn even for a clean sequence, so that the noise and exposure that follow from the
    # same seed are the same with and without occluders.
    occluders = [
        _Occluder(
            "far tree", *_tree(rng, 256), x_m=1.5, bottom_m=-4.5, height_m=5.5, depth_m=0.6 * d
        ),
        _Occluder(
            "sign", *_sign(rng, 128), x_m=-3.0, bottom_m=-2.0, height_m=2.4, depth_m=0.55 * d
        ),
        _Occluder(
            "near tree", *_tree(rng, 256), x_m=-1.0, bottom_m=-2.2, height_m=2.6, depth_m=0.27 * d
        ),
    ]
    if not spec.occluders:
        return []
    if spec.person:
        occluders.append(
            _Occluder(
                "person",
                *_person(128),
                x_m=-3.0,
                bottom_m=-1.7,
                height_m=1.8,
                depth_m=0.6 * d,
                walk_mps=0.25,
            )
        )
    return occluders


@dataclass(frozen=True)
class _Bay:
    """The recessed bay: its back wall's texture at ``depth_m`` (larger than the opening, so
    that every viewpoint sees it fill the opening), its top-left corner and scale in metres,
    and the opening: a mask in the wall texture's pixels."""

    texture: Image
    left_m: float
    top_m: float
    scale: float
    depth_m: float
    opening: npt.NDArray[np.float32]


def _setback_bay(
    spec: SequenceSpec, rng: np.random.Generator, wall_shape: tuple[int, ...], scale: float
) -> _Bay:
    """The bay behind SETBACK_BOX_M: an opening in the wall (fixed on the wall's plane) through
    which its own procedural facade, ``setback_m`` further back, is seen."""
    left, bottom, width, height = SETBACK_BOX_M
    depth = spec.wall_depth_m + spec.setback_m
    margin = 0.5 * spec.travel_m * spec.setback_m / spec.wall_depth_m + 1.0  # its parallax
    back_scale = scale * depth / spec.wall_depth_m  # the same detail in pixels as the wall
    cols = max(16, round((width + 2 * margin) / back_scale))
    rows = max(16, round((height + 2 * margin) / back_scale))
    texture = procedural_facade(cols, rows, rng)
    x0, y1 = -wall_shape[1] * scale / 2, wall_shape[0] * scale / 2
    opening = np.zeros(wall_shape[:2], np.float32)
    c0, c1 = round((left - x0) / scale), round((left + width - x0) / scale)
    r0, r1 = round((y1 - bottom - height) / scale), round((y1 - bottom) / scale)
    opening[max(0, r0) : max(0, r1), max(0, c0) : max(0, c1)] = 1.0
    return _Bay(texture, left - margin, bottom + height + margin, back_scale, depth, opening)


def _through_opening(
    frame: npt.NDArray[np.float32],
    bay: _Bay,
    k: FloatArray,
    cam_x: float,
    pan: float,
    wall_h: FloatArray,
) -> npt.NDArray[np.float32]:
    """``frame`` (the wall) with the bay's back wall seen through the opening."""
    size = (frame.shape[1], frame.shape[0])
    hom = _plane_homography(k, cam_x, pan, bay.scale, bay.left_m, bay.top_m, bay.depth_m)
    back = cv2.warpPerspective(bay.texture, hom, size, flags=cv2.INTER_LINEAR).astype(np.float32)
    a = cv2.warpPerspective(bay.opening, wall_h, size, flags=cv2.INTER_LINEAR)[..., None]
    return np.asarray(a * back + (1 - a) * frame, np.float32)


def _plane_homography(
    k: FloatArray, cam_x: float, pan: float, scale: float, left: float, top: float, depth: float
) -> FloatArray:
    """Texture pixels of a plane at ``depth`` (its top-left corner at ``left``, ``top`` metres,
    ``scale`` metres per pixel) → image pixels of the camera at ``cam_x`` panned by ``pan``."""
    r = np.array([[math.cos(pan), 0, math.sin(pan)], [0, 1, 0], [-math.sin(pan), 0, math.cos(pan)]])
    m = np.array([[scale, 0, left - cam_x], [0, -scale, top], [0, 0, depth]])
    flip = np.diag([1.0, -1.0, 1.0])  # image y grows downwards
    h = k @ flip @ r.T @ m
    return np.asarray(h / h[2, 2], dtype=float)


def _composite(
    frame: npt.NDArray[np.float32],
    occluders: list[_Occluder],
    k: FloatArray,
    cam_x: float,
    pan: float,
    t: int,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """``frame`` with the occluders drawn over it far to near, and their coverage (alpha)."""
    size = (frame.shape[1], frame.shape[0])
    mask = np.zeros(frame.shape[:2], np.float32)
    for occ in sorted(occluders, key=lambda o: -o.depth_m):
        scale = occ.height_m / occ.texture.shape[0]
        left = occ.x_m + occ.walk_mps * t - occ.texture.shape[1] * scale / 2
        hom = _plane_homography(
            k, cam_x, pan, scale, left, occ.bottom_m + occ.height_m, occ.depth_m
        )
        col = cv2.warpPerspective(occ.texture, hom, size, flags=cv2.INTER_LINEAR).astype(np.float32)
        a = cv2.warpPerspective(occ.alpha, hom, size, flags=cv2.INTER_LINEAR)[..., None]
        frame = a * col + (1 - a) * frame
        mask = np.maximum(mask, a[..., 0])
    return frame, mask


def render_sequence(spec: SequenceSpec, texture: Image | None = None) -> Sequence:
    """Render the sequence (see the module docstring)."""
    rng = np.random.default_rng(spec.seed)
    wall = texture if texture is not None else procedural_facade(1024, 640, rng)
    f = (spec.width / 2) / math.tan(math.radians(spec.fov_h_deg) / 2)
    k = np.array([[f, 0, spec.width / 2], [0, f, spec.height / 2], [0, 0, 1.0]])
    d = spec.wall_depth_m
    view_width_m = 2 * d * math.tan(math.radians(spec.fov_h_deg) / 2)
    s = spec.metres_per_px or (view_width_m + spec.travel_m) * 1.15 / wall.shape[1]
    x0, y1 = -wall.shape[1] * s / 2, wall.shape[0] * s / 2
    cams = np.linspace(-spec.travel_m / 2, spec.travel_m / 2, spec.n_frames)
    pans = np.radians(np.linspace(-spec.pan_deg / 2, spec.pan_deg / 2, spec.n_frames))
    occluders = _occluders(spec, rng)
    size = (spec.width, spec.height)
    ref = max(0, math.ceil(spec.n_frames / 2) - 1)
    wall_h_of = [_plane_homography(k, c, p, s, x0, y1, d) for c, p in zip(cams, pans, strict=True)]
    # The recessed bay is drawn after the occluders' random draws, so that a sequence without
    # one is the same with or without this option.
    bay = _setback_bay(spec, rng, wall.shape, s) if spec.setback_m > 0 else None
    frames, masks, homs = [], [], []
    for t, (cx, pan) in enumerate(zip(cams, pans, strict=True)):
        background = cv2.warpPerspective(
            wall, wall_h_of[t], size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
        ).astype(np.float32)
        if bay is not None:
            background = _through_opening(background, bay, k, float(cx), float(pan), wall_h_of[t])
        frame, mask = _composite(background, occluders, k, float(cx), float(pan), t)
        gain = 1.0 + rng.uniform(-spec.exposure_jitter, spec.exposure_jitter)
        noisy = frame * gain + rng.normal(0, spec.noise_sigma, frame.shape)
        img = np.clip(noisy, 0, 255).astype(np.uint8)
        if spec.distortion_k1:
            img = _distort(img, k, spec.distortion_k1)
        frames.append(img)
        masks.append(mask > 0.5)
        homs.append(wall_h_of[ref] @ np.linalg.inv(wall_h_of[t]))
    clean = cv2.warpPerspective(
        wall, wall_h_of[ref], size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT
    )
    if bay is not None:
        clean_f = _through_opening(
            clean.astype(np.float32), bay, k, float(cams[ref]), float(pans[ref]), wall_h_of[ref]
        )
        clean = np.clip(np.round(clean_f), 0, 255).astype(np.uint8)
    meta = {
        "spec": asdict(spec),
        "intrinsics": k.tolist(),
        "metres_per_px": s,
        "reference": ref,
        "poses": [
            {"x_m": float(c), "pan_deg": float(math.degrees(p))}
            for c, p in zip(cams, pans, strict=True)
        ],
        "occluders": [{"name": o.name, "depth_m": o.depth_m} for o in occluders],
        "setback": None if bay is None else {"box_m": list(SETBACK_BOX_M), "depth_m": bay.depth_m},
    }
    bay_view = None
    if bay is not None:
        bay_view = cv2.warpPerspective(bay.opening, wall_h_of[ref], size) > 0.5
    return Sequence(frames, masks, clean, [h / h[2, 2] for h in homs], ref, meta, bay_view)


def window_grid_sequence(
    seed: int,
    *,
    n_frames: int = 9,
    period_px: float = 100.0,
    motion_periods: float = 0.9,
    prior_sigma_px: float = 8.0,
) -> tuple[Sequence, list[FloatArray]]:
    """A :func:`window_grid_facade` seen at 360×240 (60°) with windows ``period_px`` apart in
    the image, the camera moving ``motion_periods`` of a period between frames — so that each
    frame also matches the next one a period off — with the usual occluders; and priors (a
    robot's pose prediction): each frame's true homography moved by a seeded Gaussian
    ``prior_sigma_px`` (σ, px, per axis)."""
    spec = SequenceSpec()
    f = (spec.width / 2) / math.tan(math.radians(spec.fov_h_deg) / 2)
    depth = spec.wall_depth_m
    travel = (n_frames - 1) * motion_periods * period_px * depth / f
    m_per_period = period_px * depth / f
    view_m = 2 * depth * math.tan(math.radians(spec.fov_h_deg) / 2)
    columns = math.ceil((view_m + travel) * 1.1 / m_per_period)
    texture_period = 160
    rng = np.random.default_rng(seed)
    texture = window_grid_facade(columns, 3, texture_period, rng)
    seq = render_sequence(
        SequenceSpec(
            seed=seed,
            n_frames=n_frames,
            travel_m=travel,
            pan_deg=2.0,
            metres_per_px=m_per_period / texture_period,
        ),
        texture,
    )
    noise = np.random.default_rng(100 + seed)
    priors = []
    for h in seq.to_reference:
        dx, dy = noise.normal(0, prior_sigma_px, 2)
        priors.append(np.array([[1.0, 0.0, dx], [0.0, 1.0, dy], [0.0, 0.0, 1.0]]) @ h)
    return seq, priors


def bursts(
    seq: Sequence, size: int = 3, *, noise_sigma: float = 2.0, seed: int = 0
) -> tuple[list[Image], list[FloatArray]]:
    """Each frame of ``seq`` taken as a robot takes a shot, ``size`` times standing still: the
    same view, its own camera noise (σ ``noise_sigma``) and a person (a dark box) a step further
    across it in each; the frames and their true homographies to ``seq``'s reference."""
    rng = np.random.default_rng(seed)
    frames, to_reference = [], []
    for view, (frame, h) in enumerate(zip(seq.frames, seq.to_reference, strict=True)):
        rows, cols = frame.shape[:2]
        w, top = max(4, cols // 12), rows // 2
        for k in range(size):
            noisy = frame.astype(np.float32) + rng.normal(0.0, noise_sigma, frame.shape)
            x = (cols // 9) * (1 + k) + (7 * view) % max(1, cols // 3)
            noisy[top : top + rows * 2 // 5, x : x + w] = 40.0
            frames.append(np.clip(noisy, 0, 255).astype(np.uint8))
            to_reference.append(h)
    return frames, to_reference


def _distort(img: Image, k: FloatArray, k1: float) -> Image:
    h, w = img.shape[:2]
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    xn, yn = (xs - k[0, 2]) / k[0, 0], (ys - k[1, 2]) / k[1, 1]
    r2 = xn * xn + yn * yn
    # cv2.remap takes float32 maps only; the intrinsics are float64.
    map_x = ((xn * (1 + k1 * r2)) * k[0, 0] + k[0, 2]).astype(np.float32)
    map_y = ((yn * (1 + k1 * r2)) * k[1, 1] + k[1, 2]).astype(np.float32)
    return np.asarray(
        cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT),
        dtype=np.uint8,
    )


def write_sequence(seq: Sequence, out: Path) -> None:
    """frames/frame_XXX.png, masks/mask_XXX.png, clean_reference.png and frames.json; a file
    that cannot be written is an :class:`InputError` naming it."""
    entries = []
    for t, (frame, mask, hom) in enumerate(
        zip(seq.frames, seq.occluder_masks, seq.to_reference, strict=True)
    ):
        name = f"frame_{t:03d}.png"
        _imwrite(out / "frames" / name, frame)
        _imwrite(out / "masks" / f"mask_{t:03d}.png", mask.astype(np.uint8) * 255)
        entries.append(
            {
                "file": name,
                "pose": seq.meta["poses"][t],
                "to_reference": np.round(hom, 10).tolist(),
                "occluded_fraction": round(float(mask.mean()), 4),
            }
        )
    _imwrite(out / "clean_reference.png", seq.clean_reference)
    path = out / "frames" / "frames.json"
    try:
        path.write_text(json.dumps({**seq.meta, "frames": entries}, indent=1) + "\n")
    except OSError as err:
        raise InputError(f"{path}: cannot write: {err.strerror or err}") from err


def _imwrite(path: Path, image: Image | npt.NDArray[np.uint8]) -> None:
    """``cv2.imwrite`` answers a failed write with False only: make it an error."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{path.parent}: cannot create the folder: {err.strerror or err}") from err
    if not cv2.imwrite(str(path), image):
        raise InputError(f"{path}: cannot write the image")
