"""Where each mosaic pixel came from, and how far to trust it.

**Provenance** (``provenance.png``, ``provenance_codes.png``, ``mosaic.json``'s
``provenance``): one class per canvas pixel, its code the :class:`Provenance` value —

=====  ======================  ===========================================================
code   name                    the pixel is …
=====  ======================  ===========================================================
0      ``outside``             seen by no frame (black in ``mosaic.png``)
1      ``median``              the temporal median: seen by its frames, not an outlier
2      ``timeline``            recovered from its own timeline (stage 1: one frame's sample
                               that was likely background)
3      ``cpt``                 synthesised by CPT exemplar inpainting (stage 2): copied from
                               elsewhere on the wall — invented
4      ``kept_median``         flagged and rebuilt (by either stage), the rebuild refused:
                               its region had too little support in the frames
                               (:mod:`.regions`: parallax, not an occluder) — the median
5      ``background_median``   flagged, left for stage 2, but its median's colour looks like
                               background (``keep_background_median``): the median
6      ``unfilled``            flagged, left for stage 2, which reached its step budget
                               (``max_inpaint_steps``): the median
7      ``lattice``             rebuilt by stage 2 from the facade's lattice
                               (:mod:`.lattice`, ``[mosaic] lattice``): the median of the
                               same lattice position in the repeats that were seen, or a
                               patch copied from one repeat (CPT restricted to the lattice's
                               offsets) — the wall's own repeats, not this pixel's frames
=====  ======================  ===========================================================

The codes are stable: a new class gets the next code.

**Confidence** (``confidence.png``, 0–255 for 0–1): for a pixel that shows the median
(``median``, ``kept_median``, ``background_median``, ``unfilled``)

    c = min(n, N_FULL) / N_FULL · 1 / (1 + (MAD / 2τ)²)

with n its timeline length, MAD its summed MAD and τ the outlier rule's threshold there
(``mad_noise_factor`` × the sequence's noise level, its median summed MAD, plus
``mad_gradient_px`` × the median's gradient): five frames that agree to within the noise are
nearly full confidence; at the threshold 0.8 × the support, at twice it 0.5, and the flagged
pixels that kept their median (MAD 3–13 × the noise on the real sequences) mostly below
0.3. A ``timeline`` pixel gets
TIMELINE_WEIGHT × the background likelihood of the sample it was copied from (one frame's
word, not a consensus). A ``lattice`` pixel gets LATTICE_WEIGHT × the confidence it was
copied with: min(r, N_FULL) / N_FULL · 1 / (1 + (s / 2τ)²) for r repeats whose values spread
by s (their summed median absolute deviation from the copy) where τ is the noise rule's flat
threshold (``mad_noise_factor`` × the noise level) — three repeats agreeing within the noise
give 0.6 × LATTICE_WEIGHT — and 1 / N_FULL of the patch's for one repeat's patch (CPT on the
lattice's offsets). Nothing saw the pixel itself; the wall's repeats predict it. ``cpt`` and
``outside`` pixels are 0: nothing saw them.
"""

from __future__ import annotations

from enum import IntEnum

import cv2
import numpy as np
import numpy.typing as npt

N_FULL = 5
"""Frames that, agreeing, make a median pixel fully trusted."""
TIMELINE_WEIGHT = 0.5
"""A pixel recovered from one frame's sample: at most half the trust of a consensus."""
LATTICE_WEIGHT = 0.25
"""A pixel predicted by the wall's repeats: at most a quarter of the trust of a consensus
(the repeat is another window, not this one: a blind down, a broken pane differ)."""


class Provenance(IntEnum):
    """The provenance class of a mosaic pixel (the codes of ``provenance_codes.png``)."""

    OUTSIDE = 0
    MEDIAN = 1
    TIMELINE = 2
    CPT = 3
    KEPT_MEDIAN = 4
    BACKGROUND_MEDIAN = 5
    UNFILLED = 6
    LATTICE = 7


COLOURS_BGR: dict[Provenance, tuple[int, int, int]] = {
    Provenance.OUTSIDE: (0, 0, 0),
    Provenance.MEDIAN: (150, 150, 150),
    Provenance.TIMELINE: (60, 180, 60),
    Provenance.CPT: (40, 40, 230),
    Provenance.KEPT_MEDIAN: (230, 160, 40),
    Provenance.BACKGROUND_MEDIAN: (200, 200, 120),
    Provenance.UNFILLED: (0, 200, 255),
    Provenance.LATTICE: (200, 60, 200),
}
"""``provenance.png``'s colours: invented pixels red, predicted by the lattice magenta,
recovered green, medians grey/blue."""

