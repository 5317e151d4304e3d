"""``facadebot capture replay``: publish a folder of frames as a capture stream."""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from facadebot.config import load_config
from facadebot.config.schema import (
    CameraSection,
    CaptureSection,
    RobotConfig,
    SpoolSection,
    ZenohSection,
)
from facadebot.errors import InputError

from .common import EXIT_FAILURE, EXIT_OK, HelpFormatter
from .worker_cmd import override

log = logging.getLogger(__name__)


def register(commands: Any) -> None:
    capture = commands.add_parser(
        "capture",
        help="the capture stream: replay recorded frames",
        formatter_class=HelpFormatter,
        description="Tools for the robot → worker capture stream.",
        epilog="example:\n  facadebot capture replay out/seq/frames --wall 3 --connect tcp/127.0.0.1:7447",
    )
    sub = capture.add_subparsers(dest="capture_command", metavar="SUBCOMMAND", required=True)
    replay = sub.add_parser(
        "replay",
        help="publish a folder of frames through the spool and publisher, end the pass",
        formatter_class=HelpFormatter,
        description="Write each frame of FRAMES_DIR (with its frames.json, if any: a worker's pass "
        "folder or `facadebot sim sequence` output carry the geometry) into a spool as robot ROBOT's "
        "captures of wall ID, publish them exactly as the robot does, end the wall's pass, and wait "
        "until a worker has acknowledged every frame and the pass. Exit 0 then; exit 1 with the "
        "count of unacknowledged items after --timeout (they stay in the spool; rerun with the same "
        "--spool to resend them). One replay at a time per robot id, as a robot has one spool: two "
        "at once with fresh spools may number their captures alike (a new spool starts at the Unix "
        "time in ms), and one's acknowledgements would then end the other's wait.",
        epilog="examples:\n"
        "  facadebot sim sequence -o out/seq && facadebot worker --store out/store --listen tcp/127.0.0.1:7447 &\n"
        "  facadebot capture replay out/seq/frames --wall 3 --connect tcp/127.0.0.1:7447\n"
        "  facadebot capture replay store/robots/truck-1/walls/3/passes/00000001797361785039/frames "
        "--wall 3 --robot truck-2 --config robot.toml",
    )
    replay.add_argument(
        "frames",
        type=Path,
        metavar="FRAMES_DIR",
        help="folder of PNG/JPEG frames, optionally with frames.json",
    )
    replay.add_argument(
        "--wall", type=int, required=True, metavar="ID", help="the wall id the frames show"
    )
    replay.add_argument("--robot", metavar="ID", help="robot id (default: [capture] robot_id)")
    replay.add_argument(
        "--config", type=Path, help="robot config: its [capture], [zenoh], [spool], [camera]"
    )
    replay.add_argument(
        "--spool",
        type=Path,
        metavar="DIR",
        help="spool folder (default: [spool] dir with --config, else a temporary one)",
    )
    replay.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        help="zenoh endpoint to connect to (repeatable; overrides [zenoh] connect)",
    )
    replay.add_argument(
        "--timeout", type=float, default=60.0, metavar="S", help="give up after this many seconds"
    )
    replay.add_argument(
        "--rate",
        type=float,
        default=0.0,
        metavar="HZ",
        help="frames per second to capture at (0: as fast as the spool takes them)",
    )
    replay.set_defaults(run=_replay)


def _sections(
    args: argparse.Namespace,
) -> tuple[CaptureSection, ZenohSection, SpoolSection | None, CameraSection]:
    capture, zenoh_section, spool, camera = CaptureSection(), ZenohSection(), None, CameraSection()
    if args.config is not None:
        loaded = load_config(args.config, "robot")
        assert isinstance(loaded, RobotConfig)
        capture, zenoh_section, spool, camera = (
            loaded.capture,
            loaded.zenoh,
            loaded.spool,
            loaded.camera,
        )
    capture = override(capture, "--robot", robot_id=args.robot)
    zenoh_section = override(zenoh_section, "--connect", connect=args.connect)
    return capture, zenoh_section, spool, camera


def read_folder(folder: Path) -> tuple[dict[str, Any] | None, list[Path]]:
    """frames.json (if any) and the image files to send, in its order (else by name)."""
    from facadebot.mosaic.frames import IMAGE_SUFFIXES, read_frames_json

    if not folder.is_dir():
        raise InputError(f"{folder}: not a folder of frames")
    meta_path = folder / "frames.json"
    if meta_path.exists():
        entries, _ = read_frames_json(meta_path)
        doc = json.loads(meta_path.read_text())
        files = [folder / e["file"] for e in entries]
        for k, path in enumerate(files):
            if not path.is_file():
                raise InputError(f"{meta_path}: frames[{k}]: {path} does not exist")
        return doc, files
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise InputError(f"{folder}: no PNG or JPEG frames")
    return None, files


