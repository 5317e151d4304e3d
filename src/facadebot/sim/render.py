"""The camera's view of the scene: textured planes through a z-buffer, then exposure and noise.

:meth:`Renderer.render` draws, for a :class:`~facadebot.camera_geometry.CameraPose` and
:class:`~facadebot.camera_geometry.Intrinsics` (any size), the sky and the haze below the
horizon; the ground; every building wall facing the camera; then the scenario's cars, signs,
trees and people, farthest first, blended by their alpha. Each surface piece is clipped to the
space in front of the camera (z > ``NEAR_M``), projected with
:func:`facadebot.camera_geometry.project`'s pinhole, and its texture warped by the exact
plane homography ``H = K R [m·u | m·v | origin − C + ½m(u + v)]`` from the mip level whose
texels are about one pixel there. Depth is exact per pixel: on a plane n·X = n·P₀ the inverse
depth is affine in the pixel, ``1/z = (K⁻ᵀ R n)·(u, v, 1) / n·(P₀ − C)``, and a pixel is
drawn only where it is nearer than what is already there — so walls occlude walls, a tree
behind a building is hidden and one in front moves across the wall with the parallax of its
own depth. Long walls and the ground are drawn in pieces, each with its own mip level.

:class:`CameraEffects` then does what a real camera does to that image: auto-exposure that
follows the scene's brightness with a lag (and an illumination that drifts, as clouds pass),
and sensor noise. Everything is deterministic for a seed.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.camera_geometry import CameraPose, Intrinsics

from .scene import GROUND_M_PER_PX, GROUND_TILE_M, Scene, Surface

FloatArray = npt.NDArray[np.float64]
Image = npt.NDArray[np.uint8]

NEAR_M = 0.05
PIECE_M = 6.0
"""Walls are drawn in pieces this long, each at its own mip level."""
GROUND_BANDS_M = (-2.0, 1.5, 4.0, 9.0, 20.0, 45.0, 100.0, 220.0)
"""Distances ahead of the camera at which the ground's pieces start and end."""
SKY_HORIZON_BGR = np.array([228, 214, 200], np.float32)
SKY_ZENITH_BGR = np.array([205, 150, 95], np.float32)
HAZE_BGR = np.array([150, 150, 146], np.float32)


@dataclass
class Rendered:
    image: Image
    """H × W × 3 BGR."""
    ids: npt.NDArray[np.int16]
    """Per pixel: the surface id drawn there (−1 sky, 0 ground; see ``Scene.labels``)."""
    inv_depth: npt.NDArray[np.float32]
    """Per pixel: 1 / camera z of what is drawn there (0 for the sky)."""