SYNTHESISED = (int(Provenance.CPT), int(Provenance.LATTICE))
"""The classes of pixels no frame saw: copied from elsewhere on the wall (stage 2)."""

SHOWS_MEDIAN = (
    Provenance.MEDIAN,
    Provenance.KEPT_MEDIAN,
    Provenance.BACKGROUND_MEDIAN,
    Provenance.UNFILLED,
)


def class_counts(how: npt.NDArray[np.uint8]) -> dict[str, dict[str, float]]:
    """Per class name: its pixel count and its share of the canvas and of the seen canvas."""
    counts = np.bincount(how.ravel(), minlength=len(Provenance))
    total = max(int(how.size), 1)
    seen = max(total - int(counts[Provenance.OUTSIDE]), 1)
    return {
        p.name.lower(): {
            "code": int(p),
            "px": int(counts[p]),
            "fraction": round(int(counts[p]) / total, 6),
            "fraction_of_seen": 0.0 if p == Provenance.OUTSIDE else round(int(counts[p]) / seen, 6),
        }
        for p in Provenance
    }


def confidence_map(
    how: npt.NDArray[np.uint8],
    count: npt.NDArray[np.int32],
    mad: npt.NDArray[np.float32],
    threshold: npt.NDArray[np.float32] | float,
    fill_confidence: npt.NDArray[np.float32],
) -> npt.NDArray[np.float32]:
    """Per-pixel confidence in [0, 1] (see the module docstring). ``fill_confidence``: what
    each filled pixel was copied with — the background likelihood of a stage-1 pixel's sample
    (read where ``how`` is ``TIMELINE``), a lattice pixel's repeat confidence (where it is
    ``LATTICE``); ``threshold``: τ, per pixel or one value, grey levels summed over
    channels."""
    tau = np.maximum(np.asarray(threshold, np.float32), 1e-6)
    support = np.minimum(count, N_FULL).astype(np.float32) / N_FULL
    agree = 1.0 / (1.0 + np.square(mad.astype(np.float32) / (2.0 * tau)))
    out = np.zeros(how.shape, np.float32)
    median_like = np.isin(how, [int(p) for p in SHOWS_MEDIAN])
    out[median_like] = (support * agree)[median_like]
    timeline = how == Provenance.TIMELINE
    out[timeline] = TIMELINE_WEIGHT * np.clip(fill_confidence[timeline], 0.0, 1.0)
    lattice = how == Provenance.LATTICE
    out[lattice] = LATTICE_WEIGHT * np.clip(fill_confidence[lattice], 0.0, 1.0)
    return out


LEGEND_PX = 18
"""Height of each legend line under ``provenance.png``'s canvas."""


def provenance_picture(how: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """The classes colour-coded (:data:`COLOURS_BGR`) with a legend below the canvas: each
    class's colour, name and share of the seen canvas."""
    lut = np.zeros((256, 3), np.uint8)
    for p, colour in COLOURS_BGR.items():
        lut[p] = colour
    picture = lut[how]
    width = how.shape[1]
    counts = class_counts(how)
    per_row = max(1, width // 190)
    rows = -(-len(Provenance) // per_row)
    legend = np.full((rows * LEGEND_PX + 4, width, 3), 255, np.uint8)
    for k, p in enumerate(Provenance):
        r, c = divmod(k, per_row)
        x, y = 4 + c * 190, 2 + r * LEGEND_PX
        cv2.rectangle(legend, (x, y + 3), (x + 12, y + 15), COLOURS_BGR[p], -1)
        cv2.rectangle(legend, (x, y + 3), (x + 12, y + 15), (0, 0, 0), 1)
        share = counts[p.name.lower()]["fraction_of_seen"]
        label = f"{int(p)} {p.name.lower()}" + (
            "" if p == Provenance.OUTSIDE else f" {100 * share:.1f}%"
        )
        cv2.putText(
            legend,
            label,
            (x + 16, y + 14),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.38,
            (0, 0, 0),
            1,
            cv2.LINE_AA,
        )
    return np.vstack([picture, legend])