def _replay(args: argparse.Namespace) -> int:
    from facadebot.capture.replay import capture_templates

    capture, zenoh_section, spool_section, camera = _sections(args)
    if args.timeout <= 0 or args.rate < 0:
        raise InputError("--timeout must be positive and --rate not negative")
    doc, files = read_folder(args.frames)
    images = []
    for path in files:
        try:
            images.append(path.read_bytes())
        except OSError as err:
            raise InputError(f"{path}: unreadable ({err.strerror or err})") from err
    try:
        templates = capture_templates(
            doc, images, robot_id=capture.robot_id, wall_id=args.wall, camera=camera
        )
    except (ValueError, KeyError, TypeError) as err:
        raise InputError(f"{args.frames}: {err}") from None
    temporary = args.spool is None and spool_section is None
    spool_dir = args.spool or (
        spool_section.dir if spool_section else Path(tempfile.mkdtemp(prefix="facadebot-replay-"))
    )
    limits = spool_section or SpoolSection(dir=spool_dir, min_free_bytes=0)
    outcome = asyncio.run(
        _stream(images, templates, capture, zenoh_section, spool_dir, limits, args)
    )
    missing, total, seconds, health = outcome
    if not missing:
        print(
            f"replayed {total - 1} frames of wall {args.wall} as robot {capture.robot_id} and "
            f"ended the pass: all acknowledged in {seconds:.1f} s"
        )
        if temporary:
            shutil.rmtree(spool_dir, ignore_errors=True)
        return EXIT_OK
    print(
        f"facadebot: failed: {missing} of {total} items ({total - 1} frames and the pass) not "
        f"acknowledged after {args.timeout:g} s ({health}); they stay in the spool {spool_dir}"
    )
    return EXIT_FAILURE


async def _stream(
    images: list[bytes],
    templates: list[dict[str, Any]],
    capture: CaptureSection,
    zenoh_section: ZenohSection,
    spool_dir: Path,
    limits: SpoolSection,
    args: argparse.Namespace,
) -> tuple[int, int, float, str]:
    """(unacknowledged, items, seconds, health reason) of one replay."""
    import zenoh

    from facadebot.capture.message import CaptureMeta
    from facadebot.capture.publisher import Publisher
    from facadebot.capture.session import close_session, open_session
    from facadebot.capture.spool import Spool, SpoolFullError
    from facadebot.errors import RetryLaterError

    try:
        session = await asyncio.to_thread(open_session, zenoh_section)
    except zenoh.ZError as err:
        raise RetryLaterError(f"cannot open the zenoh session: {err}") from err
    t0 = time.monotonic()
    seqs: list[int] = []
    try:
        with Spool(
            spool_dir,
            robot_id=capture.robot_id,
            max_bytes=limits.max_bytes,
            min_free_bytes=limits.min_free_bytes,
        ) as spool:
            publisher = Publisher(session, spool, capture, key_prefix=zenoh_section.key_prefix)
            started = asyncio.Event()
            try:
                async with asyncio.timeout(args.timeout), asyncio.TaskGroup() as tg:
                    sender = tg.create_task(publisher.run(started))
                    await started.wait()
                    period = 1.0 / args.rate if args.rate else 0.0
                    for index, (image, template) in enumerate(zip(images, templates, strict=True)):
                        if period:
                            await asyncio.sleep(max(0.0, t0 + index * period - time.monotonic()))
                        seq = spool.next_seq()
                        meta = CaptureMeta.from_json(
                            json.dumps(
                                {
                                    **template,
                                    "seq": seq,
                                    "t_mono_ns": time.monotonic_ns(),
                                    "t_utc_s": time.time(),
                                }
                            )
                        )
                        while True:
                            try:
                                await asyncio.to_thread(spool.write, image, meta)
                                break
                            except SpoolFullError:
                                # What the daemon does too: wait for acknowledgements to free room.
                                oldest = spool.pending()[:1]
                                if not oldest:
                                    raise  # nothing to wait for: the disk itself has no room
                                await publisher.wait_acknowledged([oldest[0].seq])
                        seqs.append(seq)
                        publisher.wake()
                    entry = await asyncio.to_thread(spool.mark_pass_complete, args.wall)
                    seqs.append(entry.seq)
                    publisher.wake()
                    await publisher.wait_acknowledged(seqs)
                    sender.cancel()
            except TimeoutError:
                pass
            left = {e.seq for e in spool.pending()} & set(seqs)
            unsent = len(images) + 1 - len(seqs)
            health = publisher.health().reason or "no problem reported"
            return len(left) + unsent, len(images) + 1, time.monotonic() - t0, health
    finally:
        close_session(session)
