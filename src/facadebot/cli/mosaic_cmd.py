"""``facadebot mosaic``: a clean facade mosaic from a folder of overlapping frames."""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.config import MosaicSection, load_config

from .common import EXIT_OK, HelpFormatter, output_dir, print_json

log = logging.getLogger(__name__)


def register(commands: Any) -> None:
    mosaic = commands.add_parser(
        "mosaic",
        help="build a clean facade mosaic from overlapping frames",
        formatter_class=HelpFormatter,
        description="Register the frames (KLT, SIFT fallback, ECC refinement), build the temporal median "
        "and MAD, mark MAD outliers, and fill them by timeline inpainting then CPT.",
        epilog="examples:\n  facadebot sim sequence -o out/seq\n  facadebot mosaic out/seq/frames -o out/mosaic\n"
        "  facadebot mosaic photos/ -o out/wall --config config/worker.toml --json\n\n"
        "outputs in OUT/: median.png, mad.png, outliers.png, stage1.png, mosaic.png, mosaic.json",
    )
    mosaic.add_argument(
        "frames",
        type=Path,
        help="folder of frames: PNG or JPEG, sorted by name — or, when it holds a frames.json "
        '({"frames": [{"file": …}, …], "reference": i}), the frames it lists, in its order',
    )
    mosaic.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    mosaic.add_argument(
        "--config", type=Path, help="a worker or tools config; its [mosaic] section is used"
    )
    mosaic.add_argument("--json", action="store_true", help="print mosaic.json's summary as JSON")
    mosaic.set_defaults(run=_mosaic)


def _mosaic(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from facadebot.mosaic.frames import read_frames
    from facadebot.mosaic.outputs import write_outputs
    from facadebot.mosaic.pipeline import build_mosaic

    cfg = MosaicSection()
    if args.config is not None:
        cfg = getattr(load_config(args.config), "mosaic", cfg)
    frame_set = read_frames(args.frames)
    frames = frame_set.frames
    bar = tqdm(total=1, desc="mosaic", file=sys.stderr, disable=None, leave=False)

    def progress(stage: str, done: int, total: int) -> None:
        bar.set_description_str(stage)
        bar.total, bar.n = total, done
        bar.refresh()

    try:
        result = build_mosaic(frames, cfg, reference=frame_set.reference, progress=progress)
    finally:
        bar.close()
    out = output_dir(args.output)
    summary = write_outputs(result, frame_set, cfg, out)
    for warning in summary["warnings"]:
        log.warning("%s", warning)
    if args.json:
        print_json(
            {
                k: summary[k]
                for k in (
                    "canvas",
                    "reference",
                    "outlier_fraction",
                    "inpainting",
                    "timings_s",
                    "dropped_frames",
                    "warnings",
                )
            }
        )
        return EXIT_OK
    used = len(summary["frames"])
    print(
        f"{used} frames"
        + (f" (of {len(frames)})" if summary["dropped_frames"] else "")
        + f" → {result.canvas.width} × {result.canvas.height} canvas (reference "
        f"{summary['reference']['file']}), {100 * result.outlier_fraction:.1f} % MAD outliers, "
        f"{result.timings_s['total']:.2f} s; wrote {out}/mosaic.png and median, mad, outliers, stage1, mosaic.json"
    )
    known = [
        f["metadata_error_px"] for f in summary["frames"] if f["metadata_error_px"] is not None
    ]
    if known:
        print(
            f"registration against frames.json's to_reference homographies: median "
            f"{float(np.median(known)):.2f} px, worst {max(known):.2f} px over {len(known)} frames"
        )
    return EXIT_OK
