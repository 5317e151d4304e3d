"""Fault tests of the capture stream (issue 13, item 6): real processes — workers, a zenoh
router, ``facadebot capture replay`` and a daemon stand-in (tests/stream_robot.py) — on
127.0.0.1, each asserting that the frames stored are the frames captured.

The 30 s link outage of the issue is shortened to 3 s here; what the stream does during it is
the same (the publisher sees the worker's token vanish, keeps spooling, and resends everything
unacknowledged when the token comes back)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import cv2
import pytest

from facadebot.capture.keys import KeySpace
from facadebot.capture.message import WorkerStatus
from facadebot.capture.session import open_session
from facadebot.capture.spool import Spool
from facadebot.capture.wire import encode_capture
from facadebot.config.schema import ZenohSection
from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence
from facadebot.worker.store import read_walls

from .stream_helpers import (
    ROOT,
    Process,
    free_endpoint,
    make_meta,
    small_image,
    small_jpeg,
    wait_for,
    worker_toml,
)

KEYS = KeySpace("facadebot")
OUTAGE_S = 3.0


def stored_seqs(store: Path) -> list[int]:
    index = store / "index.sqlite3"
    if not index.exists():
        return []
    db = sqlite3.connect(f"file:{index}?mode=ro", uri=True)
    try:
        return [s for (s,) in db.execute("SELECT seq FROM frames ORDER BY seq")]
    except sqlite3.OperationalError:
        return []  # the worker has not created its tables yet
    finally:
        db.close()


def frame_files(store: Path) -> list[Path]:
    return sorted(store.glob("robots/*/walls/*/frames/*.*"))


def plain_frames(folder: Path, n: int) -> Path:
    folder.mkdir(parents=True)
    for k in range(n):
        cv2.imwrite(str(folder / f"frame_{k:03d}.jpg"), small_image(k))
    return folder


def replay(frames: Path, endpoint: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "capture",
            "replay",
            str(frames),
            "--connect",
            endpoint,
            *extra,
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.fixture
def procs() -> Iterator[list[Process]]:
    """Processes a test started; each is stopped (its group killed) whatever happens."""
    started: list[Process] = []
    yield started
    for proc in started:
        proc.stop()


def query_status(endpoint: str, worker: str = "worker-0") -> WorkerStatus | None:
    with open_session(ZenohSection(connect=[endpoint])) as session:
        for reply in session.get(KEYS.key("worker_status", worker=worker), timeout=5):
            if reply.ok is not None:
                return WorkerStatus.from_json(reply.ok.payload.to_bytes())
    return None


def test_a_link_outage_through_a_router_loses_no_frame(
    tmp_path: Path, procs: list[Process]
) -> None:
    router_ep = free_endpoint()
    store = tmp_path / "store"
    procs.append(Process(["zenoh-router", "--listen", router_ep], tmp_path, "router"))
    config = worker_toml(tmp_path / "worker.toml", store, mode="client", connect=[router_ep])
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    frames = plain_frames(tmp_path / "frames", 40)
    robot = replay(
        frames,
        router_ep,
        "--wall",
        "2",
        "--rate",
        "20",
        "--timeout",
        "60",
        "--spool",
        str(tmp_path / "spool"),
    )
    wait_for(lambda: len(stored_seqs(store)) >= 10, 30, "10 frames stored before the outage")
    procs[0].kill9()  # the link is down: the router between robot and worker is gone
    at_outage = len(stored_seqs(store))
    time.sleep(OUTAGE_S)
    assert len(stored_seqs(store)) <= at_outage + 2  # nothing crossed (but what was in flight)
    procs[0] = Process(["zenoh-router", "--listen", router_ep], tmp_path, "router")
    out, _ = robot.communicate(timeout=60)
    assert robot.returncode == 0, out
    assert "all acknowledged" in out
    assert "worker-0 gone" in out
    assert stored_seqs(store) == sorted(stored_seqs(store))
    assert len(stored_seqs(store)) == 40
    assert len(frame_files(store)) == 40


def test_a_worker_killed_mid_stream_and_restarted_loses_and_duplicates_nothing_and_builds_the_mosaic(
    tmp_path: Path, procs: list[Process]
) -> None:
    seq = render_sequence(SequenceSpec(width=240, height=160, n_frames=9, seed=1))
    write_sequence(seq, tmp_path / "seq")
    endpoint = free_endpoint()
    store = tmp_path / "store"
    config = worker_toml(tmp_path / "worker.toml", store, listen=[endpoint])
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    robot = replay(
        tmp_path / "seq" / "frames", endpoint, "--wall", "3", "--rate", "8", "--timeout", "60"
    )
    wait_for(lambda: len(stored_seqs(store)) >= 3, 30, "3 frames stored")
    procs[0].kill9()
    assert len(stored_seqs(store)) < 9
    procs[0] = Process(["worker", "--config", str(config)], tmp_path, "worker")
    out, _ = robot.communicate(timeout=60)
    assert robot.returncode == 0, out
    walls = wait_for(
        lambda: [w for w in read_walls(store) if w.mosaic.state in ("done", "failed")],
        90,
        "the mosaic",
    )
    assert walls[0].mosaic.state == "done", walls[0].mosaic.detail
    assert walls[0].frames == 9
    assert len(stored_seqs(store)) == 9
    assert len(frame_files(store)) == 9
    assert (Path(walls[0].mosaic.dir or "") / "mosaic.png").is_file()


def test_a_publisher_killed_mid_stream_resends_its_spool_when_restarted(
    tmp_path: Path, procs: list[Process]
) -> None:
    """The worker is frozen (SIGSTOP) mid-stream so that frames are in flight, unacknowledged,
    when the robot is killed; the restarted robot resends them from its spool, and the frames
    the worker had received before the freeze are acknowledged again, not stored twice."""
    frames = 60
    endpoint = free_endpoint()
    store, spool_dir = tmp_path / "store", tmp_path / "spool"
    config = worker_toml(tmp_path / "worker.toml", store, listen=[endpoint])
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    args = [
        sys.executable,
        "-m",
        "tests.stream_robot",
        "--spool",
        str(spool_dir),
        "--connect",
        endpoint,
    ]
    robot = subprocess.Popen(
        [*args, "--frames", str(frames), "--rate", "20"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    wait_for(lambda: len(stored_seqs(store)) >= 5, 30, "5 frames stored")
    os.kill(procs[0].proc.pid, signal.SIGSTOP)
    stored_before = set(stored_seqs(store))  # frozen: nothing else is stored or acknowledged
    printed: set[int] = set()
    assert robot.stdout is not None
    while len(printed - stored_before) < 5:  # the robot captures on while nothing is acknowledged
        line = robot.stdout.readline()
        assert line, "the robot ended early"
        if line.startswith("captured"):
            printed.add(int(line.split()[1]))
    robot.kill()
    # read the rest from the same buffered stream (communicate(timeout=) would skip its buffer)
    printed |= {int(line.split()[1]) for line in robot.stdout if line.startswith("captured")}
    robot.wait(timeout=10)
    os.kill(procs[0].proc.pid, signal.SIGCONT)
    with Spool(spool_dir, robot_id="truck-1", max_bytes=10**9, min_free_bytes=0) as spool:
        left = {e.seq for e in spool.pending()}
    assert printed - stored_before <= left  # what the frozen worker never stored is still spooled
    captured = printed | left  # the spool is the truth: a frame written just before the kill counts
    assert len(captured) < frames
    resumed = subprocess.run(
        [*args, "--resume"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert resumed.returncode == 0, resumed.stderr
    assert "done" in resumed.stdout
    assert set(stored_seqs(store)) == captured
    assert len(frame_files(store)) == len(captured)


def test_corrupt_messages_are_rejected_and_counted_and_the_worker_stores_on(
    tmp_path: Path, procs: list[Process]
) -> None:
    endpoint = free_endpoint()
    store = tmp_path / "store"
    config = worker_toml(tmp_path / "worker.toml", store, listen=[endpoint])
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    good = encode_capture(make_meta(5), small_jpeg(5))
    bad_captures = [
        b"",
        b"\xff" * 3,
        b"JUNK" + good[4:],
        good[:4] + b"\x09" + good[5:],
        good[:-1] + bytes([good[-1] ^ 1]),
        good[:40],
    ]
    with open_session(ZenohSection(connect=[endpoint])) as session:
        live = session.liveliness().get(KEYS.key("worker_alive"), timeout=10)
        assert any(r.ok is not None for r in live)
        for payload in bad_captures:
            session.put(KEYS.key("capture", robot="truck-1"), payload)
        session.put(KEYS.key("pass", robot="truck-1"), b'{"schema": 7}')
    frames = plain_frames(tmp_path / "frames", 3)
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "capture",
            "replay",
            str(frames),
            "--wall",
            "2",
            "--connect",
            endpoint,
            "--timeout",
            "30",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    status = wait_for(
        lambda: (s := query_status(endpoint)) and s.counters.get("rejected") == 7 and s,
        20,
        "7 rejections counted",
    )
    assert status.counters["rejected_crc"] == 1
    assert status.counters["rejected_version"] == 1
    assert status.counters["rejected_pass"] == 1
    assert status.frames_stored == 3
    assert len(stored_seqs(store)) == 3
    assert procs[0].proc.poll() is None


def test_a_full_store_stops_acknowledging_says_so_and_the_robot_keeps_its_frames(
    tmp_path: Path, procs: list[Process]
) -> None:
    endpoint = free_endpoint()
    store, spool_dir = tmp_path / "store", tmp_path / "spool"
    frames = plain_frames(tmp_path / "frames", 10)
    size = max(p.stat().st_size for p in frames.iterdir())
    config = worker_toml(
        tmp_path / "worker.toml", store, listen=[endpoint], max_bytes=int(size * 5.5)
    )
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "capture",
            "replay",
            str(frames),
            "--wall",
            "2",
            "--connect",
            endpoint,
            "--spool",
            str(spool_dir),
            "--timeout",
            "4",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 1
    assert "5 of 11 items" in done.stdout
    assert "refused" in done.stdout
    assert "full" in done.stdout
    with Spool(spool_dir, robot_id="truck-1", max_bytes=10**9, min_free_bytes=0) as spool:
        kept = [e for e in spool.pending() if e.kind == "capture"]
    assert len(stored_seqs(store)) == 5
    assert len(kept) == 5
    assert set(stored_seqs(store)).isdisjoint(e.seq for e in kept)
    status = query_status(endpoint)
    assert status is not None
    assert status.store_full
    assert "full" in status.store_full
    listing = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "worker",
            "status",
            "--store",
            str(store),
            "--json",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=30,
    )
    doc = json.loads(listing.stdout)
    assert doc["walls"] == [
        {
            "robot": "truck-1",
            "wall": 2,
            "frames": 5,
            "mosaic": {
                "state": "waiting",
                "dir": None,
                "pass": doc["walls"][0]["mosaic"]["pass"],
                "detail": "",
            },
        }
    ]


def test_the_logging_level_of_worker_toml_takes_effect(
    tmp_path: Path, procs: list[Process]
) -> None:
    endpoint = free_endpoint()
    store = tmp_path / "store"
    config = worker_toml(tmp_path / "worker.toml", store, listen=[endpoint], level="debug")
    procs.append(Process(["worker", "--config", str(config)], tmp_path, "worker"))
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "capture",
            "replay",
            str(plain_frames(tmp_path / "f", 2)),
            "--wall",
            "2",
            "--connect",
            endpoint,
            "--timeout",
            "30",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 0, done.stdout
    # The command line's own default is WARNING: these lines exist only if [logging] applied.
    wait_for(
        lambda: "DEBUG facadebot.worker.service: stored a batch" in procs[0].log(),
        10,
        "a debug line",
    )
    assert "INFO facadebot.worker.service: worker worker-0 ready" in procs[0].log()


def test_two_sharded_workers_and_two_robots_meet_through_a_router(
    tmp_path: Path, procs: list[Process]
) -> None:
    router_ep = free_endpoint()
    procs.append(Process(["zenoh-router", "--listen", router_ep], tmp_path, "router"))
    stores = [tmp_path / "store0", tmp_path / "store1"]
    for index, store in enumerate(stores):
        config = worker_toml(
            tmp_path / f"worker{index}.toml",
            store,
            mode="client",
            connect=[router_ep],
            worker_id=f"worker-{index}",
            shard=(index, 2),
        )
        procs.append(Process(["worker", "--config", str(config)], tmp_path, f"worker{index}"))
    frames = plain_frames(tmp_path / "frames", 4)
    # The two robots at once, each robot's walls in turn: a robot is one spool, whose sequence
    # numbers are unique to it. Two replays as one robot at once are two fresh spools each
    # starting at the Unix time in ms — within a few ms of each other their numbers coincide,
    # and the other wall's worker's acknowledgement of a frame ends this one's wait for it
    # (seen once in CI: 3 of truck-1's 4 wall-3 frames stored, the replay satisfied).
    for wall in (2, 3):
        robots = [
            replay(frames, router_ep, "--wall", str(wall), "--robot", robot, "--timeout", "30")
            for robot in ("truck-1", "truck-2")
        ]
        for robot in robots:
            out, _ = robot.communicate(timeout=60)
            assert robot.returncode == 0, out
    # Wall 2 (even) is shard 0's, wall 3 shard 1's: each stored by exactly one worker.
    walls = [{(w.robot_id, w.wall_id): w.frames for w in read_walls(store)} for store in stores]
    assert walls[0] == {("truck-1", 2): 4, ("truck-2", 2): 4}
    assert walls[1] == {("truck-1", 3): 4, ("truck-2", 3): 4}
