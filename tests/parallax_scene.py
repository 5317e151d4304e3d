"""A tree in front of a procedural facade seen from two places, for the parallax tests and
bench/mosaic.py's comparison of dense flow with the plane sweep."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np


def tree_in_front(baseline_m: float, seed: int) -> tuple[Any, ...]:
    """Two views on the canvas of a 10 m × 6 m procedural facade (0.02 m/px, 1 m margin),
    from 8 m out, ``baseline_m`` apart: the wall registered, and a 3 m tree 2 m in front of it
    composited where each camera sees it (between planes parallel to the wall the projection
    is affine); and where the tree hides the wall in both."""
    from facadebot.mosaic.canvas import Canvas, Rectification
    from facadebot.mosaic.parallax import WallGeometry
    from facadebot.sim.facade_texture import facade_style, facade_texture
    from facadebot.sim.sprites import tree_sprite

    m, margin, length, height, d, e = 0.02, 1.0, 10.0, 6.0, 8.0, 2.0
    w, h = round((length + 2 * margin) / m), round((height + 2 * margin) / m)
    rng = np.random.default_rng(seed)
    wall = np.zeros((h, w, 3), np.uint8)
    tex = facade_texture(length, height, m, facade_style(rng), rng)
    wall[round(margin / m) :][: tex.shape[0], round(margin / m) :][:, : tex.shape[1]] = tex
    tree = tree_sprite(rng, 3.0)
    cams = [(length / 2 - baseline_m / 2, d, 1.5), (length / 2 + baseline_m / 2, d, 1.5)]
    views, covers = [], []
    for cx, cd, cz in cams:
        # A sprite pixel (x, z) on the plane e in front, seen from (cx, cd, cz), lands on the
        # wall at c + d / (d − e) · (p − c): canvas u = (s + margin) / m, v = (height + margin − z) / m.
        k = cd / (cd - e)
        sx, sz = 4.0, 0.0  # the sprite's left edge and foot on its plane
        px_m = tree.m_per_px
        a = np.array(
            [
                [k * px_m / m, 0.0, (cx + k * (sx - cx) + margin) / m],
                [0.0, k * px_m / m, (height + margin - (cz + k * (sz + tree.height_m - cz))) / m],
            ]
        )
        rgb = cv2.warpAffine(tree.image[..., :3], a, (w, h), flags=cv2.INTER_LINEAR)
        alpha = cv2.warpAffine(tree.image[..., 3], a, (w, h), flags=cv2.INTER_LINEAR) / 255.0
        view = (wall * (1 - alpha[..., None]) + rgb * alpha[..., None]).astype(np.uint8)
        views.append(view)
        covers.append(alpha > 0.5)
    canvas = Canvas(np.eye(3), w, h, m)
    rect = Rectification(np.eye(3), (0.0, 0.0, float(w), float(h)), m)
    geo = WallGeometry((0.0, 0.0), (length, 0.0), height, cams)
    return views, canvas, rect, geo, covers[0] & covers[1], covers[0] | covers[1]
