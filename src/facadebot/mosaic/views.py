"""Frames of one view: a burst taken standing still (registration step 0, :mod:`.registration`).

A robot takes each shot as a burst — three frames a tenth of a second apart, the truck and the
head still — so that the temporal median has more than one sample where a person walks
through. Such frames differ only by noise and by what moves in front of the wall. Registered
as if they were views metres apart (KLT, ECC, every overlapping pair, the loop checks, the
joint fit) each costs what a real pair costs and tells nothing: their loops close trivially,
and a wall of 25 bursts becomes 75 frames to fit jointly (on the simulated mission's longest
wall, minutes).

So a run of consecutive frames that the first of the run places within ``still_px`` of no
motion — KLT and the robust fit (which leaves out what moves in front of the wall), no frame
corner moved farther, and the two images left within it (:func:`.registration.local_misalignment`)
— is one view. One frame of each view (the reference where it is one of them, else the run's
first) takes part in registration steps 1–12; each other frame is registered to it alone —
that KLT pair, no ECC (under a pixel of motion there is nothing for it to add) — and its
H_{t→ref} is its view frame's times that pair's. A frame that does not register so starts a
view of its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import cv2
import numpy as np

from .graph import corners_of
from .registration import (
    FloatArray,
    Image,
    PairResult,
    Registration,
    RegistrationError,
    brightness_matched,
    local_misalignment,
    match_pair,
)


@dataclass(frozen=True)
class View:
    frame: int
    """The input frame that stands for the view in registration steps 1–12."""
    others: tuple[PairResult, ...] = ()
    """Each other frame of the view registered to ``frame`` (``i`` the other frame, ``j``
    ``frame``)."""


def still_pair(greys: Sequence[Image], t: int, frame: int, still_px: float) -> PairResult | None:
    """Frame ``t`` registered to ``frame`` (KLT and the robust fit: what moves in front of the
    wall is left out by the fit) when the homography moves no corner of the frame farther
    than ``still_px`` and leaves the two images within it; else None."""
    a, b = greys[t], greys[frame]
    if a.shape != b.shape:
        return None
    b = brightness_matched(b, a)
    # First the cheap test: most windows of the two frames in place (no features, no fit) —
    # frames a camera took moving, video or metres apart, fail it in a few milliseconds.
    px, windows = local_misalignment(a, b, None)
    if not windows or math.isnan(px) or px > still_px:
        return None
    try:
        pair = match_pair(a, b, method="klt", i=t, j=frame)
    except RegistrationError:
        return None
    if corner_shift_px(pair.homography, a.shape) > still_px:
        return None
    px, windows = local_misalignment(a, b, pair.homography)
    if not windows or math.isnan(px) or px > still_px:
        return None
    return replace(pair, method="klt, one view", misalignment_px=px, misalignment_patches=windows)


def corner_shift_px(h: FloatArray, shape: tuple[int, ...]) -> float:
    """How far ``h`` moves the farthest of the frame's four corners (px)."""
    corners = corners_of(shape)
    moved = cv2.perspectiveTransform(corners.reshape(-1, 1, 2), h).reshape(-1, 2)
    return float(np.max(np.hypot(*(moved - corners).T)))


def same_views(greys: Sequence[Image], still_px: float, reference: int | None) -> list[View]:
    """The frames grouped into views, in input order (see the module docstring): a frame
    joins the run before it when :func:`still_pair` places it on the run's first frame; every
    frame a view of its own where ``still_px`` is 0."""
    runs: list[tuple[int, list[PairResult]]] = []
    for t in range(len(greys)):
        pair = still_pair(greys, t, runs[-1][0], still_px) if runs and still_px > 0 else None
        if pair is None:
            runs.append((t, []))
        else:
            runs[-1][1].append(pair)
    views = []
    for first, pairs in runs:
        members = [first, *(p.i for p in pairs)]
        if reference is None or reference == first or reference not in members:
            views.append(View(first, tuple(pairs)))
            continue
        # The reference stands for its view: the others are registered to it instead.
        others, alone = [], []
        for t in members:
            if t != reference:
                pair = still_pair(greys, t, reference, still_px)
                if pair is None:
                    alone.append(View(t))
                else:
                    others.append(pair)
        views += [View(reference, tuple(others)), *alone]
    return sorted(views, key=lambda v: v.frame)


def with_view_frames(reg: Registration, views: Sequence[View]) -> Registration:
    """``reg`` (of the views' frames) with every other frame of each view: placed through its
    pair to the view's frame, or dropped with it; the frames in input order."""
    placed = dict(zip(reg.frames, zip(reg.to_reference, reg.direct, strict=True), strict=True))
    ref_frame = reg.frames[reg.reference]
    dropped = dict(reg.dropped)
    pairs = list(reg.pairs)
    sigma = dict(reg.placement_sigma_px)
    for view in views:
        for pair in view.others:
            if view.frame in placed:
                h = placed[view.frame][0] @ pair.homography
                placed[pair.i] = (h / h[2, 2], False)
                pairs.append(pair)
                if view.frame in sigma:
                    sigma[pair.i] = sigma[view.frame]
            elif view.frame in dropped:
                dropped[pair.i] = f"one view with frame {view.frame}: {dropped[view.frame]}"
    if not any(view.others for view in views):
        return reg
    frames = sorted(placed)
    return replace(
        reg,
        reference=frames.index(ref_frame),
        to_reference=[placed[f][0] for f in frames],
        pairs=pairs,
        direct=[placed[f][1] for f in frames],
        frames=frames,
        dropped=dropped,
        placement_sigma_px=sigma,
    )
