"""Benchmark: the capture stream, spool → zenoh → worker store, against raw zenoh.

Every figure comes from real processes on 127.0.0.1 (zenoh shared memory off, as between two
machines): a ``facadebot worker`` process with its store in a temporary folder, and this
process as the robot (the Spool and Publisher the daemon uses).

- **raw zenoh**: the same capture frames (640×480 JPEG + metadata, wire format) put by a
  declared publisher (BLOCK) to a subscriber in another process that calls ``to_bytes()``:
  the ceiling the stream is compared with;
- **throughput**: a backlog already in the spool (each frame written with fsync), streamed to
  the worker, which stores each batch with fsync + a SQLite commit before acknowledging; the
  robot deletes on acknowledgement. Frames per second until the spool is empty;
- **latency** at 10 frames/s: capture (before ``Spool.write``) → acknowledged (the robot's
  ``Spool.ack``), p50 / p99;
- **backlog**: 30 s of captures at 10 frames/s spooled while no worker runs, then a worker
  starts while capturing goes on: time until the spool is empty again;
- **mosaic**: a rendered 360×240 sequence of 17 and of 200 frames streamed to the worker;
  time from the pass-complete being stored to its MosaicReport, the job's own build time,
  and the mosaic process's peak memory.

Run: ``make bench`` (or ``python bench/stream.py``); ``--quick`` for CI (smaller counts,
17-frame mosaic only).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import queue
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.stream_helpers

from tests.stream_helpers import Process, free_endpoint, meta_doc, worker_toml

from facadebot.capture.encoding import encode_image
from facadebot.capture.keys import KeySpace
from facadebot.capture.message import CaptureMeta, MosaicReport
from facadebot.capture.publisher import Publisher
from facadebot.capture.replay import capture_templates
from facadebot.capture.session import open_session
from facadebot.capture.spool import Spool
from facadebot.capture.wire import encode_capture
from facadebot.config.schema import CameraSection, CaptureSection, ZenohSection
from facadebot.sim.sequence import SequenceSpec, render_sequence

KEYS = KeySpace("facadebot")
ROBOT = "truck-1"


def table(title: str, header: list[str], rows: list[list[str]]) -> None:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    print(f"\n{title}")
    print("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for row in rows:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))


def capture_images(count: int) -> list[bytes]:
    """Distinct 640×480 facade frames as JPEG at quality 90 (what the robot sends)."""
    seq = render_sequence(SequenceSpec(width=640, height=480, n_frames=count, seed=3))
    return [encode_image(f, "jpeg", jpeg_quality=90) for f in seq.frames]


def meta(seq: int, wall: int = 2) -> CaptureMeta:
    doc = meta_doc(seq, wall=wall)
    doc["camera"].update(width=640, height=480, cx=319.5, cy=239.5)
    return CaptureMeta.from_json(json.dumps(doc))


class TimedSpool(Spool):
    """The spool, noting when each seq was acknowledged (the latency's end)."""

    acked_at: dict[int, int]

    def ack(self, seqs):  # type: ignore[no-untyped-def]
        seqs = list(seqs)
        removed = super().ack(seqs)
        now = time.monotonic_ns()
        for s in seqs:
            self.acked_at.setdefault(s, now)
        return removed


def open_spool(path: Path) -> TimedSpool:
    spool = TimedSpool(path, robot_id=ROBOT, max_bytes=10**11, min_free_bytes=0)
    spool.acked_at = {}
    return spool


# --------------------------------------------------------------------------- raw zenoh


def raw_subscriber(endpoint: str, count: int) -> None:
    """``--raw-subscriber``: count ``count`` samples, print first/last arrival (monotonic ns)."""
    got: queue.Queue[int] = queue.Queue()
    arrivals: list[int] = []

    def on_sample(sample: zenoh.Sample) -> None:
        sample.payload.to_bytes()
        arrivals.append(time.monotonic_ns())
        if len(arrivals) == count:
            got.put(0)

    with open_session(ZenohSection(listen=[endpoint])) as session:
        sub = session.declare_subscriber("bench/raw", on_sample)
        print("ready", flush=True)
        got.get(timeout=120)
        sub.undeclare()
    print(json.dumps({"first": arrivals[0], "last": arrivals[-1], "n": len(arrivals)}), flush=True)


def raw_baseline(frames: list[bytes], count: int) -> tuple[float, float]:
    """(messages/s, MB/s) of raw put → subscriber in another process."""
    endpoint = free_endpoint()
    sub = subprocess.Popen(
        [sys.executable, __file__, "--raw-subscriber", endpoint, str(count)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert sub.stdout is not None
    assert sub.stdout.readline().strip() == "ready"
    with open_session(ZenohSection(connect=[endpoint])) as session:
        pub = session.declare_publisher(
            "bench/raw", congestion_control=zenoh.CongestionControl.BLOCK
        )
        deadline = time.monotonic() + 10
        while not pub.matching_status and time.monotonic() < deadline:
            time.sleep(0.01)
        t0 = time.monotonic_ns()
        for k in range(count):
            pub.put(frames[k % len(frames)])
        out, _ = sub.communicate(timeout=120)
        pub.undeclare()
    result = json.loads(out.strip().splitlines()[-1])
    seconds = (result["last"] - t0) / 1e9
    mb = sum(len(frames[k % len(frames)]) for k in range(count)) / 1e6
    return count / seconds, mb / seconds


# --------------------------------------------------------------------------- the stream


async def run_publisher(session: zenoh.Session, spool: Spool, body):  # type: ignore[no-untyped-def]
    publisher = Publisher(session, spool, CaptureSection(max_in_flight=512), key_prefix="facadebot")
    async with asyncio.TaskGroup() as tg:
        started = asyncio.Event()
        task = tg.create_task(publisher.run(started))
        await started.wait()
        result = await body(publisher)
        task.cancel()
    return result


def write(spool: Spool, image: bytes, wall: int = 2) -> int:
    seq = spool.next_seq()
    spool.write(image, meta(seq, wall))
    return seq


async def wait_token(publisher: Publisher, timeout_s: float = 30) -> None:
    async with asyncio.timeout(timeout_s):
        while publisher.health().workers == 0:  # noqa: ASYNC110 - no event to wait on
            await asyncio.sleep(0.005)


def stream_benchmarks(images: list[bytes], quick: bool, raw_rate: float, work: Path) -> None:
    endpoint = free_endpoint()
    store = work / "store"
    config = worker_toml(work / "worker.toml", store, listen=[endpoint], level="warning")
    worker = Process(["worker", "--config", str(config)], work, "worker")
    n_backlog = 600 if quick else 3000
    n_latency = 50 if quick else 300
    rows: list[list[str]] = []
    try:
        with (
            open_session(ZenohSection(connect=[endpoint])) as session,
            open_spool(work / "spool") as spool,
        ):
            t0 = time.perf_counter()
            seqs = [write(spool, images[k % len(images)]) for k in range(n_backlog)]
            spool_rate = n_backlog / (time.perf_counter() - t0)

            async def drain(publisher: Publisher) -> float:
                await wait_token(publisher)
                t = time.perf_counter()
                await publisher.wait_acknowledged(seqs)
                return time.perf_counter() - t

            seconds = asyncio.run(run_publisher(session, spool, drain))
            rate = n_backlog / seconds
            mean_kb = statistics.mean(len(i) for i in images) / 1e3
            rows.append(
                ["raw zenoh put → subscriber (same bytes)", f"{raw_rate:,.0f}", "1.00", "-"]
            )
            rows.append(
                [
                    "spool write (fsync), robot alone",
                    f"{spool_rate:,.0f}",
                    f"{spool_rate / raw_rate:.3f}",
                    "-",
                ]
            )
            rows.append(
                [
                    f"spool → worker store + ack ({n_backlog} frames, {mean_kb:.0f} kB)",
                    f"{rate:,.0f}",
                    f"{rate / raw_rate:.3f}",
                    "≥ 300",
                ]
            )

            async def latency(publisher: Publisher) -> list[float]:
                await wait_token(publisher)
                started: dict[int, int] = {}
                t_start = time.monotonic()
                for k in range(n_latency):
                    await asyncio.sleep(max(0.0, t_start + k / 10.0 - time.monotonic()))
                    t = time.monotonic_ns()
                    seq = await asyncio.to_thread(write, spool, images[k % len(images)])
                    started[seq] = t
                    publisher.wake()
                await publisher.wait_acknowledged(list(started))
                return [(spool.acked_at[s] - t) / 1e6 for s, t in started.items()]

            lat = sorted(asyncio.run(run_publisher(session, spool, latency)))
            p50, p99 = statistics.median(lat), lat[min(len(lat) - 1, int(0.99 * len(lat)))]
        table(
            "capture stream throughput (640×480 JPEG q90; frames/s; ratio to raw zenoh)",
            ["path", "frames/s", "ratio", "target"],
            rows,
        )
        table(
            f"capture → stored and acknowledged at 10 frames/s ({n_latency} frames)",
            ["p50 ms", "p99 ms", "max ms"],
            [[f"{p50:.2f}", f"{p99:.2f}", f"{lat[-1]:.2f}"]],
        )
        backlog_benchmark(images, worker, config, work, endpoint, quick)
    finally:
        worker.stop()


def backlog_benchmark(
    images: list[bytes], worker: Process, config: Path, work: Path, endpoint: str, quick: bool
) -> None:
    outage_s = 10 if quick else 30
    worker.stop()
    with (
        open_session(ZenohSection(connect=[endpoint])) as session,
        open_spool(work / "spool2") as spool,
    ):
        backlog = [write(spool, images[k % len(images)]) for k in range(outage_s * 10)]

        async def body(publisher: Publisher) -> tuple[float, float, int]:
            launched = time.perf_counter()
            restarted = Process(["worker", "--config", str(config)], work, "worker2", ready=False)
            try:
                capturing = True
                extra: list[int] = []

                async def keep_capturing() -> None:
                    k = 0
                    t0 = time.monotonic()
                    while capturing:
                        await asyncio.sleep(max(0.0, t0 + k / 10.0 - time.monotonic()))
                        extra.append(await asyncio.to_thread(write, spool, images[k % len(images)]))
                        publisher.wake()
                        k += 1

                async with asyncio.TaskGroup() as tg:
                    tg.create_task(keep_capturing())
                    await wait_token(publisher)
                    token = time.perf_counter()
                    await publisher.wait_acknowledged(backlog)
                    while spool.pending():  # noqa: ASYNC110 - caught up with live captures too
                        await asyncio.sleep(0.01)
                    done = time.perf_counter()
                    capturing = False
                return done - launched, done - token, len(extra)
            finally:
                restarted.stop()

        total, from_token, live = asyncio.run(run_publisher(session, spool, body))
    table(
        f"draining a {outage_s} s backlog ({outage_s * 10} frames at 10 frames/s), capture going on",
        ["from worker launch s", "from worker token s", "live frames meanwhile"],
        [[f"{total:.2f}", f"{from_token:.2f}", str(live)]],
    )


def mosaic_benchmark(quick: bool, work: Path) -> None:
    rows = []
    endpoint = free_endpoint()
    store = work / "mstore"
    config = worker_toml(work / "mworker.toml", store, listen=[endpoint], level="warning")
    worker = Process(["worker", "--config", str(config)], work, "mworker")
    reports: queue.Queue[bytes] = queue.Queue()
    try:
        with open_session(ZenohSection(connect=[endpoint])) as session:
            sub = session.declare_subscriber(
                KEYS.key("mosaic"), lambda s: reports.put(s.payload.to_bytes())
            )
            for wall, n in enumerate([17] if quick else [17, 200], start=10):
                spec = SequenceSpec(
                    width=360, height=240, n_frames=n, seed=1, travel_m=8.0 * max(1.0, n / 34)
                )
                seq = render_sequence(spec)
                images = [encode_image(f, "jpeg", jpeg_quality=90) for f in seq.frames]
                doc = {
                    "spec": {
                        "wall_depth_m": spec.wall_depth_m,
                        "width": spec.width,
                        "height": spec.height,
                    },
                    "intrinsics": seq.meta["intrinsics"],
                    "frames": [
                        {"file": f"{k}.jpg", "pose": p} for k, p in enumerate(seq.meta["poses"])
                    ],
                }
                templates = capture_templates(
                    doc, images, robot_id=ROBOT, wall_id=wall, camera=CameraSection()
                )
                with open_spool(work / f"mspool{n}") as spool:

                    async def body(
                        publisher: Publisher,
                        images: list[bytes] = images,
                        templates: list[dict[str, object]] = templates,
                        wall: int = wall,
                    ) -> float:
                        for image, template in zip(images, templates, strict=True):
                            s = spool.next_seq()
                            m = CaptureMeta.from_json(
                                json.dumps({**template, "seq": s, "t_mono_ns": 0, "t_utc_s": 0.0})
                            )
                            await asyncio.to_thread(spool.write, image, m)
                            publisher.wake()
                        entry = await asyncio.to_thread(spool.mark_pass_complete, wall)
                        publisher.wake()
                        await publisher.wait_acknowledged([entry.seq])
                        return time.perf_counter()

                    stored_at = asyncio.run(run_publisher(session, spool, body))
                report = MosaicReport.from_json(reports.get(timeout=1800))
                arrived = time.perf_counter()
                rows.append(
                    [
                        str(n),
                        report.state,
                        f"{arrived - stored_at:.1f}",
                        f"{report.build_s:.1f}",
                        f"{report.peak_rss_mb:.0f}",
                        "-"
                        if report.metadata_error_px is None
                        else f"{report.metadata_error_px:.2f}",
                        f"{report.canvas_px[0]}×{report.canvas_px[1]}" if report.canvas_px else "-",
                    ]
                )
            sub.undeclare()
    finally:
        worker.stop()
    table(
        "worker: pass-complete stored → MosaicReport (360×240 rendered sequences, 1 mosaic process)",
        [
            "frames",
            "state",
            "end-to-end s",
            "job s",
            "peak MiB",
            "pose error px (median)",
            "canvas",
        ],
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--quick", action="store_true", help="smaller counts, the 17-frame mosaic only (CI)"
    )
    parser.add_argument(
        "--raw-subscriber", nargs=2, metavar=("ENDPOINT", "N"), help=argparse.SUPPRESS
    )
    args = parser.parse_args()
    if args.raw_subscriber:
        raw_subscriber(args.raw_subscriber[0], int(args.raw_subscriber[1]))
        return
    images = capture_images(12)
    frames = [encode_capture(meta(k), image) for k, image in enumerate(images)]
    raw_rate, raw_mb = raw_baseline(frames, 2000 if args.quick else 20000)
    print(
        f"raw zenoh between two processes: {raw_rate:,.0f} frames/s, {raw_mb:,.0f} MB/s "
        f"({statistics.mean(len(f) for f in frames) / 1e3:.0f} kB frames)"
    )
    work = Path(tempfile.mkdtemp(prefix="facadebot-bench-stream-"))
    try:
        stream_benchmarks(images, args.quick, raw_rate, work)
        mosaic_benchmark(args.quick, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
