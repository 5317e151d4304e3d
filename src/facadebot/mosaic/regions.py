"""Never worse than the median where the median is right: which rebuilt regions to keep.

Stage 2 (CPT) invents texture, and stage 1 copies one frame's sample. Where the scene is not
one plane — a set-back roof, a pole in front of the scene, rain on the glass — the MAD flags
pixels that are *parallax*, not an occluder, and the rebuild replaces a median that was right.
Each rebuilt region (a connected component, 8-neighbours, of the pixels one stage filled) is
therefore tested against what the frames saw, and returned to the median (provenance
``kept_median``) when its evidence is below ``min_evidence``:

- **a region CPT (or the lattice) synthesised** must lie *inside an occluder*. Its evidence is the share of its
  flagged ring (the MAD outliers within ``ring_px`` of it, outside it: the unflagged pixels
  agree with their median and say nothing) where two frames *saw past* the median: two
  likely-background samples (p_back ≥ ``tau_back``) whose 5 × 5 patches differ from the
  median's by more than DISOCCLUSION_NOISE × the sequence's noise level (its median summed
  MAD) and agree with each other within it. An occluder is on another plane and moves over
  the wall; around the part no frame saw clearly, several frames show the *same* wall where
  the median shows the occluder (the far tree: 0.51–0.83 of its ring on the CMP sequences,
  0.60–0.71 on the procedural ones). Parallax and mis-modelled structure have no such ring:
  every frame sees the same thing there (a pole, a roof's edge) a few pixels apart, and what
  differs from the median is one frame's refraction, or frames sweeping over a textured
  surface that differ from each other as much as from their median (du2018's pole: 0.00;
  xue2015_00003's set-back roof: at most 0.30; a recessed bay 3 m behind a rendered wall:
  at most 0.38).
- **a region stage 1 recovered** must be *seen as background by a second frame*: its
  evidence is the share of its pixels whose recovered 5 × 5 patch two likely-background
  samples agree with (within DISOCCLUSION_NOISE × the noise) — the sample it was copied from
  and one more. The far tree's recovered ring: 0.83–0.91; the roof recovered from single
  raindrop-distorted frames in xue2015_00003: 0.26.

**One standpoint does not outvote two.** The frames of one burst, or of a pan about one
centre, see an occluder over the same part of the wall and agree with each other there
whatever they show: their agreement says no more than one frame's where other standpoints
disagree. So where the frames say where they were seen from (a robot's captures:
:meth:`.background.BackgroundModel.apart`, viewpoints at least the parallax baseline apart)
and two likely-background samples from two standpoints agree with the *median* there, either
test needs its two samples from two standpoints too. On the simulated mission's wall 7 a sign
in front of one guard's burst, as tan as the plaster, filled 10 k px of the wall's top
windows from that burst alone — "corroborated" by its three frames — where frames from two
other guards had given the median the windows (refused now: exposure-matched 27.46 → 27.82
dB, the median 27.91). Where no two standpoints hold the median (an occluder its samples
show as unlikely background; every other view hidden), one standpoint's frames are enough: on
wall 0 a burst is the one view that saw past the trees (majority-occluded 16.2 dB against
the median's 11.8 — requiring two standpoints everywhere lost it all). Frames with no
viewpoint (a video) are each their own standpoint.

``min_evidence`` (``[mosaic] rebuild_min_evidence``, 0.40; 0.45 until NE49's wall 3 — a
lattice region over its tree at 0.44, refused, cost its majority-occluded region 4.2 dB,
14.65 against 18.87 — with every bench row the same at both) was set between those figures
with the real sequences in view, so the real-sequence PSNR it gives is not an independent
test of it (unlike the outlier settings, chosen without them). Its cost: small stage-2
regions at the edge of a real occluder whose ring happens to hold few disocclusions are
refused too (on the procedural seed-3 sequence with a bay, 13 % of the far tree's
majority-occluded region keeps its median: 14.9 dB there against 15.5 without the check,
11.1 for the median).

**Lattice regions** (stage 2 with ``[mosaic] lattice``: copied from the facade's repeats, or
CPT on its offsets) are synthesised like CPT's — no frame saw them either — and are tested as
CPT regions are, together with any CPT pixels they touch (one region, ``kind`` ``lattice``,
``cpt`` or ``lattice+cpt``): the lattice says what the wall *would* show there, not that an
occluder hid it. That the repeats agree is no evidence against parallax — a recessed bay
filled from the wall's windows would agree with the windows — so lattice agreement does not
count towards the evidence; only the ring's disocclusions do, as for CPT.

**An occluder in front of the wall in every view** (:mod:`.parallax`, with the capture
geometry): no frame saw past it, so its ring holds few disocclusions, but its parallax between
viewpoints — against the cameras' motion, as a thing a metre or more in front of the wall
moves — says it is an occluder, not the wall: a synthesised region's evidence is the larger of
its ring's and its share of such pixels. Behind the wall (a set-back roof) moves with the
cameras and is not one of them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .canvas import Robust
from .inpaint import TimelinePatches
from .provenance import SYNTHESISED, Provenance

FloatArray = npt.NDArray[np.float32]

DISOCCLUSION_NOISE = 3.0
"""A sample differs from the median when their summed difference exceeds this × the noise."""
TILE_PX = 128
"""The evidence tests' tile side (a 200-frame timeline of one tile: about 40 MB)."""
PATCH_PX = 5
"""Samples are compared over PATCH_PX × PATCH_PX patches (single pixels agree by chance)."""
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]


