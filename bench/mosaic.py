"""Benchmark: mosaicing and occlusion removal against ground truth, and on real sequences.

- CMP facade photos rendered into 17-frame 360×240 sequences (facadebot.sim.sequence: a near
  tree, a far tree covering the same wall in most frames, a sign): PSNR and SSIM against the
  clean reference view, over the wall and inside the majority-occluded region, for the median
  mosaic, cv2.inpaint (Telea) on the outlier mask, plain CPT on it, and timeline inpainting;
  outlier-mask IoU against the true majority-occluded mask; time per stage; a figure of each
  (out/bench/mosaic/TEXTURE_comparison.png: input, the four methods, the truth);
- Oxford wall (real photos with ground-truth homographies): corner and grid error of 1→2..1→4,
  and how well our H and the ground truth each fit the images (feature residual, and the shift
  left in 31×31 windows after warping: an image-content check independent of the features);
- the real obstruction sequences: the whole pipeline, outputs kept in out/bench/mosaic/ (with
  comparison.png: input, median, ours, Liu et al. 2020, our outlier mask outlined), and
  one of them at its full 1920×1080 (how the stages scale);
- the CPT stage against a straightforward NumPy Criminisi on the same input.

The settings the pipeline ships with (``mad_noise_factor``, ``mad_gradient_px``,
``keep_background_p_app``) are chosen by ``python bench/mosaic.py --choose`` on other CMP
textures (b0006 and b0029, three seeds each: :data:`CHOSEN_ON`) than those reported here
(b0005, b0024, b0033: :data:`REPORTED`); the real sequences take no part in the choice.

- the rebuild check on and off on every sequence with a reference (the real obstruction
  sequences, the CMP sequences, the procedural facade with a recessed bay).

- registration, chained against joint (all overlapping pairs, loop checks, one robust fit), on
  every rendered sequence with true homographies — the procedural facade, the CMP sequences,
  window grids moving 0.9 of their period per frame — and the whole pipeline's time with each.

- occluders in front of the wall in every view: dense flow alone against flow and the plane
  sweep, on a procedural facade with the simulator's tree 2 m in front, views 1–4 m apart.

- stage 2 on the facade's lattice against the paper's CPT stage (``[mosaic] lattice`` on and
  off) in the majority-occluded region of the CMP sequences, the procedural facade and a
  window grid: PSNR and SSIM, the lattice found, and a crop figure per case.

Run: ``make bench`` (or ``python bench/mosaic.py``; ``--quick``: the CMP sequences, the
lattice comparison and the rebuild check only; ``--registration``: the registration sections only); real images need
FACADEBOT_DATA.
"""

from __future__ import annotations

import itertools
import os
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.reference

from tests.oblique_wall import error_px, rendered_wall
from tests.parallax_scene import tree_in_front
from tests.reference import naive_criminisi

from benchutil import markdown_table
from facadebot.config import MosaicSection
from facadebot.mosaic.canvas import median_mad
from facadebot.mosaic.inpaint import cpt_inpaint, timeline_inpaint
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.provenance import Provenance
from facadebot.mosaic.quality import psnr, ssim
from facadebot.mosaic.registration import (
    RegistrationError,
    corner_error,
    gray,
    grid_error,
    local_misalignment,
    match_pair,
    prior_offset_px,
    register,
    sift_matches,
)
from facadebot.sim.sequence import (
    SequenceSpec,
    bursts,
    majority_occluded,
    render_sequence,
    window_grid_sequence,
)

OUT = Path(__file__).resolve().parents[1] / "out" / "bench" / "mosaic"


