"""``facadebot sim``: simulated data — rendered facade sequences with ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from facadebot.errors import InputError

from .common import EXIT_OK, HelpFormatter, output_dir

SEQUENCE_FILES = (
    "frames/frame_*.png",
    "frames/frames.json",
    "masks/mask_*.png",
    "clean_reference.png",
)
"""What ``sim sequence`` writes into its folder (removed before a new run: a shorter sequence
must not leave the last run's frames behind)."""


def register(commands: Any) -> None:
    sim = commands.add_parser(
        "sim",
        help="simulated data",
        formatter_class=HelpFormatter,
        description="Simulated data for tests and demos.",
        epilog="example:\n  facadebot sim sequence -o out/seq --texture facade.jpg --seed 3",
    )
    sub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    seq = sub.add_parser(
        "sequence",
        help="render a facade sequence with occluders and ground truth",
        formatter_class=HelpFormatter,
        description="Render a camera translating along a textured wall with a near tree, a far tree and a sign "
        "(optionally a walking person), with the true poses, homographies and occluder masks.",
        epilog="example:\n  facadebot sim sequence -o out/seq --frames 17 --seed 1 --person",
    )
    seq.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="output folder (frames/, masks/, clean_reference.png)",
    )
    seq.add_argument(
        "--texture", type=Path, help="a facade photo for the wall (default: a procedural facade)"
    )
    seq.add_argument(
        "--seed", type=int, default=0, help="random seed: occluder placement, noise, exposure"
    )
    seq.add_argument("--frames", type=int, default=17, help="number of frames along the wall")
    seq.add_argument("--width", type=int, default=360, help="frame width, px")
    seq.add_argument("--height", type=int, default=240, help="frame height, px")
    seq.add_argument("--noise", type=float, default=2.0, help="Gaussian noise σ, grey levels")
    seq.add_argument(
        "--distortion-k1", type=float, default=0.0, help="radial distortion k1 (negative: barrel)"
    )
    seq.add_argument("--person", action="store_true", help="add a walking person")
    seq.set_defaults(run=_sequence)


def _sequence(args: argparse.Namespace) -> int:
    import cv2

    from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence

    texture = None
    if args.texture is not None:
        texture = cv2.imread(str(args.texture), cv2.IMREAD_COLOR)
        if texture is None:
            raise InputError(f"{args.texture}: unreadable or not an image")
    spec = SequenceSpec(
        width=args.width,
        height=args.height,
        n_frames=args.frames,
        noise_sigma=args.noise,
        distortion_k1=args.distortion_k1,
        person=args.person,
        seed=args.seed,
    )
    seq = render_sequence(spec, texture)
    out = output_dir(args.output, SEQUENCE_FILES)
    write_sequence(seq, out)
    print(
        f"wrote {len(seq.frames)} frames to {out}/frames (frames.json with the true poses and homographies), "
        f"occluder masks to {out}/masks, the clean facade to {out}/clean_reference.png"
    )
    return EXIT_OK
