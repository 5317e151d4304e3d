"""``facadebot mosaic``: a clean facade mosaic from overlapping frames (a folder or a video)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.config import MosaicSection, load_config

from .common import EXIT_OK, HelpFormatter, StageProgress, output_dir, print_json, shows_progress

log = logging.getLogger(__name__)

OWNED = ("median.png", "mad.png", "outliers.png", "stage1.png", "mosaic.png", "mosaic.json")
"""The files ``facadebot mosaic`` writes into its output folder (removed before a new run)."""
EPILOG = """\
examples:
  facadebot sim sequence -o out/seq
  facadebot mosaic out/seq/frames -o out/mosaic
  facadebot mosaic photos/ --glob 'frame_*.png' -o out/wall --config config/worker.toml --json
  facadebot mosaic input.mp4 --every 10 -o out/video

outputs in OUT/: median.png, mad.png, outliers.png, stage1.png, mosaic.png, mosaic.json
(a re-run removes these from OUT/ first, and nothing else)
"""


def register(commands: Any) -> None:
    mosaic = commands.add_parser(
        "mosaic",
        help="build a clean facade mosaic from overlapping frames",
        formatter_class=HelpFormatter,
        description="Register the frames (KLT, SIFT fallback, ECC refinement), build the temporal median "
        "and MAD, mark MAD outliers, and fill them by timeline inpainting then CPT.",
        epilog=EPILOG,
    )
    mosaic.add_argument(
        "frames",
        type=Path,
        help="a folder of frames: PNG or JPEG, sorted by name — or, when it holds a frames.json "
        '({"frames": [{"file": …}, …], "reference": i}), the frames it lists, in its order; '
        "or a video file (.mp4, .mov, .avi, .mkv, .webm)",
    )
    mosaic.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    mosaic.add_argument(
        "--glob",
        metavar="PATTERN",
        help="only the folder's files whose name matches PATTERN (e.g. 'frame_*.png')",
    )
    mosaic.add_argument(
        "--every", type=int, default=1, metavar="N", help="only every N-th frame (or file)"
    )
    mosaic.add_argument(
        "--config", type=Path, help="a worker or tools config; its [mosaic] section is used"
    )
    mosaic.add_argument("--json", action="store_true", help="print mosaic.json's summary as JSON")
    mosaic.set_defaults(run=_mosaic)


def _read(args: argparse.Namespace, progress: StageProgress) -> Any:
    from facadebot.errors import InputError
    from facadebot.mosaic.frames import VIDEO_SUFFIXES, read_frames, read_video

    def reading(done: int, total: int) -> None:
        progress("reading frames", done, total)

    if args.frames.is_file():
        if args.frames.suffix.lower() not in VIDEO_SUFFIXES:
            raise InputError(
                f"{args.frames}: not a folder of frames or a video "
                f"({', '.join(sorted(VIDEO_SUFFIXES))})"
            )
        if args.glob is not None:
            raise InputError("--glob selects files in a folder; the input is a video")
        return read_video(args.frames, every=args.every, progress=reading)
    return read_frames(args.frames, pattern=args.glob, every=args.every, progress=reading)


def _mosaic(args: argparse.Namespace) -> int:
    from facadebot.mosaic.outputs import write_outputs
    from facadebot.mosaic.pipeline import build_mosaic

    cfg = MosaicSection()
    if args.config is not None:
        cfg = getattr(load_config(args.config), "mosaic", cfg)
    with StageProgress("mosaic", enabled=shows_progress(args)) as progress:
        frame_set = _read(args, progress)
        log.info("%d frames: %s", len(frame_set.names), used_files(frame_set.names))
        out = output_dir(args.output)  # a folder that cannot be made fails before the work
        result = build_mosaic(
            frame_set.frames,
            cfg,
            reference=frame_set.reference,
            priors=frame_set.priors(),
            prior_covariances=frame_set.prior_covariances(),
            rectification=frame_set.rectification,
            viewpoints=frame_set.viewpoints(),
            geometry=frame_set.wall_geometry(),
            cameras=frame_set.cameras(),
            progress=progress,
        )
    output_dir(out, OWNED)
    summary = write_outputs(result, frame_set, cfg, out)
    for warning in summary["warnings"]:
        log.warning("%s", warning)
    if args.json:
        keys = ("canvas", "reference", "outlier_fraction", "inpainting", "timings_s")
        print_json(
            {
                **{k: summary[k] for k in keys},
                "files": [f["file"] for f in summary["frames"]],
                **{k: summary[k] for k in ("dropped_frames", "warnings")},
            }
        )
        return EXIT_OK
    _print_summary(summary, result, len(frame_set.frames), out)
    return EXIT_OK


def used_files(names: list[str]) -> str:
    """The files of a mosaic, all of them when few, else the first and last three."""
    if len(names) <= 8:
        return ", ".join(names)
    return ", ".join(names[:3]) + f", … ({len(names) - 6} more), " + ", ".join(names[-3:])


def _print_summary(summary: dict[str, Any], result: Any, n_read: int, out: Path) -> None:
    used = [f["file"] for f in summary["frames"]]
    print(
        f"{len(used)} frames"
        + (f" (of {n_read})" if summary["dropped_frames"] else "")
        + f" → {result.canvas.width} × {result.canvas.height} canvas (reference "
        f"{summary['reference']['file']}), {100 * result.outlier_fraction:.1f} % MAD outliers, "
        f"{result.timings_s['total']:.2f} s; wrote {out}/mosaic.png and median, mad, outliers, stage1, mosaic.json"
    )
    print(f"frames used: {used_files(used)}")
    known = [
        f["metadata_error_px"] for f in summary["frames"] if f["metadata_error_px"] is not None
    ]
    if known:
        print(
            f"registration against frames.json's to_reference homographies: median "
            f"{float(np.median(known)):.2f} px, worst {max(known):.2f} px over {len(known)} frames"
        )