def _comparison_figure(
    path: Path, panels: list[tuple[str, np.ndarray]], outline: np.ndarray
) -> None:
    """The panels side by side, two rows, each titled, with ``outline`` (the true
    majority-occluded region, or our outlier mask) outlined in red."""
    contours, _ = cv2.findContours(
        outline.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE
    )
    tiles = []
    for title, img in panels:
        tile = np.clip(img, 0, 255).astype(np.uint8).copy()
        if tile.shape[:2] == outline.shape:
            cv2.drawContours(tile, contours, -1, (0, 0, 255), 1)
        bar = np.full((22, tile.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, title, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([bar, tile]))
    per_row = (len(tiles) + 1) // 2
    blank = np.full_like(tiles[0], 255)
    tiles += [blank] * (2 * per_row - len(tiles))
    imwrite(path, np.vstack([np.hstack(tiles[:per_row]), np.hstack(tiles[per_row:])]))


def imwrite(path: Path, image: np.ndarray) -> None:
    """``cv2.imwrite``, which says only False when it fails: fail loudly instead."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"{path}: cannot write the image")


REPORTED = (("cmp_b0005", 1), ("cmp_b0024", 2), ("cmp_b0033", 3))
"""The CMP sequences the bench reports on. None of their textures is among those the
settings were chosen on (:data:`CHOSEN_ON`), so the figures are not fitted to them."""
CHOSEN_ON = tuple((name, seed) for name in ("cmp_b0006", "cmp_b0029") for seed in (11, 12, 13))
"""The CMP sequences ``python bench/mosaic.py --choose`` chooses the outlier rule's settings
(``mad_noise_factor``, ``mad_gradient_px``) and ``keep_background_p_app`` on."""


def reference_view(result: Any, image: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """The part of a canvas-sized ``image`` that the reference frame covers."""
    ox, oy = (round(v) for v in result.canvas.offset[:2, 2])
    return np.asarray(image[oy : oy + shape[0], ox : ox + shape[1]], dtype=np.float32)


def cmp_sequence(name: str, seed: int, data: Path, config: MosaicSection) -> dict[str, Any]:
    """One rendered CMP sequence through the pipeline: PSNR of the median and of the mosaic
    over the wall and in the majority-occluded region, and the same wall rendered without
    occluders (how much of it the outlier rule flags)."""
    texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
    seq = render_sequence(SequenceSpec(seed=seed), texture)
    result = build_mosaic(seq.frames, config)
    clean = seq.clean_reference.astype(np.float32)
    majority = majority_occluded(seq)
    wall = np.ones_like(majority)
    median = reference_view(result, result.robust.median, clean.shape)
    final = reference_view(result, result.image, clean.shape)
    clean_seq = render_sequence(SequenceSpec(seed=seed, occluders=False), texture)
    clean_res = build_mosaic(clean_seq.frames, config)
    return {
        "seq": seq,
        "result": result,
        "majority": majority,
        "median_wall_db": psnr(median, clean, wall),
        "final_wall_db": psnr(final, clean, wall),
        "median_majority_db": psnr(median, clean, majority),
        "final_majority_db": psnr(final, clean, majority),
        "clean_flagged": clean_res.outlier_fraction,
        "clean_median_db": psnr(
            reference_view(clean_res, clean_res.robust.median, clean.shape), clean, wall
        ),
        "clean_final_db": psnr(
            reference_view(clean_res, clean_res.image, clean.shape), clean, wall
        ),
    }


def cmp_rows(data: Path) -> list[list[str]]:
    rows = []
    for name, seed in REPORTED:
        run = cmp_sequence(name, seed, data, MosaicSection())
        rows += _cmp_method_rows(name, run)
        rows.append(
            [
                name,
                f"no occluders: {100 * run['clean_flagged']:.2f} % flagged",
                f"median {run['clean_median_db']:.2f}",
                f"final {run['clean_final_db']:.2f}",
                "",
                "",
            ]
        )
        rows.append(_cmp_timing_row(name, run))
    return rows


def _cmp_method_rows(name: str, run: dict[str, Any]) -> list[list[str]]:
    """PSNR and SSIM of the median, Telea and plain CPT on our mask, and our timeline
    inpainting, against the clean view; and the comparison figure."""
    seq, result, majority = run["seq"], run["result"], run["majority"]
    clean = seq.clean_reference.astype(np.float32)
    target, median = result.outliers, result.robust.median
    telea = cv2.inpaint(
        np.clip(median, 0, 255).astype(np.uint8), target.astype(np.uint8), 3, cv2.INPAINT_TELEA
    ).astype(np.float32)
    t0 = time.perf_counter()
    cpt = cpt_inpaint(median, target, source=(result.robust.count > 0) & ~target).image
    run["cpt_s"] = time.perf_counter() - t0
    methods = (
        ("median", median),
        ("Telea on the mask", telea),
        ("plain CPT", cpt),
        ("timeline (stages 1+2)", result.image),
    )
    views = [(m, reference_view(result, img, clean.shape)) for m, img in methods]
    _comparison_figure(
        OUT / f"{name}_comparison.png",
        [
            ("input (reference frame)", seq.frames[result.registration.reference]),
            *views,
            ("truth", clean),
        ],
        majority,
    )
    wall = np.ones_like(majority)
    return [
        [
            name,
            method,
            f"{psnr(v, clean, wall):.2f}",
            f"{ssim(v, clean, wall):.3f}",
            f"{psnr(v, clean, majority):.2f}",
            f"{ssim(v, clean, majority):.3f}",
        ]
        for method, v in views
    ]


def _cmp_timing_row(name: str, run: dict[str, Any]) -> list[str]:
    """Mask IoU against the majority-occluded region, registration error against the true
    homographies, and the time per stage."""
    seq, result, majority = run["seq"], run["result"], run["majority"]
    mask = reference_view(result, result.outliers.astype(np.float32), majority.shape) > 0.5
    iou = float((mask & majority).sum() / max((mask | majority).sum(), 1))
    shape = seq.frames[0].shape
    reg = result.registration
    to_ours = np.linalg.inv(seq.to_reference[reg.frames[reg.reference]])
    errors = [
        grid_error(h, to_ours @ seq.to_reference[k], shape, shape)
        for k, h in zip(reg.frames, reg.to_reference, strict=True)
    ]
    t = result.timings_s
    return [
        name,
        f"IoU {iou:.2f}; {100 * majority.mean():.0f} % majority-occluded; H error "
        f"{np.median(errors):.2f} / {max(errors):.2f} px",
        f"reg {t['registration']:.2f} s",
        f"median {t['median_mad']:.2f} s",
        f"inpaint {t['inpainting']:.2f} s (CPT alone {run['cpt_s']:.2f} s)",
        f"total {t['total']:.2f} s",
    ]


def _lattice_cases(data: Path | None) -> list[tuple[str, Any]]:
    """(name, sequence) of the majority-occluded cases: the reported CMP sequences and the
    rendered procedural facade (seeds 1–3) and window grid (seed 1)."""
    cases = []
    if data is not None:
        for name, seed in REPORTED:
            texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
            cases.append(
                (f"{name} (seed {seed})", render_sequence(SequenceSpec(seed=seed), texture))
            )
    for seed in (1, 2, 3):
        cases.append((f"procedural, seed {seed}", render_sequence(SequenceSpec(seed=seed))))
    cases.append(("window grid, seed 1 (9 frames)", window_grid_sequence(1)[0]))
    return cases


def _crop_figure(path: Path, panels: list[tuple[str, np.ndarray]], region: np.ndarray) -> None:
    """The panels cropped to ``region``'s bounding box (with a 12 px margin), side by side,
    each titled, the region outlined in red."""
    ys, xs = np.nonzero(region)
    m = 12
    y0, y1 = max(0, ys.min() - m), min(region.shape[0], ys.max() + m + 1)
    x0, x1 = max(0, xs.min() - m), min(region.shape[1], xs.max() + m + 1)
    crop = region[y0:y1, x0:x1].astype(np.uint8)
    contours, _ = cv2.findContours(crop, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    tiles = []
    for title, img in panels:
        tile = np.clip(img[y0:y1, x0:x1], 0, 255).astype(np.uint8).copy()
        cv2.drawContours(tile, contours, -1, (0, 0, 255), 1)
        bar = np.full((22, tile.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, title, (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.vstack([bar, tile]))
    gap = np.full((tiles[0].shape[0], 4, 3), 255, np.uint8)
    imwrite(path, np.hstack([t for tile in tiles for t in (tile, gap)][:-1]))


def lattice_rows(data: Path | None) -> list[list[str]]:
    """The majority-occluded region of every case: the median, the paper's stage 2 (plain
    CPT after timeline inpainting: ``lattice = false``) and stage 2 on the lattice (the
    shipped setting), PSNR and SSIM against the clean view; the lattice found; a crop figure
    per case (out/bench/mosaic/lattice_CASE.png: truth, median, CPT, lattice); and the mean
    over the CMP sequences."""
    rows, cmp_scores = [], []
    for name, seq in _lattice_cases(data):
        clean = seq.clean_reference.astype(np.float32)
        majority = majority_occluded(seq)
        paper = build_mosaic(seq.frames, MosaicSection(lattice=False))
        ours = build_mosaic(seq.frames, MosaicSection(lattice=True))
        views = [
            reference_view(paper, paper.robust.median, clean.shape),
            reference_view(paper, paper.image, clean.shape),
            reference_view(ours, ours.image, clean.shape),
        ]
        scores = [(psnr(v, clean, majority), ssim(v, clean, majority)) for v in views]
        if name.startswith("cmp"):
            cmp_scores.append(scores)
        slug = name.split(" (")[0].replace(", ", "_").replace(" ", "_")
        _crop_figure(
            OUT / f"lattice_{slug}.png",
            [
                ("truth", clean),
                ("median", views[0]),
                ("paper: CPT", views[1]),
                ("lattice", views[2]),
            ],
            majority,
        )
        lat = ours.lattice
        found = "—" if lat is None else _periods(lat)
        lattice_px = int((ours.provenance == Provenance.LATTICE).sum())
        rows.append(
            [
                name,
                *(f"{db:.2f} / {ss:.3f}" for db, ss in scores),
                f"{scores[2][0] - scores[1][0]:+.2f}",
                found,
                f"{lattice_px} / {ours.inpaint.lattice_steps}",
                f"{paper.timings_s['inpainting']:.2f} / "
                f"{ours.timings_s['lattice'] + ours.timings_s['inpainting']:.2f}",
            ]
        )
    if cmp_scores:
        mean = np.mean(np.array(cmp_scores), axis=0)
        rows.append(
            [
                "CMP mean",
                *(f"{db:.2f} / {ss:.3f}" for db, ss in mean),
                f"{mean[2][0] - mean[1][0]:+.2f}",
                "",
                "",
                "",
            ]
        )
    return rows


def _periods(lat: Any) -> str:
    """A lattice's periods and scores as the table shows them."""
    parts = []
    for axis, found in (("x", lat.x), ("y", lat.y)):
        period = "none" if found.period_px is None else f"{found.period_px:.1f} px"
        parts.append(f"{axis} {period} ({found.score:.2f})")
    return ", ".join(parts)


