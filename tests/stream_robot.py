"""A stand-in for the onboard daemon's capture side, as its own process: captures small
frames at a rate into a Spool and streams them with the Publisher — the library calls the
daemon makes (encode_image → Spool.write → Publisher.wake; mark_pass_complete). Prints
``captured SEQ`` after each write, ``done`` once the spool is empty. ``--resume`` captures
nothing and only sends what the spool holds (a restarted daemon).

    python -m tests.stream_robot --spool DIR --connect tcp/127.0.0.1:PORT --frames 30 --rate 20
"""

from __future__ import annotations

import argparse
import asyncio
import sys
import time
from pathlib import Path

from facadebot.capture.encoding import encode_image
from facadebot.capture.publisher import Publisher
from facadebot.capture.session import open_session
from facadebot.capture.spool import Spool
from facadebot.config.schema import CaptureSection, ZenohSection

from .stream_helpers import make_meta, small_image


async def main(args: argparse.Namespace) -> int:
    capture = CaptureSection(ack_timeout_s=1.0)
    with (
        open_session(ZenohSection(connect=[args.connect])) as session,
        Spool(args.spool, robot_id=capture.robot_id, max_bytes=10**9, min_free_bytes=0) as spool,
    ):
        publisher = Publisher(session, spool, capture, key_prefix="facadebot")
        async with asyncio.timeout(args.timeout), asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            sender = tg.create_task(publisher.run(started))
            await started.wait()
            t0 = time.monotonic()
            for index in range(0 if args.resume else args.frames):
                await asyncio.sleep(max(0.0, t0 + index / args.rate - time.monotonic()))
                seq = spool.next_seq()
                image = encode_image(small_image(seq % 1000), "jpeg", jpeg_quality=80)
                await asyncio.to_thread(spool.write, image, make_meta(seq, wall=args.wall))
                publisher.wake()
                print(f"captured {seq}", flush=True)
            if args.end_pass:
                await asyncio.to_thread(spool.mark_pass_complete, args.wall)
                publisher.wake()
            await publisher.wait_acknowledged([e.seq for e in spool.pending()])
            print("done", flush=True)
            sender.cancel()
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--spool", type=Path, required=True)
    parser.add_argument("--connect", required=True)
    parser.add_argument("--frames", type=int, default=30)
    parser.add_argument("--rate", type=float, default=20.0)
    parser.add_argument("--wall", type=int, default=2)
    parser.add_argument("--timeout", type=float, default=60.0)
    parser.add_argument("--resume", action="store_true")
    parser.add_argument("--end-pass", action="store_true")
    sys.exit(asyncio.run(main(parser.parse_args())))