def _clip_near(cam: FloatArray, st: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Sutherland–Hodgman against z ≥ NEAR_M: (N, 3) camera points with their (N, 2) surface
    coordinates → the clipped polygon's."""
    out_c, out_s = [], []
    n = len(cam)
    for i in range(n):
        a, b = cam[i], cam[(i + 1) % n]
        sa, sb = st[i], st[(i + 1) % n]
        ina, inb = a[2] >= NEAR_M, b[2] >= NEAR_M
        if ina:
            out_c.append(a)
            out_s.append(sa)
        if ina != inb:
            f = (NEAR_M - a[2]) / (b[2] - a[2])
            out_c.append(a + f * (b - a))
            out_s.append(sa + f * (sb - sa))
    if len(out_c) < 3:
        return np.empty((0, 3)), np.empty((0, 2))
    return np.array(out_c), np.array(out_s)


def _area(p: FloatArray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(x @ np.roll(y, -1) - y @ np.roll(x, -1)))


@dataclass
class Renderer:
    """Draws a :class:`Scene` (see the module docstring)."""

    scene: Scene
    _sky: dict[tuple[float, ...], Image] = field(default_factory=dict)

    def __post_init__(self) -> None:
        # Every static opaque piece: its surface and its span along u.
        pieces = []
        for k, s in enumerate(self.scene.surfaces):
            n = max(1, math.ceil(s.width_m / PIECE_M))
            for j in range(n):
                pieces.append((k, s.width_m * j / n, s.width_m * (j + 1) / n))
        self._pieces = pieces
        corners = []
        for k, a, b in pieces:
            s = self.scene.surfaces[k]
            h = s.height_m
            corners.append(
                [s.origin + s.u * x + s.v * y for x, y in ((a, 0), (b, 0), (b, h), (a, h))]
            )
        self._corners = np.array(corners, dtype=float).reshape(-1, 4, 3)
        self._normals = np.array([self.scene.surfaces[k].normal for k, _, _ in pieces]).reshape(
            -1, 3
        )

    # ------------------------------------------------------------------- the frame

    def render(self, pose: CameraPose, k: Intrinsics, t_s: float = 0.0) -> Rendered:
        """The noiseless view (exposure 1) from ``pose`` through ``k`` at scene time ``t_s``."""
        frame = self._background(pose, k).copy()
        zbuf = np.zeros((k.height, k.width), np.float32)
        ids = np.full((k.height, k.width), -1, np.int16)
        self._ground(frame, zbuf, ids, pose, k)
        c = pose.centre
        if len(self._pieces):
            facing = np.einsum("ij,ij->i", self._normals, c - self._corners[:, 0]) > 0
            cam = (self._corners - c) @ pose.rotation.T
            x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
            # Outside the view when all four corners are beyond one of the frustum's planes
            # (the near plane, or a side plane through the centre: valid behind it too).
            outside = (
                (z <= NEAR_M).all(axis=1)
                | (k.fx * x + k.cx * z < -z * 0.5).all(axis=1)
                | (k.fx * x - (k.width - 1 - k.cx) * z > z * 0.5).all(axis=1)
                | (k.fy * y + k.cy * z < -z * 0.5).all(axis=1)
                | (k.fy * y - (k.height - 1 - k.cy) * z > z * 0.5).all(axis=1)
            )
            for idx in np.flatnonzero(facing & ~outside):
                sk, a, b = self._pieces[idx]
                s = self.scene.surfaces[sk]
                st = np.array([[a, 0.0], [b, 0.0], [b, s.height_m], [a, s.height_m]])
                self._draw(frame, zbuf, ids, s, st, pose, k, cam[idx])
        overlays: list[tuple[float, Surface]] = []
        for s in self.scene.overlays:
            centre = s.origin + s.u * s.width_m / 2 + s.v * s.height_m / 2
            overlays.append((float(np.linalg.norm(centre - c)), s))
        for bb in self.scene.billboards:
            surf = bb.surface(t_s, c)
            if surf is not None:
                bx, by = bb.spec.position(t_s)
                overlays.append((float(np.hypot(bx - c[0], by - c[1])), surf))
        for _, s in sorted(overlays, key=lambda item: -item[0]):
            if not s.two_sided and float(s.normal @ (c - s.origin)) <= 0:
                continue
            st = np.array(
                [[0.0, 0.0], [s.width_m, 0.0], [s.width_m, s.height_m], [0.0, s.height_m]]
            )
            self._draw(frame, zbuf, ids, s, st, pose, k)
        return Rendered(frame, ids, zbuf)

    def _background(self, pose: CameraPose, k: Intrinsics) -> Image:
        """Sky above the horizon, haze below: a function of each pixel's elevation only (the
        camera has no roll), so cached per tilt and intrinsics."""
        forward = pose.rotation[2]
        key = (round(float(forward[2]), 4), k.fx, k.fy, k.cx, k.cy, k.width, k.height)
        cached = self._sky.get(key)
        if cached is not None:
            return cached
        # Elevation does not depend on the azimuth: compute it for a camera looking north.
        el = math.asin(max(-1.0, min(1.0, float(forward[2]))))
        from facadebot.camera_geometry import look_rotation

        r = look_rotation(math.pi / 2, el)
        u = np.arange(k.width, dtype=np.float32)
        v = np.arange(k.height, dtype=np.float32)[:, None]
        x = (u - k.cx) / k.fx
        y = (v - k.cy) / k.fy
        # world direction = Rᵀ (x, y, 1); its z and horizontal length
        dz = r[0, 2] * x + r[1, 2] * y + r[2, 2]
        dx = r[0, 0] * x + r[1, 0] * y + r[2, 0]
        dy = r[0, 1] * x + r[1, 1] * y + r[2, 1]
        elev = np.arctan2(dz, np.hypot(dx, dy)).astype(np.float32)
        t = np.clip(elev / (math.pi / 2), 0.0, 1.0) ** 0.6
        sky = SKY_HORIZON_BGR * (1 - t[..., None]) + SKY_ZENITH_BGR * t[..., None]
        below = (elev < 0)[..., None]
        img = np.where(below, HAZE_BGR, sky).astype(np.uint8)
        if len(self._sky) > 64:
            self._sky.clear()
        self._sky[key] = img
        return np.asarray(img)

    def _ground(
        self,
        frame: Image,
        zbuf: npt.NDArray[np.float32],
        ids: npt.NDArray[np.int16],
        pose: CameraPose,
        k: Intrinsics,
    ) -> None:
        c = pose.centre
        fwd = pose.rotation[2]
        heading = np.array([fwd[0], fwd[1]])
        norm = float(np.hypot(*heading))
        heading = heading / norm if norm > 1e-6 else np.array([1.0, 0.0])
        lateral = np.array([-heading[1], heading[0]])
        half_fov = math.atan2(k.width / 2, k.fx)
        spread = math.tan(min(math.radians(80.0), half_fov + math.radians(12.0)))
        # The tile's north-west corner nearest the camera: texel (c, r) is at east (c + ½)·m,
        # north −(r + ½)·m from it; the texture wraps, so any corner of the grid will do, and
        # a near one keeps texture coordinates small.
        ox = math.floor(c[0] / GROUND_TILE_M) * GROUND_TILE_M
        oy = math.ceil(c[1] / GROUND_TILE_M) * GROUND_TILE_M
        ground = Surface(
            np.array([ox, oy, 0.0]),
            np.array([1.0, 0.0, 0.0]),
            np.array([0.0, -1.0, 0.0]),
            0.0,
            0.0,
            GROUND_M_PER_PX,
            self.scene.ground,
            0,
            "ground",
            wrap=True,
        )
        for d0, d1 in itertools.pairwise(GROUND_BANDS_M):
            w0, w1 = abs(d0) * spread + 2.0, abs(d1) * spread + 2.0
            pts = [
                c[:2] + heading * d0 - lateral * w0,
                c[:2] + heading * d1 - lateral * w1,
                c[:2] + heading * d1 + lateral * w1,
                c[:2] + heading * d0 + lateral * w0,
            ]
            st = np.array([[p[0] - ox, oy - p[1]] for p in pts])
            self._draw(frame, zbuf, ids, ground, st, pose, k)

    def _draw(
        self,
        frame: Image,
        zbuf: npt.NDArray[np.float32],
        ids: npt.NDArray[np.int16],
        s: Surface,
        st: FloatArray,
        pose: CameraPose,
        k: Intrinsics,
        cam: FloatArray | None = None,
    ) -> None:
        """Draw the part ``st`` ((N, 2) metres along u and v, convex) of surface ``s``."""
        if cam is None:
            world = s.origin + st[:, :1] * s.u + st[:, 1:] * s.v
            cam = (world - pose.centre) @ pose.rotation.T
        cam_c, st_c = _clip_near(cam, st)
        if len(cam_c) == 0:
            return
        px = np.stack(
            [k.fx * cam_c[:, 0] / cam_c[:, 2] + k.cx, k.fy * cam_c[:, 1] / cam_c[:, 2] + k.cy],
            axis=1,
        )
        x0 = max(0, math.floor(px[:, 0].min()))
        x1 = min(k.width, math.ceil(px[:, 0].max()) + 1)
        y0 = max(0, math.floor(px[:, 1].min()))
        y1 = min(k.height, math.ceil(px[:, 1].max()) + 1)
        if x1 <= x0 or y1 <= y0:
            return
        img_area = _area(px)
        if img_area < 0.25:
            return
        texels = _area(st_c) / (s.m_per_px**2)
        tpp = math.sqrt(texels / img_area)
        level = max(0, min(len(s.levels) - 1, math.floor(math.log2(max(tpp, 1.0)) + 0.3)))
        m = s.m_per_px * 2**level
        basis = np.stack([s.u * m, s.v * m, s.origin - pose.centre + 0.5 * m * (s.u + s.v)], axis=1)
        h = k.matrix @ pose.rotation @ basis
        h = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ h
        w_roi, h_roi = x1 - x0, y1 - y0
        tex = s.levels[level]
        border = (
            cv2.BORDER_WRAP
            if s.wrap
            else (cv2.BORDER_CONSTANT if s.has_alpha else cv2.BORDER_REPLICATE)
        )
        warped = cv2.warpPerspective(
            tex, h, (w_roi, h_roi), flags=cv2.INTER_LINEAR, borderMode=border
        )
        mask = np.zeros((h_roi, w_roi), np.uint8)
        shift = 4
        pts = np.round((px - [x0, y0]) * (1 << shift)).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 1, lineType=cv2.LINE_8, shift=shift)
        # Inverse depth on the surface's plane, affine in the pixel.
        n_cam = pose.rotation @ s.normal
        d = float(s.normal @ (s.origin - pose.centre))
        if abs(d) < 1e-9:
            return  # the camera lies in the plane: it sees the surface edge-on
        a, b, c0 = (float(v) for v in np.linalg.solve(k.matrix.T, n_cam) / d)
        us = np.arange(x0, x1, dtype=np.float32) * np.float32(a)
        vs = np.arange(y0, y1, dtype=np.float32)[:, None] * np.float32(b) + np.float32(c0)
        inv = us + vs  # float32 throughout
        zroi = zbuf[y0:y1, x0:x1]
        vis = (mask > 0) & (inv > zroi)
        if s.has_alpha:
            alpha = warped[..., 3]
            vis &= alpha > 0
            a = (alpha.astype(np.float32) * (1.0 / 255.0)) * vis
            roi = frame[y0:y1, x0:x1]
            blended = roi + (warped[..., :3].astype(np.float32) - roi) * a[..., None]
            roi[...] = blended.astype(np.uint8)
            solid = vis & (alpha > 127)
        else:
            np.copyto(frame[y0:y1, x0:x1], warped, where=vis[..., None])
            solid = vis
        np.copyto(zroi, inv, where=solid)
        np.copyto(ids[y0:y1, x0:x1], np.int16(s.ident), where=solid)