@runtime_checkable
class Standpoints(Protocol):
    """Timelines that also say which samples were seen from the same place
    (:class:`.background.BackgroundModel`)."""

    def __call__(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[FloatArray, BoolArray, FloatArray]:
        """A :data:`.inpaint.TimelinePatches` call."""

    def timelines(
        self, y0: int, y1: int, x0: int, x1: int
    ) -> tuple[FloatArray, BoolArray, FloatArray, IntArray]:
        """As a :data:`.inpaint.TimelinePatches` call, and each sample's frame number."""

    def apart(self, frames: IntArray) -> BoolArray:
        """Per pair of the frames: seen from places far enough apart to be two witnesses."""


@dataclass(frozen=True)
class RegionVerdict:
    """One rebuilt region: what rebuilt it (``cpt``, ``lattice``, ``lattice+cpt`` or
    ``timeline``), its pixel count,
    bounding box (y0, y1, x0, x1), evidence and whether the rebuild was kept."""

    kind: str
    px: int
    box: tuple[int, int, int, int]
    evidence: float
    rebuilt: bool
    in_front: float = 0.0
    """The share of its pixels an occluder in front of the wall hides in every view
    (:mod:`.parallax`); for a synthesised region, its evidence when larger than the ring's."""

    def to_dict(self) -> dict[str, object]:
        return {
            "kind": self.kind,
            "px": self.px,
            "box_yyxx": list(self.box),
            "evidence": round(self.evidence, 4),
            "in_front": round(self.in_front, 4),
            "rebuilt": self.rebuilt,
        }


def _patch_difference(a: FloatArray, b: FloatArray) -> FloatArray:
    """The PATCH_PX × PATCH_PX mean of |a − b| summed over channels (the last axis)."""
    return np.asarray(cv2.blur(np.abs(a - b).sum(axis=-1), (PATCH_PX, PATCH_PX)), np.float32)


@dataclass(frozen=True)
class Evidence:
    """What the frames say about a canvas window: the timelines, the sequence's noise level
    (grey levels, summed over channels) and the background likelihood a sample needs.

    Both tests run tile by tile (TILE_PX a side, each grown by the patch's half-width so that
    a patch never sees a tile's edge): a region on a long wall seen by hundreds of frames
    never warps them all into its whole bounding box at once."""

    timeline: TimelinePatches | Standpoints
    noise: float
    tau_back: float

    def samples(
        self, box: tuple[int, int, int, int]
    ) -> tuple[FloatArray, BoolArray, FloatArray, BoolArray]:
        """The timelines of ``box`` (y0, y1, x0, x1) and, per pair of samples, whether they
        are two witnesses (seen from two standpoints; every two samples, when the timeline
        does not say where its frames were seen from)."""
        y0, y1, x0, x1 = box
        if isinstance(self.timeline, Standpoints):
            samples, valid, p_back, frames = self.timeline.timelines(y0, y1, x0, x1)
            return samples, valid, p_back, self.timeline.apart(frames)
        samples, valid, p_back = self.timeline(y0, y1, x0, x1)
        return samples, valid, p_back, ~np.eye(len(samples), dtype=bool)

    def seen_past(
        self, median: FloatArray, where: npt.NDArray[np.bool_], box: tuple[int, int, int, int]
    ) -> npt.NDArray[np.bool_]:
        """Inside ``box`` (y0, y1, x0, x1): the pixels of ``where`` at which two frames saw
        past the median — two likely-background samples (p_back ≥ ``tau_back``) whose patches
        differ from the median's by more than DISOCCLUSION_NOISE × the noise and agree with
        each other within it: the same background behind the median's content, not a
        parallax sweep over a textured surface (whose samples differ from each other as much
        as from their median). Two from one standpoint do not outvote a median that two
        standpoints hold (module docstring)."""
        return self._tiled(lambda grown: self._seen_past(median, grown), where, box)

    def corroborated(
        self,
        image: FloatArray,
        median: FloatArray,
        where: npt.NDArray[np.bool_],
        box: tuple[int, int, int, int],
    ) -> npt.NDArray[np.bool_]:
        """Inside ``box``: the pixels of ``where`` whose patch in ``image`` two
        likely-background samples agree with (within DISOCCLUSION_NOISE × the noise) — for a
        stage-1 pixel, the sample it was copied from and one more; from two standpoints where
        two standpoints hold the median (module docstring)."""
        return self._tiled(lambda grown: self._corroborated(image, median, grown), where, box)

    def _tiled(
        self,
        test: Callable[[tuple[int, int, int, int]], npt.NDArray[np.bool_]],
        where: npt.NDArray[np.bool_],
        box: tuple[int, int, int, int],
    ) -> npt.NDArray[np.bool_]:
        y0, y1, x0, x1 = box
        rows, cols = where.shape
        m = PATCH_PX // 2
        out = np.zeros((y1 - y0, x1 - x0), bool)
        for ty in range(y0, y1, TILE_PX):
            for tx in range(x0, x1, TILE_PX):
                iy1, ix1 = min(ty + TILE_PX, y1), min(tx + TILE_PX, x1)
                if not where[ty:iy1, tx:ix1].any():
                    continue
                oy0, ox0 = max(0, ty - m), max(0, tx - m)
                hits = test((oy0, min(rows, iy1 + m), ox0, min(cols, ix1 + m)))
                inner = hits[ty - oy0 : iy1 - oy0, tx - ox0 : ix1 - ox0]
                out[ty - y0 : iy1 - y0, tx - x0 : ix1 - x0] = inner & where[ty:iy1, tx:ix1]
        return out

    def _differences(self, samples: FloatArray, value: FloatArray) -> FloatArray:
        """(n, rows, cols): each sample's patch difference from ``value``'s."""
        value = value if value.ndim == 3 else value[..., None]
        return np.stack([_patch_difference(sample, value) for sample in samples])

    def _seen_past(
        self, median: FloatArray, box: tuple[int, int, int, int]
    ) -> npt.NDArray[np.bool_]:
        y0, y1, x0, x1 = box
        samples, valid, p_back, apart = self.samples(box)
        if len(samples) == 0:
            return np.zeros((y1 - y0, x1 - x0), bool)
        limit = DISOCCLUSION_NOISE * self.noise
        likely = valid & (p_back >= self.tau_back)
        from_median = self._differences(samples, median[y0:y1, x0:x1])
        past = likely & (from_median > limit)
        pairs = np.zeros((y1 - y0, x1 - x0), bool)  # any two frames saw past it, agreeing
        places = np.zeros_like(pairs)  # two frames from two standpoints did
        for i in range(len(samples)):
            if not past[i].any():
                continue
            for j in range(i + 1, len(samples)):
                done = places if apart[i, j] else pairs
                both = past[i] & past[j] & ~done
                if both.any():
                    agree = both & (_patch_difference(samples[i], samples[j]) <= limit)
                    pairs |= agree
                    if apart[i, j]:
                        places |= agree
        return _unless_held(places, pairs, lambda: likely & (from_median <= limit), apart)

    def _corroborated(
        self, image: FloatArray, median: FloatArray, box: tuple[int, int, int, int]
    ) -> npt.NDArray[np.bool_]:
        y0, y1, x0, x1 = box
        samples, valid, p_back, apart = self.samples(box)
        if len(samples) == 0:
            return np.zeros((y1 - y0, x1 - x0), bool)
        limit = DISOCCLUSION_NOISE * self.noise
        likely = valid & (p_back >= self.tau_back)
        witness = likely & (self._differences(samples, image[y0:y1, x0:x1]) <= limit)
        return _unless_held(
            _two_standpoints(witness, apart),
            witness.sum(axis=0) >= 2,
            lambda: likely & (self._differences(samples, median[y0:y1, x0:x1]) <= limit),
            apart,
        )


def _two_standpoints(witness: npt.NDArray[np.bool_], apart: BoolArray) -> npt.NDArray[np.bool_]:
    """Per pixel: whether two of the witnesses (n, rows, cols) were seen from two standpoints
    (``apart``, n × n)."""
    n = len(witness)
    flat = witness.reshape(n, -1)
    # A witness with another apart from it: (apart @ witness)[t] counts those for t.
    other = apart.astype(np.float32) @ flat.astype(np.float32) > 0
    return np.asarray((flat & other).any(axis=0).reshape(witness.shape[1:]))


def _unless_held(
    places: npt.NDArray[np.bool_],
    frames: npt.NDArray[np.bool_],
    median_witnesses: Callable[[], npt.NDArray[np.bool_]],
    apart: BoolArray,
) -> npt.NDArray[np.bool_]:
    """The pixels two standpoints vouch for (``places``), and those only two frames of one
    standpoint do (``frames`` ⊇ ``places``) where no two standpoints hold the median — its
    witnesses (n, rows, cols), asked for only where the answer decides a pixel: never for
    frames without viewpoints, each its own standpoint."""
    undecided = frames & ~places
    if not undecided.any():
        return places
    return places | (undecided & ~_two_standpoints(median_witnesses(), apart))


def noise_level(robust: Robust) -> float:
    """The sequence's noise level :class:`Evidence` measures against: the median summed MAD
    over the seen canvas (grey levels)."""
    return _noise(robust.mad, robust.count > 0)


def _noise(mad: npt.NDArray[np.float32], seen: npt.NDArray[np.bool_]) -> float:
    return float(np.median(mad[seen])) if seen.any() else 0.0


def keep_plausible_rebuilds(
    image: npt.NDArray[np.float32],
    how: npt.NDArray[np.uint8],
    median: npt.NDArray[np.float32],
    count: npt.NDArray[np.int32],
    mad: npt.NDArray[np.float32],
    timeline: TimelinePatches | Standpoints,
    *,
    tau_back: float,
    min_evidence: float,
    ring_px: int,
    in_front: npt.NDArray[np.bool_] | None = None,
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.uint8], list[RegionVerdict]]:
    """The image and provenance with every rebuilt region that fails its test (module
    docstring) returned to the median and marked ``KEPT_MEDIAN``; and one verdict per region.
    ``in_front``: the pixels an occluder in front of the wall hides in every view
    (:func:`.parallax.occluded_in_every_view`) — a synthesised region's share of them is
    evidence too. The inputs are not modified."""
    if not 0.0 <= min_evidence <= 1.0:
        raise InputError(f"the rebuild evidence threshold must be in [0, 1] (got {min_evidence})")
    if ring_px < 1:
        raise InputError(f"the rebuild ring must be at least 1 px wide (got {ring_px})")
    if image.shape[:2] != how.shape or median.shape[:2] != how.shape:
        raise InputError(
            f"image {image.shape[:2]}, provenance {how.shape} and median {median.shape[:2]} "
            "differ in size"
        )
    out, out_how = image.copy(), how.copy()
    seen = count > 0
    evidence_of = Evidence(timeline, _noise(mad, seen), tau_back)
    flagged = seen & (how != Provenance.MEDIAN)  # the outliers, whatever became of them
    rows, cols = how.shape
    kernel = np.ones((2 * ring_px + 1, 2 * ring_px + 1), np.uint8)
    verdicts = []
    for kind in (Provenance.CPT, Provenance.TIMELINE):
        # Synthesised: by CPT or from the lattice's repeats — one region wherever they touch.
        synthesised = kind == Provenance.CPT
        rebuilt_px = np.isin(how, SYNTHESISED) if synthesised else how == kind
        if not rebuilt_px.any():
            continue
        n, labels, stats, _ = cv2.connectedComponentsWithStats(
            rebuilt_px.astype(np.uint8), connectivity=8
        )
        for k in range(1, n):
            x, y, w, h, area = (int(v) for v in stats[k])
            box = (
                max(0, y - ring_px),
                min(rows, y + h + ring_px),
                max(0, x - ring_px),
                min(cols, x + w + ring_px),
            )
            by0, by1, bx0, bx1 = box
            region = labels[by0:by1, bx0:bx1] == k
            where = np.zeros(how.shape, bool)
            if synthesised:  # is it inside something seen moving off?
                grown = cv2.dilate(region.astype(np.uint8), kernel) > 0
                where[by0:by1, bx0:bx1] = grown & ~region & flagged[by0:by1, bx0:bx1]
                hits = evidence_of.seen_past(median, where, box)
            else:  # recovered: did a second frame see the same background?
                where[by0:by1, bx0:bx1] = region
                hits = evidence_of.corroborated(image, median, where, box)
            total = int(where.sum())
            evidence = float(hits.sum() / total) if total else 0.0
            front = (
                float(in_front[by0:by1, bx0:bx1][region].mean()) if in_front is not None else 0.0
            )
            if synthesised:  # no frame saw behind it: the occluder's own parallax says so
                evidence = max(evidence, front)
            keep = evidence >= min_evidence
            if not keep:
                view = out[by0:by1, bx0:bx1]
                view[region] = median[by0:by1, bx0:bx1][region]
                out_how[by0:by1, bx0:bx1][region] = Provenance.KEPT_MEDIAN
            name = kind.name.lower()
            if synthesised:
                from_lattice = how[by0:by1, bx0:bx1][region] == Provenance.LATTICE
                name = (
                    "lattice"
                    if from_lattice.all()
                    else ("lattice+cpt" if from_lattice.any() else "cpt")
                )
            verdicts.append(RegionVerdict(name, area, (y, y + h, x, x + w), evidence, keep, front))
    return out, out_how, verdicts