def oxford_rows(data: Path) -> list[list[str]]:
    folder = data / "images" / "oxford_wall"
    first = cv2.imread(str(folder / "img1.png"))
    rows = []
    for n in (2, 3, 4):
        img = cv2.imread(str(folder / f"img{n}.png"))
        truth = np.loadtxt(folder / f"H1to{n}p")
        t0 = time.perf_counter()
        pair = match_pair(first, img)
        dt = time.perf_counter() - t0
        # How well each homography explains the matched features (those within 3 px of the
        # ground truth): where ours fits them better than the ground truth does, the corner
        # error measures the ground truth as much as us.
        src, dst = sift_matches(gray(first), gray(img))

        def residual(h: np.ndarray, src: np.ndarray = src, dst: np.ndarray = dst) -> np.ndarray:
            proj = cv2.perspectiveTransform(src.reshape(-1, 1, 2), h).reshape(-1, 2)
            return np.hypot(*(proj - dst).T)

        r_truth = residual(truth)
        ours_left = local_misalignment(first, img, pair.homography)[0]
        truth_left = local_misalignment(first, img, truth)[0]
        near = r_truth < 3.0
        rows.append(
            [
                f"1→{n}",
                pair.method,
                str(pair.inliers),
                f"{corner_error(pair.homography, truth, first.shape):.2f}",
                f"{grid_error(pair.homography, truth, first.shape, img.shape):.2f}",
                f"{np.median(residual(pair.homography)[near]):.2f} / {np.median(r_truth[near]):.2f}",
                f"{ours_left:.2f} / {truth_left:.2f}",
                f"{dt:.2f}",
            ]
        )
    return rows