@dataclass
class CameraEffects:
    """Auto-exposure with lag, drifting illumination, and sensor noise (seeded).

    Illumination: log-gain an Ornstein–Uhlenbeck process (σ ``illumination_sigma``, correlation
    ``illumination_time_s``), as clouds pass. Auto-exposure: the gain that would bring the
    frame's mean to ``target_mean`` is followed with time constant ``auto_exposure_s``, within
    ×0.5 … ×2.5. Noise: Gaussian, σ ``noise_sigma`` grey levels, per pixel and channel, from a
    bank of pre-drawn fields at random offsets (drawing 0.9 M normals per frame costs more than
    the rest of the frame).
    """

    seed: int = 0
    noise_sigma: float = 2.0
    illumination_sigma: float = 0.08
    illumination_time_s: float = 20.0
    auto_exposure_s: float = 0.6
    target_mean: float = 118.0
    _rng: np.random.Generator = field(init=False)
    _log_light: float = 0.0
    _gain: float | None = None
    _last_t: float | None = None
    _bank: list[npt.NDArray[np.int16]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([self.seed, 11])

    def _noise(self, h: int, w: int) -> npt.NDArray[np.int16]:
        pad = 32
        if not self._bank or self._bank[0].shape[0] < h + pad or self._bank[0].shape[1] < w + pad:
            self._bank = [
                np.round(self._rng.normal(0.0, self.noise_sigma, (h + pad, w + pad, 3))).astype(
                    np.int16
                )
                for _ in range(4)
            ]
        field_ = self._bank[int(self._rng.integers(len(self._bank)))]
        oy, ox = (int(v) for v in self._rng.integers(0, pad, 2))
        return field_[oy : oy + h, ox : ox + w]

    def exposure(self, raw: Image, t_s: float) -> float:
        """Advance illumination and auto-exposure to ``t_s``; the gain for this frame."""
        dt = 0.0 if self._last_t is None else max(0.0, t_s - self._last_t)
        self._last_t = t_s
        if dt > 0:
            a = math.exp(-dt / self.illumination_time_s)
            self._log_light = self._log_light * a + float(
                self._rng.normal(0.0, self.illumination_sigma * math.sqrt(1 - a * a))
            )
        light = math.exp(self._log_light)
        mean = float(cv2.mean(raw)[:3][1]) * light + 1e-3
        wanted = min(2.5, max(0.5, self.target_mean / mean))
        if self._gain is None:
            self._gain = wanted
        else:
            self._gain += (wanted - self._gain) * (1.0 - math.exp(-dt / self.auto_exposure_s))
        return light * self._gain

    def apply(self, raw: Image, t_s: float) -> Image:
        """The frame as the camera delivers it."""
        gain = self.exposure(raw, t_s)
        lut = np.clip(np.arange(256, dtype=np.float32) * gain, 0, 255).astype(np.uint8)
        exposed = cv2.LUT(raw, lut)
        if self.noise_sigma <= 0:
            return np.asarray(exposed, np.uint8)
        noisy = exposed.astype(np.int16) + self._noise(raw.shape[0], raw.shape[1])
        return np.asarray(np.clip(noisy, 0, 255).astype(np.uint8))
