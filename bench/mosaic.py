"""Benchmark: mosaicing and occlusion removal against ground truth, and on real sequences.

- CMP facade photos rendered into 17-frame 360×240 sequences (facadebot.sim.camera: a near
  tree, a far tree covering the same wall in most frames, a sign): PSNR and SSIM against the
  clean reference view, over the wall and inside the majority-occluded region, for the median
  mosaic, cv2.inpaint (Telea) on the outlier mask, plain CPT on it, and timeline inpainting;
  outlier-mask IoU against the true majority-occluded mask; time per stage;
- Oxford wall (real photos with ground-truth homographies): corner and grid error of 1→2..1→4;
- the real obstruction sequences: the whole pipeline, outputs kept in out/bench/mosaic/;
- the CPT stage against a straightforward NumPy Criminisi on the same input.

Run: ``make bench`` (or ``python bench/mosaic.py``); real images need FACADEBOT_DATA.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.reference

from tests.reference import naive_criminisi

from facadebot.config import MosaicSection
from facadebot.mosaic.inpaint import cpt_inpaint
from facadebot.mosaic.pipeline import build_mosaic
from facadebot.mosaic.registration import corner_error, grid_error, match_pair
from facadebot.sim.camera import SequenceSpec, render_sequence

OUT = Path(__file__).resolve().parents[1] / "out" / "bench" / "mosaic"


def psnr(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    mse = float(np.mean((a[region].astype(np.float64) - b[region].astype(np.float64)) ** 2))
    return 10 * np.log10(255.0**2 / max(mse, 1e-12))


def ssim(a: np.ndarray, b: np.ndarray, region: np.ndarray) -> float:
    """Mean SSIM (Wang et al. 2004, Gaussian window σ 1.5) over ``region``, on grey levels."""
    x = cv2.cvtColor(np.clip(a, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY).astype(np.float64)
    y = cv2.cvtColor(np.clip(b, 0, 255).astype(np.uint8), cv2.COLOR_BGR2GRAY).astype(np.float64)
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2

    def blur(z: np.ndarray) -> np.ndarray:
        return np.asarray(cv2.GaussianBlur(z, (11, 11), 1.5), dtype=np.float64)

    mx, my = blur(x), blur(y)
    vx, vy, cxy = blur(x * x) - mx * mx, blur(y * y) - my * my, blur(x * y) - mx * my
    s = ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
    return float(s[region].mean())


def cmp_rows(data: Path) -> list[list[str]]:
    rows = []
    for name, seed in (("cmp_b0005", 1), ("cmp_b0024", 2), ("cmp_b0033", 3)):
        texture = cv2.imread(str(data / "images" / "cmp_facade" / f"{name}.jpg"))
        seq = render_sequence(SequenceSpec(seed=seed), texture)
        result = build_mosaic(seq.frames, MosaicSection())
        ox, oy = (round(v) for v in result.canvas.offset[:2, 2])
        h, w = seq.clean_reference.shape[:2]

        def view(img: np.ndarray, ox: int = ox, oy: int = oy, h: int = h, w: int = w) -> np.ndarray:
            return np.asarray(img[oy : oy + h, ox : ox + w], dtype=np.float32)

        clean = seq.clean_reference.astype(np.float32)
        majority = np.stack(seq.occluder_masks).mean(axis=0) > 0.5
        wall = np.ones_like(majority)
        target = result.outliers
        median = result.robust.median
        seen = result.robust.count > 0
        telea = cv2.inpaint(
            np.clip(median, 0, 255).astype(np.uint8), target.astype(np.uint8), 3, cv2.INPAINT_TELEA
        ).astype(np.float32)
        t0 = time.perf_counter()
        cpt = cpt_inpaint(median, target, source=seen & ~target).image
        cpt_s = time.perf_counter() - t0
        mask_view = view(target.astype(np.float32)) > 0.5
        iou = float((mask_view & majority).sum() / max((mask_view | majority).sum(), 1))
        for method, img in (
            ("median", median),
            ("Telea on the mask", telea),
            ("plain CPT", cpt),
            ("timeline (stages 1+2)", result.inpaint.image),
        ):
            v = view(img)
            rows.append(
                [
                    name,
                    method,
                    f"{psnr(v, clean, wall):.2f}",
                    f"{ssim(v, clean, wall):.3f}",
                    f"{psnr(v, clean, majority):.2f}",
                    f"{ssim(v, clean, majority):.3f}",
                ]
            )
        t = result.timings_s
        rows.append(
            [
                name,
                f"IoU {iou:.2f}; {100 * majority.mean():.0f} % majority-occluded",
                f"reg {t['registration']:.2f} s",
                f"median {t['median_mad']:.2f} s",
                f"inpaint {t['inpainting']:.2f} s (CPT alone {cpt_s:.2f} s)",
                f"total {t['total']:.2f} s",
            ]
        )
    return rows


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
        rows.append(
            [
                f"1→{n}",
                pair.method,
                str(pair.inliers),
                f"{corner_error(pair.homography, truth, first.shape):.2f}",
                f"{grid_error(pair.homography, truth, first.shape, img.shape):.2f}",
                f"{dt:.2f}",
            ]
        )
    return rows


def obstruction_rows(data: Path) -> list[list[str]]:
    rows = []
    for name in ("du2018_fence_00002", "xue2015_00003"):
        folder = data / "images" / "obstruction_facade_seqs" / name
        frames = [cv2.imread(str(p)) for p in sorted(folder.glob("frame_*.png"))]
        frames = [cv2.resize(f, (f.shape[1] // 2, f.shape[0] // 2)) for f in frames]
        result = build_mosaic(frames, MosaicSection())
        out = OUT / name
        out.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(out / "median.png"), np.clip(result.robust.median, 0, 255).astype(np.uint8))
        cv2.imwrite(str(out / "mosaic.png"), result.mosaic)
        rows.append(
            [
                name,
                f"{len(frames)} × {frames[0].shape[1]}×{frames[0].shape[0]}",
                f"{result.canvas.width}×{result.canvas.height}",
                f"{100 * result.outlier_fraction:.1f} %",
                f"{result.timings_s['total']:.2f}",
                str(out.relative_to(OUT.parents[2])),
            ]
        )
    return rows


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


def table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join(
        ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        + ["| " + " | ".join(r) + " |" for r in rows]
    )


def main() -> None:
    root = os.environ.get("FACADEBOT_DATA")
    data = Path(root) if root and Path(root, "images").is_dir() else None
    print("## CPT stage against a straightforward NumPy Criminisi (same input, same run)\n")
    header = [
        "input",
        "ours: whole fill",
        "ours ms/step",
        "naive ms/step (first 12 steps)",
        "speed-up per step",
        "naive whole fill (extrapolated)",
    ]
    print(table(header, cpt_speed_rows(data)))
    if data is None:
        print("\n(real images skipped: FACADEBOT_DATA/images not found)")
        return
    print(
        "\n## Synthetic sequences from CMP facades (17 frames, 360×240): against the clean reference view\n"
    )
    print(
        table(
            [
                "texture",
                "method",
                "PSNR wall dB",
                "SSIM wall",
                "PSNR majority-occluded dB",
                "SSIM majority-occluded",
            ],
            cmp_rows(data),
        )
    )
    print("\n## Oxford wall registration against ground truth\n")
    print(
        table(
            [
                "pair",
                "method",
                "inliers",
                "corner error px (mean of 4)",
                "grid error px (median)",
                "time s",
            ],
            oxford_rows(data),
        )
    )
    print("\n## Real obstruction sequences (frames halved), whole pipeline\n")
    print(
        table(
            ["sequence", "frames", "canvas", "outliers", "time s", "outputs"],
            obstruction_rows(data),
        )
    )


if __name__ == "__main__":
    main()