def _video_frames(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames.append(frame)
    capture.release()
    return frames


def obstruction_frames(folder: Path) -> list[np.ndarray]:
    """A real obstruction sequence's frames, halved (the 1920×1080 video, decoded, quartered)."""
    frames = [cv2.imread(str(p)) for p in sorted(folder.glob("frame_*.png"))]
    if not frames:  # only the video: decode it (1920×1080, a quarter of it is plenty)
        frames = _video_frames(folder / "input.mp4")
    factor = 2 if frames[0].shape[1] <= 960 and frames[0].shape[0] <= 960 else 4
    return [
        cv2.resize(f, (f.shape[1] // factor, f.shape[0] // factor), interpolation=cv2.INTER_AREA)
        for f in frames
    ]


def liu_reference(folder: Path, shape: tuple[int, ...]) -> np.ndarray:
    """Liu et al. 2020's background of the middle frame, at the frames' size."""
    return cv2.resize(
        cv2.imread(str(folder / "ref_background_liu2020.png")),
        (shape[1], shape[0]),
        interpolation=cv2.INTER_AREA,
    ).astype(np.float32)


def rebuild_check_rows(data: Path) -> list[list[str]]:
    """The rebuild check (``rebuild_check``) on and off, on every sequence with a reference:
    the real obstruction sequences against Liu et al.'s background (where the median is the
    bar), the reported CMP sequences in their majority-occluded region (where a rebuild must
    stay), and the procedural facade with a recessed bay 3 m behind the wall (both regions)."""
    cases: list[tuple[str, list[np.ndarray], np.ndarray, list[tuple[str, np.ndarray]]]] = []
    for name in ("du2018_fence_00002", "xue2015_00003"):
        folder = data / "images" / "obstruction_facade_seqs" / name
        frames = obstruction_frames(folder)
        cases.append((name, frames, liu_reference(folder, frames[0].shape), [("seen", None)]))
    for name, seed in REPORTED:
        texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
        seq = render_sequence(SequenceSpec(seed=seed), texture)
        cases.append(
            (name, seq.frames, seq.clean_reference, [("majority-occluded", majority_occluded(seq))])
        )
    for seed in (2, 3):
        seq = render_sequence(SequenceSpec(seed=seed, setback_m=3.0))
        bay = seq.setback_reference
        assert bay is not None
        regions = [("bay", bay), ("majority-occluded", majority_occluded(seq) & ~bay)]
        cases.append((f"procedural + bay, seed {seed}", seq.frames, seq.clean_reference, regions))
    rows = []
    for name, frames, truth, regions in cases:
        checked = build_mosaic(frames, MosaicSection())
        unchecked = build_mosaic(frames, MosaicSection(rebuild_check=False))
        truth_f = truth.astype(np.float32)
        for label, region in regions:
            if region is None:
                region = reference_view(checked, checked.robust.count, truth.shape) > 0
            median = reference_view(checked, checked.robust.median, truth.shape)
            refused = sum(not v.rebuilt for v in checked.regions)
            rows.append(
                [
                    name,
                    label,
                    f"{psnr(median, truth_f, region):.2f}",
                    f"{psnr(reference_view(unchecked, unchecked.image, truth.shape), truth_f, region):.2f}",
                    f"{psnr(reference_view(checked, checked.image, truth.shape), truth_f, region):.2f}",
                    f"{refused} / {len(checked.regions)}",
                    f"{checked.timings_s['rebuild_check']:.3f}",
                    f"{unchecked.timings_s['total']:.2f} / {checked.timings_s['total']:.2f}",
                ]
            )
    return rows


def obstruction_rows(data: Path) -> list[list[str]]:
    rows = []
    for name in ("du2018_fence_00002", "xue2015_00003", "xue2015_00002"):
        folder = data / "images" / "obstruction_facade_seqs" / name
        frames = obstruction_frames(folder)
        result = build_mosaic(frames, MosaicSection())
        out = OUT / name
        out.mkdir(parents=True, exist_ok=True)
        imwrite(out / "median.png", np.clip(result.robust.median, 0, 255).astype(np.uint8))
        imwrite(out / "mosaic.png", result.mosaic)
        imwrite(out / "outliers.png", result.outliers.astype(np.uint8) * 255)
        closeness = "— (no reference)"
        if (folder / "ref_background_liu2020.png").exists():
            # Liu et al. 2020's background of the middle frame (our reference): a reference
            # method's output, not ground truth — how close each of our images comes to it.
            liu = liu_reference(folder, frames[0].shape)
            ox, oy = (round(v) for v in result.canvas.offset[:2, 2])
            h, w = liu.shape[:2]
            region = result.robust.count[oy : oy + h, ox : ox + w] > 0
            views = [
                frames[result.registration.frames[result.registration.reference]].astype(
                    np.float32
                ),
                np.asarray(result.robust.median[oy : oy + h, ox : ox + w], dtype=np.float32),
                np.asarray(result.image[oy : oy + h, ox : ox + w], dtype=np.float32),
            ]
            closeness = " / ".join(f"{psnr(v, liu, region):.2f}" for v in views)
            _comparison_figure(
                out / "comparison.png",
                [
                    ("input (reference frame)", views[0]),
                    ("median", views[1]),
                    ("ours", views[2]),
                    ("Liu et al. 2020", liu),
                ],
                np.asarray(result.outliers[oy : oy + h, ox : ox + w]),
            )
        rows.append(
            [
                name,
                f"{len(frames)} × {frames[0].shape[1]}×{frames[0].shape[0]}",
                f"{result.canvas.width}×{result.canvas.height}",
                f"{100 * result.outlier_fraction:.1f} %",
                closeness,
                f"{result.timings_s['total']:.2f}",
                str(out.relative_to(OUT.parents[2])),
            ]
        )
    return rows


def full_size_rows(data: Path) -> list[list[str]]:
    """The xue2015_00002 video's five frames at their full 1920×1080: how the stages scale."""
    frames = _video_frames(
        data / "images" / "obstruction_facade_seqs" / "xue2015_00002" / "input.mp4"
    )
    result = build_mosaic(frames, MosaicSection())
    t = result.timings_s
    return [
        [
            f"{len(frames)} × {frames[0].shape[1]}×{frames[0].shape[0]}",
            f"{result.canvas.width}×{result.canvas.height}",
            f"{t['registration']:.2f}",
            f"{t['median_mad']:.2f}",
            f"{t['background_likelihood']:.2f}",
            f"{t['inpainting']:.2f} ({result.inpaint.timeline_steps} + {result.inpaint.steps} steps)",
            f"{t['total']:.2f}",
        ]
    ]


def cpt_speed_rows(data: Path | None) -> list[list[str]]:
    """Per-step cost of our CPT and of the naive one on the same inputs (naive: its first steps)."""
    inputs = []
    small = render_sequence(SequenceSpec(seed=4, width=200, height=140, n_frames=2)).clean_reference
    hole = np.zeros(small.shape[:2], bool)
    hole[50:80, 80:125] = True
    inputs.append(("200×140 facade, 30×45 hole", small, hole, None))
    if data is not None:
        texture = cv2.imread(str(data / "images" / "cmp_facade" / "cmp_b0005.jpg"))
        result = build_mosaic(
            render_sequence(SequenceSpec(seed=1), texture).frames, MosaicSection()
        )
        median = np.clip(result.robust.median, 0, 255).astype(np.uint8)
        inputs.append(
            (
                f"CMP b0005 median mosaic {median.shape[1]}×{median.shape[0]}, its outlier mask",
                median,
                result.outliers,
                (result.robust.count > 0) & ~result.outliers,
            )
        )
    rows = []
    for name, image, target, source in inputs:
        t0 = time.perf_counter()
        fast = cpt_inpaint(image, target, source=source)
        fast_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        _, naive_steps = naive_criminisi(image, target, max_steps=12)
        naive_s = time.perf_counter() - t0
        ours_ms, naive_ms = 1000 * fast_s / fast.steps, 1000 * naive_s / naive_steps
        rows.append(
            [
                name,
                f"{fast.steps} steps, {fast_s:.2f} s",
                f"{ours_ms:.1f}",
                f"{naive_ms:.0f}",
                f"{naive_ms / ours_ms:.0f}×",
                f"≈ {naive_ms * fast.steps / 1000:.0f} s",
            ]
        )
    return rows


def _memory_case() -> None:
    """In a child process: 200 frames of 640×480 into a 6000×800 canvas — timelines, median,
    MAD, outliers, the background model and the whole timeline inpainting (its timelines
    warped window by window: they do not fit) — printing peak RSS and times as one JSON line."""
    import json
    import resource

    from facadebot.mosaic.background import BackgroundModel
    from facadebot.mosaic.canvas import Canvas, outlier_mask
    from facadebot.sim.sequence import procedural_facade

    rng = np.random.default_rng(7)
    wall = procedural_facade(6000, 800, rng)
    n, fw, fh = 200, 640, 480
    xs = np.linspace(0, 6000 - fw, n).round().astype(int)
    ys = (160 + 160 * np.sin(np.linspace(0, 6 * np.pi, n))).round().astype(int)
    frames, to_canvas = [], []
    for k, (x, y) in enumerate(zip(xs, ys, strict=True)):
        frame = wall[y : y + fh, x : x + fw].copy()
        # A post in front of the wall at canvas x ≈ 3050, in every frame that sees it, its
        # colour flickering (so the median fails and the MAD sees it), and a passer-by.
        colour = tuple(int(c) for c in rng.integers(0, 255, 3))
        cv2.rectangle(frame, (3000 - x, 100 - y), (3100 - x, 700 - y), colour, -1)
        cv2.circle(frame, (int(300 + 40 * np.sin(k / 3)), 260), 60, (30, 60, 30), -1)
        frames.append(frame)
        to_canvas.append(np.array([[1.0, 0, x], [0, 1.0, y], [0, 0, 1.0]]))
    canvas = Canvas(np.eye(3), 6000, 800)
    t0 = time.perf_counter()
    robust = median_mad(frames, to_canvas, canvas, budget_mb=2048)
    outliers = outlier_mask(robust)  # the shipped rule
    t_median = time.perf_counter() - t0
    model = BackgroundModel(frames, to_canvas, canvas, robust, outliers, budget_mb=2048)
    t_model = time.perf_counter() - t0
    fill = timeline_inpaint(
        robust.median,
        outliers,
        model,
        source=(robust.count > 0) & ~outliers,
        keep=model.looks_like_background(robust.median, MosaicSection().keep_background_p_app),
    )
    total = time.perf_counter() - t0
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        json.dumps(
            {
                "frames_mib": sum(f.nbytes for f in frames) / 1024**2,
                "peak_mib": peak_mib,
                "median_s": t_median,
                "model_s": t_model,
                "total_s": total,
                "steps": [fill.timeline_steps, fill.steps],
                "outliers": float(outliers.mean()),
            }
        )
    )


def memory_rows() -> list[list[str]]:
    import json
    import subprocess

    proc = subprocess.run(
        [sys.executable, __file__, "--memory-case"], capture_output=True, text=True, check=True
    )
    r = json.loads(proc.stdout.strip().splitlines()[-1])
    one_stack_gib = 200 * 6000 * 800 * 3 * 4 / 1024**3
    return [
        [
            "200 × 640×480 → 6000×800, budget 2048 MiB",
            f"{r['peak_mib']:.0f}",
            f"{r['frames_mib']:.0f}",
            f"{one_stack_gib:.1f}",
            f"{r['median_s']:.1f}",
            f"{r['model_s']:.1f}",
            f"{r['total_s']:.1f} ({r['steps'][0]} + {r['steps'][1]} steps)",
        ]
    ]


def _registration_cases(data: Path | None) -> list[tuple[str, Any, Any, float | None, Any]]:
    """(name, sequence, priors, gate, priors' covariances) of every rendered sequence with true
    homographies."""
    cases: list[tuple[str, Any, Any, float | None, Any]] = [
        (
            "procedural window grid, seed 1 (17 frames)",
            render_sequence(SequenceSpec(seed=1)),
            None,
            None,
            None,
        )
    ]
    if data is not None:
        for name, seed in REPORTED:
            texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
            seq = render_sequence(SequenceSpec(seed=seed), texture)
            cases.append((f"CMP {name}, seed {seed} (17 frames)", seq, None, None, None))
    for seed in range(1, 6):
        seq, priors = window_grid_sequence(seed)
        label = f"window grid, motion 0.9 period, seed {seed} (9 frames)"
        cases.append((f"{label}, priors σ 8 px, gate 40 px", seq, priors, 40.0, None))
        covs = [np.eye(2) * 64.0] * len(priors)  # each prior's own σ, 8 px per axis
        cases.append((f"{label}, priors σ 8 px with their covariance", seq, priors, None, covs))
        if seed == 1:
            cases.append((f"{label}, no priors", seq, None, None, None))
    return cases


def registration_rows(data: Path | None) -> list[list[str]]:
    """Chained against joint registration (``[mosaic] joint_registration``) on the same
    frames: each kept frame's error against the truth — the median over a 20 × 20 grid of
    the frame of |x − H_true⁻¹ H x|, in its own pixels — its max and median over the frames,
    the frames dropped or placed by their priors, the pairs rejected and the time."""
    rows = []
    for name, seq, priors, gate, covs in _registration_cases(data):
        shape = seq.frames[0].shape
        for joint in (False, True):
            start = time.perf_counter()
            try:
                reg = register(
                    seq.frames,
                    drop_unregistrable=True,
                    priors=priors,
                    prior_gate_px=gate,
                    prior_cov_px2=covs,
                    joint=joint,
                )
            except RegistrationError as err:  # the repeat check: fewer than two frames left
                left = str(err).split(" (", 1)[0]
                mode = "joint" if joint else "chained"
                rows.append([name, mode, f"refused: {left}", "–", "–", "–", "–"])
                continue
            elapsed = time.perf_counter() - start
            base = np.linalg.inv(seq.to_reference[reg.frames[reg.reference]])
            errors = [
                prior_offset_px(h, base @ seq.to_reference[f], shape)
                for h, f in zip(reg.to_reference, reg.frames, strict=True)
            ]
            rejected = sum(e.rejected is not None for e in reg.graph)
            rows.append(
                [
                    name,
                    "joint" if joint else "chained",
                    f"{len(reg.frames)} / {len(reg.dropped)} / {len(reg.placed_by_prior)}"
                    f" / {len(reg.prior_refused)}",
                    f"{len(reg.graph)} / {rejected}" if joint else f"{len(reg.pairs)} / –",
                    f"{max(errors):.2f}",
                    f"{np.median(errors):.2f}",
                    f"{elapsed:.2f}",
                ]
            )
    return rows


def _repeat_cases(data: Path | None) -> list[tuple[str, list[np.ndarray], list[np.ndarray] | None]]:
    """(name, frames, true homographies to a common reference or None) of every sequence the
    repeat check is measured on."""
    cases: list[tuple[str, list[np.ndarray], list[np.ndarray] | None]] = []
    seq = render_sequence(SequenceSpec(seed=1))
    cases.append(("procedural window grid, seed 1 (17)", seq.frames, seq.to_reference))
    for seed in range(1, 6):
        grid, _priors = window_grid_sequence(seed)
        cases.append(
            (f"window grid moving 0.9 period, seed {seed} (9)", grid.frames, grid.to_reference)
        )
    if data is not None:
        for name, seed in REPORTED:
            texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
            seq = render_sequence(SequenceSpec(seed=seed), texture)
            cases.append((f"CMP {name}, seed {seed} (17)", seq.frames, seq.to_reference))
        for name in ("du2018_fence_00002", "xue2015_00003", "xue2015_00002"):
            frames = obstruction_frames(data / "images" / "obstruction_facade_seqs" / name)
            cases.append((f"{name} ({len(frames)})", frames, None))
    return cases


def _max_error(reg: Any, truth: list[np.ndarray] | None, shape: tuple[int, ...]) -> str:
    """The largest error of ``reg``'s kept frames against ``truth`` (px, as the registration
    section measures it), or – without a truth."""
    if truth is None:
        return "–"
    base = np.linalg.inv(truth[reg.frames[reg.reference]])
    placed = zip(reg.to_reference, reg.frames, strict=True)
    return f"{max(prior_offset_px(h, base @ truth[f], shape) for h, f in placed):.1f}"


def repeat_rows(data: Path | None) -> list[list[str]]:
    """The repeat check (``[mosaic] repeat_check``) on every sequence without priors: the
    registration without it — its consecutive pairs that do not decide, and how well the
    others agree at their best other candidate (median difference there ÷ where registered:
    under 1, the alias agrees better), the kept frames' max error against the truth — then
    with it (frames left out, the kept frames' max error, the check's own time)."""
    from facadebot.mosaic.aliasing import pair_repeat, undecided_frames
    from facadebot.mosaic.registration import brightness_matched

    rows = []
    for name, frames, truth in _repeat_cases(data):
        shape = frames[0].shape
        greys = [gray(f) for f in frames]
        off = register(frames, drop_unregistrable=True, repeat_check=False)
        reps = []
        for a, b in itertools.pairwise(range(len(off.frames))):
            h = np.linalg.inv(off.to_reference[b]) @ off.to_reference[a]
            fa, fb = greys[off.frames[a]], greys[off.frames[b]]
            reps.append(pair_repeat(brightness_matched(fa, fb), fb, h))
        ratios = [r.ratio for r in reps if np.isfinite(r.other_grey)]
        start = time.perf_counter()
        undecided = undecided_frames(greys, off.frames, off.reference, off.to_reference, set())
        took = time.perf_counter() - start
        try:
            on = register(frames, drop_unregistrable=True)
            kept = f"{len(on.frames)} / {len(on.dropped)}"
            on_error = _max_error(on, truth, shape)
        except RegistrationError:
            kept, on_error = f"refused ({len(undecided)} of {len(off.frames)} undecided)", "–"
        rows.append(
            [
                name,
                f"{sum(not r.decides for r in reps)} / {len(ratios)} / {len(reps)}",
                f"{min(ratios):.2f} … {max(ratios):.2f}" if ratios else "none",
                _max_error(off, truth, shape),
                kept,
                on_error,
                f"{took:.2f}",
            ]
        )
    return rows


REPEAT_SECTION: tuple[str, list[str], Any] = (
    "The repeat check: the images alone (no priors), without and with it",
    [
        "sequence (frames)",
        "consecutive pairs: undecided / with a candidate / all",
        "candidates' distance ÷ registered (mean absolute difference, better-agreeing half)",
        "without: max error px",
        "with: frames kept / left out",
        "with: max error px",
        "check s",
    ],
    repeat_rows,
)


def pipeline_time_rows(data: Path | None) -> list[list[str]]:
    """The whole pipeline on 17 frames of 360×240 — the procedural facade (seed 1) and, with
    the data, the three reported CMP sequences — chained and joint registration alternated in
    one run, best of two each."""
    cases = [("procedural, seed 1", render_sequence(SequenceSpec(seed=1)).frames)]
    if data is not None:
        for name, seed in REPORTED:
            texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
            cases.append(
                (
                    f"CMP {name}, seed {seed}",
                    render_sequence(SequenceSpec(seed=seed), texture).frames,
                )
            )
    register(cases[0][1][:3])  # imports (scipy.optimize: 0.3–0.7 s once per process) and caches
    rows = []
    for name, frames in cases:
        best: dict[bool, dict[str, float]] = {}
        for _round in range(2):
            for joint in (False, True):
                result = build_mosaic(frames, MosaicSection(joint_registration=joint))
                t = result.timings_s
                if joint not in best or t["total"] < best[joint]["total"]:
                    best[joint] = t
        rows += [
            [
                name,
                "joint" if joint else "chained",
                f"{best[joint]['registration']:.2f}",
                f"{best[joint]['total']:.2f}",
            ]
            for joint in (False, True)
        ]
    return rows


def burst_rows(data: Path | None) -> list[list[str]]:
    """Bursts of three frames (the same view, its own noise, a person a step further across)
    registered frame by frame (``same_view_px = 0``, the baseline) and as one view per burst
    (the shipped 0.5), the whole pipeline each time: frames kept, the joint fit's pairs, the
    error against the truth (as the registration section) and the time."""
    specs = [
        (
            "procedural, 8 views × 3 at 640×480",
            SequenceSpec(seed=2, n_frames=8, travel_m=6.0, width=640, height=480),
        ),
        ("procedural, 12 views × 3 at 360×240", SequenceSpec(seed=4, n_frames=12, travel_m=8.0)),
    ]
    rows = []
    for name, spec in specs:
        frames, truth = bursts(render_sequence(spec), 3, seed=spec.seed)
        shape = frames[0].shape
        for still_px in (0.0, MosaicSection().same_view_px):
            result = build_mosaic(frames, MosaicSection(same_view_px=still_px))
            reg, t = result.registration, result.timings_s
            base = np.linalg.inv(truth[reg.frames[reg.reference]])
            errors = [
                prior_offset_px(h, base @ truth[f], shape)
                for h, f in zip(reg.to_reference, reg.frames, strict=True)
            ]
            rows.append(
                [
                    name,
                    f"{still_px:g}" + (" (baseline)" if still_px == 0 else ""),
                    f"{len(reg.frames)} / {len(reg.dropped)}",
                    f"{len(reg.graph)} / {sum(e.rejected is not None for e in reg.graph)}",
                    f"{max(errors):.2f}",
                    f"{np.median(errors):.2f}",
                    f"{t['registration']:.2f}",
                    f"{t['total']:.2f}",
                ]
            )
    return rows


BURST_SECTION: tuple[str, list[str], Any] = (
    "Bursts: every frame registered as a view of its own against one view per burst (same run)",
    [
        "sequence",
        "same_view_px",
        "frames kept / dropped",
        "joint-fit pairs / rejected",
        "max error px",
        "median error px",
        "registration s",
        "total s",
    ],
    burst_rows,
)

REGISTRATION_SECTION: tuple[str, list[str], Any] = (
    "Registration against the truth: chained (joint_registration = false) and joint, same frames",
    [
        "sequence",
        "registration",
        "frames kept / dropped / placed by prior / prior refused",
        "pairs / rejected",
        "max error px",
        "median error px",
        "time s",
    ],
    registration_rows,
)

PIPELINE_TIME_SECTION: tuple[str, list[str], Any] = (
    "Whole pipeline, 17 × 360×240 frames, best of two, one run",
    ["sequence", "registration", "registration s", "total s"],
    pipeline_time_rows,
)

LATTICE_SECTION: tuple[str, list[str], Any] = (
    "Stage 2 on the facade's lattice against the paper's CPT: majority-occluded region, PSNR dB "
    "/ SSIM against the clean reference view (figures: out/bench/mosaic/lattice_*.png)",
    [
        "sequence",
        "median",
        "paper: timeline + CPT (lattice = false)",
        "timeline + lattice (shipped)",
        "lattice − CPT dB",
        "lattice found (period, score)",
        "lattice px / lattice CPT steps",
        "stage 2 s, CPT / lattice",
    ],
    lattice_rows,
)


def parallax_rows(data: Path | None) -> list[list[str]]:
    """Dense flow alone against flow and the plane sweep, on the same views, per baseline."""
    from facadebot.mosaic import parallax

    rows = []
    for baseline in (1.0, 2.0, 3.0, 4.0):
        views, canvas, rect, geo, both, either = tree_in_front(baseline, seed=2)
        wall = parallax._wall_frame(geo, canvas, rect)
        assert wall is not None
        here, there = (np.asarray(c, float) for c in geo.cameras)
        du, _dv = parallax.expected_flow(
            wall, here, there, np.array([300.0]), np.array([250.0]), 2.0
        )
        away = ~cv2.dilate(either.astype(np.uint8), np.ones((15, 15), np.uint8)).astype(bool)
        cells = [f"{baseline:g}", f"{abs(float(du[0])):.0f}"]
        for sweep_from in (float("inf"), parallax.SWEEP_FROM_PX):
            t0 = time.perf_counter()
            found = parallax.occluded_in_every_view(
                views, [np.eye(3)] * 2, canvas, rect, geo, 0.5, sweep_from_px=sweep_from
            )
            took = time.perf_counter() - t0
            cells += [
                f"{found.mask[both].mean():.0%}",
                f"{found.mask[away].mean():.2%}",
                f"{took:.2f}",
            ]
        rows.append(cells)
    return rows


PARALLAX_SECTION: tuple[str, list[str], Any] = (
    "Occluders in front of the wall in every view: dense flow (DIS) alone against flow and the "
    "plane sweep (a procedural facade, a 3 m tree 2 m in front, two views 8 m out, 600×400 "
    "canvas)",
    [
        "baseline m",
        "the tree's motion px",
        "flow: hidden-in-both found",
        "flow: wall flagged",
        "flow s",
        "flow + sweep: found",
        "flow + sweep: wall flagged",
        "flow + sweep s",
    ],
    parallax_rows,
)


def calibrated_rows(data: Path | None) -> list[list[str]]:
    """The free joint fit (eight numbers a frame) against the calibrated one (a camera pose a
    frame) on the same frames, same run: each frame's largest error against the true cameras
    over its view of the wall, max and median over the frames, and the registration's time."""
    rows = []
    for seed in (1, 2, 3):
        frames, true, cams, off = rendered_wall(seed)
        ref = 4
        priors = [off[ref] @ np.linalg.inv(w) for w in off]
        covs = [np.eye(2) * 400.0] * len(frames)
        cells = [f"seed {seed}"]
        for cameras in (None, cams):
            start = time.perf_counter()
            reg = register(
                frames, reference=ref, priors=priors, prior_cov_px2=covs, cameras=cameras
            )
            took = time.perf_counter() - start
            errors = [
                error_px(h, true[f], true[ref])
                for h, f in zip(reg.to_reference, reg.frames, strict=True)
            ]
            cells += [
                f"{max(errors):.2f} / {np.median(errors):.2f}",
                f"{len(reg.frames)} / {len(reg.placed_by_prior)}",
                f"{took:.2f}",
            ]
        rows.append(cells)
    return rows


CALIBRATED_SECTION: tuple[str, list[str], Any] = (
    "The joint fit free (eight numbers a frame) against calibrated (one camera pose a frame): "
    "nine oblique views of a 40 m wall of random texture from 7 m, 2.5 m apart, 320×240, the "
    "priors 2° and 0.3 m off (σ 20 px), frame 4 the reference",
    [
        "wall",
        "free: max / median px",
        "free: frames / by prior",
        "free s",
        "calibrated: max / median px",
        "calibrated: frames / by prior",
        "calibrated s",
    ],
    calibrated_rows,
)

REBUILD_CHECK_SECTION: tuple[str, list[str], Any] = (
    "The rebuild check: PSNR dB against the reference with rebuild_check off and on "
    "(real sequences: frames halved, against Liu 2020's background, where the median is the bar)",
    [
        "sequence",
        "region",
        "median",
        "final, no check",
        "final, checked",
        "regions refused / checked",
        "check s",
        "total s, off / on",
    ],
    rebuild_check_rows,
)

SECTIONS: list[tuple[str, list[str], Any]] = [
    (
        "CPT stage against a straightforward NumPy Criminisi (same input, same run)",
        [
            "input",
            "ours: whole fill",
            "ours ms/step",
            "naive ms/step (first 12 steps)",
            "speed-up per step",
            "naive whole fill (extrapolated)",
        ],
        lambda data: cpt_speed_rows(data),
    ),
    (
        "Memory of the timeline stages (a child process; peak RSS includes the frames)",
        [
            "case",
            "peak RSS MiB",
            "the frames themselves MiB",
            "one float32 stack of all timelines GiB (not built)",
            "median + MAD + outliers s",
            "+ background model s",
            "+ timeline inpainting, stages 1 and 2 s",
        ],
        lambda data: memory_rows(),
    ),
    (
        "Synthetic sequences from CMP facades (17 frames, 360×240): against the clean reference "
        "view (textures b0005, b0024, b0033: not those the settings were chosen on)",
        [
            "texture",
            "method",
            "PSNR wall dB",
            "SSIM wall",
            "PSNR majority-occluded dB",
            "SSIM majority-occluded",
        ],
        cmp_rows,
    ),
    LATTICE_SECTION,
    (
        "Oxford wall registration against ground truth",
        [
            "pair",
            "method",
            "inliers",
            "corner error px (mean of 4)",
            "grid error px (median)",
            "feature residual px, ours / ground truth (median)",
            "left on the images px, ours / ground truth (median shift of 31×31 windows)",
            "time s",
        ],
        oxford_rows,
    ),
    (
        "Real obstruction sequences (frames halved; the 1920×1080 video quartered), whole pipeline",
        [
            "sequence",
            "frames",
            "canvas",
            "outliers",
            "PSNR dB to Liu 2020's background: input frame / median / ours",
            "time s",
            "outputs",
        ],
        obstruction_rows,
    ),
    (
        "Full-size frames: the xue2015_00002 video at 1920×1080, whole pipeline",
        [
            "frames",
            "canvas",
            "registration s",
            "median + MAD s",
            "background model s",
            "inpainting s (stage 1 + stage 2 steps)",
            "total s",
        ],
        full_size_rows,
    ),
    REBUILD_CHECK_SECTION,
]
"""(title, header, rows of FACADEBOT_DATA or None); the first two need no real data."""


QUICK_SECTIONS = [SECTIONS[2], LATTICE_SECTION, REBUILD_CHECK_SECTION]
"""``--quick``: the CMP sequences, the lattice against the paper's CPT and the rebuild check
only (about two minutes on two cores)."""

REGISTRATION_SECTIONS = [
    REGISTRATION_SECTION,
    REPEAT_SECTION,
    PIPELINE_TIME_SECTION,
    BURST_SECTION,
    PARALLAX_SECTION,
    CALIBRATED_SECTION,
]
"""``--registration``: chained against joint registration, the pipeline's time with each,
bursts as one view, the occluders found in front by parallax and the calibrated fit (about
three minutes on two cores); also run by ``make bench``."""


def main(quick: bool = False) -> None:
    root = os.environ.get("FACADEBOT_DATA")
    data = Path(root) if root and Path(root, "images").is_dir() else None
    if quick:
        if data is None:
            raise SystemExit("--quick needs FACADEBOT_DATA/images (real and CMP images)")
        for title, header, rows in QUICK_SECTIONS:
            print(f"\n## {title}\n")
            print(markdown_table(header, rows(data)))
        return
    for title, header, rows in REGISTRATION_SECTIONS:
        print(f"## {title}\n")
        print(markdown_table(header, rows(data)) + "\n")
    for k, (title, header, rows) in enumerate(SECTIONS):
        if k >= 2 and data is None:
            print("\n(real images skipped: FACADEBOT_DATA/images not found)")
            return
        print(f"{'' if k == 0 else chr(10)}## {title}\n")
        print(markdown_table(header, rows(data)))


# --------------------------------------------------------------------------- choosing settings

NOISE_RULES = [(f, g) for f in (0.75, 1.0, 1.25, 1.5) for g in (0.5, 0.75, 1.0)]
KEEP_P_APP = (0.08, 0.15, 0.25)
CLEAN_FLAGGED_MAX = 1e-4
"""A setting is admissible only if it flags at most this share of every clean wall."""


def choose(data: Path) -> None:
    """Choose the outlier rule and then ``keep_background_p_app`` on :data:`CHOSEN_ON` only.

    The rule, fixed before looking: among the settings that flag at most
    :data:`CLEAN_FLAGGED_MAX` of every occluder-free version, the highest mean PSNR gain over
    the median in the majority-occluded region; a setting within 0.1 dB of the best that
    flags less (a higher threshold) is preferred. The bench's reported sequences
    (:data:`REPORTED`) and the real ones take no part."""
    base = MosaicSection()
    print(f"## Choosing on {', '.join(f'{n}/{s}' for n, s in CHOSEN_ON)}\n")
    rows, scores = [], {}
    for factor, gradient in NOISE_RULES:
        cfg = base.model_copy(update={"mad_noise_factor": factor, "mad_gradient_px": gradient})
        runs = [cmp_sequence(n, s, data, cfg) for n, s in CHOSEN_ON]
        gains = [r["final_majority_db"] - r["median_majority_db"] for r in runs]
        flagged = max(r["clean_flagged"] for r in runs)
        scores[(factor, gradient)] = (float(np.mean(gains)), flagged)
        rows.append(
            [
                f"{factor:g} / {gradient:g} px",
                f"{np.mean(gains):+.2f} (min {min(gains):+.2f})",
                f"{np.mean([r['final_wall_db'] for r in runs]):.2f}",
                f"{100 * flagged:.3f} %",
            ]
        )
    header = ["noise factor / gradient", "gain dB majority-occluded, mean", "wall PSNR dB mean"]
    print(markdown_table([*header, "clean wall flagged, worst"], rows))
    factor, gradient = _best(scores)
    print(f"\nchosen: mad_noise_factor = {factor:g}, mad_gradient_px = {gradient:g}\n")
    rows, keep_scores = [], {}
    for p in KEEP_P_APP:
        cfg = base.model_copy(
            update={
                "mad_noise_factor": factor,
                "mad_gradient_px": gradient,
                "keep_background_p_app": p,
            }
        )
        runs = [cmp_sequence(n, s, data, cfg) for n, s in CHOSEN_ON]
        gains = [r["final_majority_db"] - r["median_majority_db"] for r in runs]
        keep_scores[p] = float(np.mean(gains))
        rows.append([f"{p:g}", f"{np.mean(gains):+.2f} (min {min(gains):+.2f})"])
    print(markdown_table(["keep_background_p_app", "gain dB majority-occluded, mean"], rows))
    best = max(keep_scores.values())
    # Rebuilding invents texture: of the settings within 0.1 dB, the one that rebuilds least.
    chosen = min(p for p, v in keep_scores.items() if v >= best - 0.1)
    print(f"\nchosen: keep_background_p_app = {chosen:g}")


def _best(scores: dict[tuple[float, float], tuple[float, float]]) -> tuple[float, float]:
    """(gain, clean flagged) per setting → the setting :func:`choose` names."""
    admissible = {k: v for k, v in scores.items() if v[1] <= CLEAN_FLAGGED_MAX}
    if not admissible:
        raise SystemExit("no setting leaves every clean wall alone")
    best = max(v[0] for v in admissible.values())
    near = {k: v for k, v in admissible.items() if v[0] >= best - 0.1}
    # Of the near-best, the one that flags least of the clean walls, then the higher gain.
    return min(near, key=lambda k: (near[k][1], -near[k][0]))


if __name__ == "__main__":
    if sys.argv[1:] == ["--memory-case"]:
        _memory_case()
    elif sys.argv[1:] == ["--choose"]:
        root = os.environ.get("FACADEBOT_DATA")
        if not root or not Path(root, "images", "cmp_facade").is_dir():
            raise SystemExit("--choose needs FACADEBOT_DATA/images/cmp_facade")
        choose(Path(root))
    elif sys.argv[1:] == ["--quick"]:
        main(quick=True)
    elif sys.argv[1:] == ["--registration"]:
        root = os.environ.get("FACADEBOT_DATA")
        found = Path(root) if root and Path(root, "images").is_dir() else None
        for title, header, rows in REGISTRATION_SECTIONS:
            print(f"\n## {title}\n")
            print(markdown_table(header, rows(found)))
    elif sys.argv[1:]:
        raise SystemExit(
            f"usage: {sys.argv[0]} [--quick | --registration | --choose | --memory-case]"
        )
    else:
        main()
