"""The worker's store (atomic, idempotent, refuses when full, survives any bytes), its homography
prediction, sd_notify, and the publisher and worker together over real zenoh sessions on
loopback (one process: resend on timeout and on reconnect, acknowledgements, queries, a
resumed mosaic)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import queue
import socket
import sqlite3
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st

from facadebot.camera_geometry import Intrinsics, camera_pose, project
from facadebot.capture.keys import KeySpace
from facadebot.capture.message import (
    Ack,
    AckItem,
    CaptureMeta,
    MosaicReport,
    PassComplete,
    WallStatus,
    WorkerStatus,
)
from facadebot.capture.publisher import Publisher
from facadebot.capture.replay import capture_templates
from facadebot.capture.session import open_session
from facadebot.capture.spool import Spool
from facadebot.capture.wire import encode_capture
from facadebot.config.schema import (
    CameraSection,
    CaptureSection,
    ShardSection,
    StoreSection,
    WorkerConfig,
    WorkerSection,
    ZenohSection,
)
from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence
from facadebot.worker.notify import Notifier
from facadebot.worker.prediction import (
    CANVAS_MARGIN_M,
    PAN_TILT_SIGMA_DEG,
    UNMODELLED_POSITION_SIGMA_M,
    frame_camera,
    predicted_covariance_px2,
    predicted_to_reference,
    wall_canvas,
)
from facadebot.worker.service import Worker, next_pass
from facadebot.worker.store import Incoming, Store, read_walls

from .stream_helpers import free_endpoint, make_meta, meta_doc, small_jpeg

PREFIX = "facadebot"
KEYS = KeySpace(PREFIX)
CAPTURE_KEY = KEYS.key("capture", robot="truck-1")
PASS_KEY = KEYS.key("pass", robot="truck-1")


def capture(
    seq: int, *, wall: int = 2, seed: int | None = None, robot: str = "truck-1"
) -> Incoming:
    image = small_jpeg(seq if seed is None else seed)
    return Incoming(
        "capture",
        KEYS.key("capture", robot=robot),
        encode_capture(make_meta(seq, wall=wall, robot=robot), image),
    )


def pass_event(seq: int, frames: tuple[int, ...], *, wall: int = 2) -> Incoming:
    event = PassComplete(robot_id="truck-1", seq=seq, wall_id=wall, frames=frames, t_utc_s=1.0)
    return Incoming("pass", PASS_KEY, event.to_json())


def open_store(path: Path, *, max_bytes: int = 10**9, shard: tuple[int, int] = (0, 1)) -> Store:
    return Store(
        StoreSection(dir=path, max_bytes=max_bytes, min_free_bytes=0),
        shard=ShardSection(index=shard[0], count=shard[1]),
        worker_id="worker-0",
        key_prefix=PREFIX,
    )


def statuses(acks: list[Any]) -> list[tuple[int, str]]:
    return [(a.seq, a.status) for a in acks]


# --------------------------------------------------------------------------- the store


def test_frames_are_stored_atomically_indexed_and_acknowledged_once_durable(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    result = store.ingest([capture(s) for s in range(3)])
    assert statuses(result.acks["truck-1"]) == [(0, "stored"), (1, "stored"), (2, "stored")]
    files = sorted((tmp_path / "robots" / "truck-1" / "walls" / "2" / "frames").iterdir())
    assert [f.name for f in files] == [f"{s:020d}.jpg" for s in range(3)]
    assert files[1].read_bytes() == small_jpeg(1)
    store.close()
    again = open_store(tmp_path)  # the index is on disk (WAL, synchronous=FULL)
    assert again.frames_stored == 3
    assert again.bytes_stored == sum(len(small_jpeg(s)) for s in range(3))
    [wall] = read_walls(tmp_path)
    assert (wall.robot_id, wall.wall_id, wall.frames, wall.mosaic.state) == (
        "truck-1",
        2,
        3,
        "none",
    )
    db = sqlite3.connect(tmp_path / "index.sqlite3")
    assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    db.close()


def test_the_mission_report_reads_every_stored_frame_with_or_without_a_complete_pass(
    tmp_path: Path,
) -> None:
    """Coverage is what was stored: a mission cut short has frames in passes never completed
    (the NE49 run stopped by Ctrl-C reported 0 % with 21 frames stored)."""
    from facadebot.sim.report import stored_metas

    store = open_store(tmp_path)
    store.ingest([capture(5, wall=3), capture(1), capture(2), capture(9, robot="truck-2")])
    store.ingest([pass_event(3, (1, 2))])  # wall 2's pass is complete, wall 3's is not
    found = stored_metas(tmp_path, "truck-1")  # the worker still has the index open
    assert {w: [m.seq for m in metas] for w, metas in found.items()} == {2: [1, 2], 3: [5]}
    assert found[3][0] == make_meta(5, wall=3, robot="truck-1")
    store.close()
    assert stored_metas(tmp_path / "nowhere", "truck-1") == {}


def test_storing_is_idempotent_by_robot_and_seq_and_a_reused_seq_is_a_conflict(
    tmp_path: Path,
) -> None:
    store = open_store(tmp_path)
    store.ingest([capture(0)])
    result = store.ingest([capture(0), capture(0), capture(1, seed=1), capture(1, seed=1)])
    assert statuses(result.acks["truck-1"]) == [
        (0, "stored"),
        (0, "stored"),
        (1, "stored"),
        (1, "stored"),
    ]
    assert store.frames_stored == 2
    assert store.counters["duplicates"] == 3
    conflict = store.ingest([capture(1, seed=99)])
    [item] = conflict.acks["truck-1"]
    assert item.status == "rejected"
    assert "other bytes" in item.reason
    assert store.counters["rejected_conflict"] == 1
    assert store.frames_stored == 2
    other_robot = store.ingest([capture(0, robot="truck-2")])
    assert statuses(other_robot.acks["truck-2"]) == [(0, "stored")]  # robots have their own seqs


def test_a_full_store_refuses_new_frames_says_why_and_takes_them_once_there_is_room(
    tmp_path: Path,
) -> None:
    size = len(small_jpeg(0))
    store = open_store(tmp_path, max_bytes=int(size * 2.5))
    result = store.ingest([capture(s, seed=0) for s in range(4)])
    assert statuses(result.acks["truck-1"]) == [
        (0, "stored"),
        (1, "stored"),
        (2, "refused"),
        (3, "refused"),
    ]
    assert "full" in result.acks["truck-1"][2].reason
    assert store.full is not None
    assert store.frames_stored == 2
    assert store.counters["refused_full"] == 2
    store.max_bytes = size * 10  # an operator made room
    assert statuses(store.ingest([capture(2, seed=0)]).acks["truck-1"]) == [(2, "stored")]
    assert store.full is None


def test_walls_of_another_shard_are_left_for_their_worker(tmp_path: Path) -> None:
    store = open_store(tmp_path, shard=(1, 2))
    result = store.ingest([capture(0, wall=2), capture(1, wall=3), pass_event(9, (0,), wall=2)])
    assert statuses(result.acks["truck-1"]) == [(1, "stored")]
    assert store.counters["other_shard"] == 2


def test_a_pass_waits_for_its_frames_then_is_ready_once(tmp_path: Path) -> None:
    store = open_store(tmp_path)
    first = store.ingest([capture(0), pass_event(5, (0, 1, 2))])
    assert statuses(first.acks["truck-1"]) == [(0, "stored"), (5, "stored")]
    assert first.ready == []
    assert store.waiting() == {("truck-1", 5): 2}
    store.close()
    store = open_store(tmp_path)  # waiting survives a restart
    assert store.waiting() == {("truck-1", 5): 2}
    assert store.ingest([capture(1)]).ready == []
    assert store.ingest([capture(2), pass_event(5, (0, 1, 2))]).ready == [("truck-1", 5)]
    assert store.wall_status("truck-1", 2).mosaic.state == "queued"
    assert store.resumable() == [("truck-1", 5)]
    again = store.ingest([pass_event(5, (0, 1, 2))])  # a resent pass: acknowledged, not redone
    assert statuses(again.acks["truck-1"]) == [(5, "stored")]
    assert again.ready == []
    empty = store.ingest([pass_event(6, ())])
    assert empty.ready == []
    assert store.wall_status("truck-1", 2).mosaic.state == "failed"
    wall, frames, folder = store.pass_job(("truck-1", 5))
    assert wall == 2
    assert [CaptureMeta.from_json(m).seq for _, m in frames] == [0, 1, 2]
    assert folder == tmp_path / "robots" / "truck-1" / "walls" / "2" / "passes" / f"{5:020d}"
    assert store.frame_counts([("truck-1", 5), ("truck-1", 6), ("truck-1", 99)]) == {
        ("truck-1", 5): 3,
        ("truck-1", 6): 0,
        ("truck-1", 99): 0,
    }


def test_the_pass_with_the_most_frames_is_built_first_then_the_oldest() -> None:
    # A scan ends with most walls complete at once: the longest mosaic starts first.
    ready = {("truck-1", 5): 9, ("truck-1", 7): 75, ("truck-1", 6): 21, ("truck-2", 3): 21}
    order = []
    while ready:
        key = next_pass(ready)
        order.append(key)
        del ready[key]
    assert order == [("truck-1", 7), ("truck-2", 3), ("truck-1", 6), ("truck-1", 5)]


def test_bad_messages_are_rejected_by_reason_and_acknowledged_as_rejected_when_they_name_a_seq(
    tmp_path: Path,
) -> None:
    store = open_store(tmp_path)
    good = capture(4).payload
    flipped = good[:-1] + bytes([good[-1] ^ 0xFF])
    result = store.ingest(
        [
            Incoming("capture", CAPTURE_KEY, b"garbage"),
            Incoming("capture", CAPTURE_KEY, flipped),
            Incoming("capture", KEYS.key("capture", robot="truck-2"), good),
            Incoming("capture", "elsewhere/truck-1/capture", good),
            Incoming("pass", PASS_KEY, b"{}"),
            Incoming("pass", KEYS.key("pass", robot="x"), pass_event(1, ()).payload),
        ]
    )
    assert store.counters["rejected"] == 6
    assert store.frames_stored == 0
    assert store.counters["rejected_short"] == 1
    assert store.counters["rejected_crc"] == 1
    assert store.counters["rejected_key"] == 3
    assert store.counters["rejected_pass"] == 1
    assert statuses(result.acks["truck-1"]) == [(4, "rejected")]  # the CRC failure had a seq


@settings(max_examples=150, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["capture", "pass"]),
            st.sampled_from([CAPTURE_KEY, PASS_KEY, "x"]),
            st.binary(max_size=200),
        ),
        min_size=1,
        max_size=5,
    )
)
def test_the_store_survives_any_bytes_on_its_keys_and_counts_every_one(
    items: list[tuple[str, str, bytes]],
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        store = open_store(Path(tmp))
        store.ingest([Incoming(kind, key, data) for kind, key, data in items])  # type: ignore[arg-type]
        assert store.frames_stored == 0
        counted = store.counters["rejected"] + store.counters["other_shard"]
        assert counted == len(items)
        store.close()


# --------------------------------------------------------------------------- prediction


def test_the_predicted_homography_agrees_with_projecting_wall_points_through_both_cameras() -> None:
    """An independent reference: project points of the wall into each camera (project())."""
    docs = []
    for seq, (x, pan_deg, tilt_deg) in enumerate(
        [(0.0, 80.0, 5.0), (1.5, 92.0, 8.0), (3.0, 100.0, 4.0)]
    ):
        doc = meta_doc(seq)
        doc["wall"] = {"id": 2, "start_m": [-10.0, 12.0], "end_m": [20.0, 12.0], "height_m": 10.0}
        doc["pose"]["x_m"], doc["pose"]["y_m"], doc["pose"]["yaw_rad"] = x, 0.5 * seq, 0.1 * seq
        doc["ptz"] = {"pan_deg": pan_deg, "tilt_deg": tilt_deg, "zoom": 0}
        doc["camera"] = {
            **Intrinsics.from_fov(60.0, 46.8, 640, 480).to_dict(),
            "mount_height_m": 0.6,
            "mount_forward_m": 0.2,
        }
        docs.append(doc)
    metas = [CaptureMeta.from_json(json.dumps(d)) for d in docs]
    predicted = predicted_to_reference(metas, 1)
    s, z = np.meshgrid(np.linspace(5, 15, 6), np.linspace(0.5, 6, 5))
    wall_points = np.stack([-10.0 + s.ravel(), np.full(s.size, 12.0), z.ravel()], axis=1)
    k = metas[1].camera.intrinsics()
    ref_px, _ = project(k, frame_camera(metas[1]), wall_points)
    for meta, h in zip(metas, predicted, strict=True):
        assert h is not None
        px, depth = project(meta.camera.intrinsics(), frame_camera(meta), wall_points)
        assert (depth > 0).all()
        mapped = np.c_[px, np.ones(len(px))] @ h.T
        assert np.allclose(mapped[:, :2] / mapped[:, 2:], ref_px, atol=1e-6)
    unknown = [m.model_copy(update={"geometry": "unknown"}) for m in metas]
    assert predicted_to_reference(unknown, 1) == [None, None, None]
    assert camera_pose(0, 0, 0, 0, 0, mount_height_m=1).centre[2] == 1


def test_the_predictions_covariance_agrees_with_sampling_the_pose_and_the_head() -> None:
    """frames.json's ``to_reference_cov_px2`` against an independent reference: poses and
    head angles drawn from their covariance (seeded), each frame's centre projected onto the
    wall from the drawn camera and back into the estimated one (project()), and the
    displacements' sample covariance — within 5 % (10,000 draws)."""
    doc = meta_doc(0)
    doc["camera"] = {
        **Intrinsics.from_fov(60.0, 46.8, 640, 480).to_dict(),
        "mount_height_m": 0.6,
        "mount_forward_m": 0.2,
    }
    doc["pose"]["covariance"] = [[0.09, 0.02, 0.001], [0.02, 0.04, 0.0], [0.001, 0.0, 0.0004]]
    meta = CaptureMeta.from_json(json.dumps(doc))
    cov = predicted_covariance_px2(meta)
    assert cov is not None
    k = meta.camera.intrinsics()
    nominal = frame_camera(meta)
    # The centre's ray from the estimated camera, met with the wall (x = 10 m).
    ray = nominal.rotation.T @ np.linalg.solve(k.matrix, np.array([k.cx, k.cy, 1.0]))
    rng = np.random.default_rng(7)
    sigma = np.zeros((5, 5))
    sigma[:3, :3] = doc["pose"]["covariance"]
    sigma[0, 0] += UNMODELLED_POSITION_SIGMA_M**2  # the GPS's multipath the EKF leaves out
    sigma[1, 1] += UNMODELLED_POSITION_SIGMA_M**2
    sigma[3, 3] = sigma[4, 4] = np.radians(PAN_TILT_SIGMA_DEG) ** 2
    draws = rng.multivariate_normal(np.zeros(5), sigma, 10_000)
    base = np.array([1.5, -2.0, 0.3, np.radians(35.0), np.radians(15.0)])
    moved = []
    for e in draws:
        q = base + e
        cam = camera_pose(*q, mount_height_m=0.6, mount_forward_m=0.2)
        r = cam.rotation.T @ np.linalg.solve(k.matrix, np.array([k.cx, k.cy, 1.0]))
        point = cam.centre + r * (10.0 - cam.centre[0]) / r[0]  # the drawn camera's centre
        px, _ = project(k, nominal, point[None])  # seen from the estimated camera
        moved.append(px[0] - [k.cx, k.cy])
    sample = np.cov(np.array(moved).T)
    assert ray[0] > 0
    np.testing.assert_allclose(cov, sample, rtol=0.05, atol=0.05 * np.abs(sample).max())
    assert predicted_covariance_px2(meta.model_copy(update={"geometry": "unknown"})) is None


def test_the_wall_canvas_maps_wall_points_seen_by_the_reference_to_their_metres() -> None:
    """frames.json's canvas: a wall point at s metres along, z up, seen in the reference's
    pixels, lands at u = (s + margin) / m, v = (height + margin − z) / m."""
    doc = meta_doc(0)
    doc["wall"] = {"id": 2, "start_m": [-10.0, 12.0], "end_m": [20.0, 12.0], "height_m": 10.0}
    doc["pose"]["x_m"], doc["pose"]["y_m"], doc["pose"]["yaw_rad"] = 2.0, 0.0, 0.0
    doc["ptz"] = {"pan_deg": 95.0, "tilt_deg": 10.0, "zoom": 0}
    doc["camera"] = {
        **Intrinsics.from_fov(60.0, 46.8, 640, 480).to_dict(),
        "mount_height_m": 0.6,
        "mount_forward_m": 0.2,
    }
    meta = CaptureMeta.from_json(json.dumps(doc))
    canvas = wall_canvas(meta)
    assert canvas is not None
    m, margin = canvas["m_per_px"], CANVAS_MARGIN_M
    # 12 m away with a 60° lens over 640 px: about 2.2 cm a pixel at the centre
    assert 0.015 < m < 0.03
    assert canvas["bounds_px"][2] == pytest.approx((30.0 + 2 * margin) / m, rel=1e-3)
    s, z = np.meshgrid(np.linspace(8, 16, 5), np.linspace(0.5, 6, 4))
    points = np.stack([-10.0 + s.ravel(), np.full(s.size, 12.0), z.ravel()], axis=1)
    px, depth = project(meta.camera.intrinsics(), frame_camera(meta), points)
    assert (depth > 0).all()
    h = np.asarray(canvas["from_reference"])
    uv = np.c_[px, np.ones(len(px))] @ h.T
    uv = uv[:, :2] / uv[:, 2:]
    assert np.allclose(uv[:, 0], (s.ravel() + margin) / m, atol=1e-6)
    assert np.allclose(uv[:, 1], (10.0 + margin - z.ravel()) / m, atol=1e-6)
    # A coarser scale where the wall would need more canvas than allowed.
    coarse = wall_canvas(meta, max_px=10_000)
    assert coarse is not None
    assert coarse["m_per_px"] > m
    assert coarse["bounds_px"][2] * coarse["bounds_px"][3] == pytest.approx(10_000, rel=1e-3)
    # Looking away from the wall, or without measured geometry: no canvas.
    doc["ptz"]["pan_deg"] = -95.0
    assert wall_canvas(CaptureMeta.from_json(json.dumps(doc))) is None
    assert wall_canvas(meta.model_copy(update={"geometry": "unknown"})) is None


# --------------------------------------------------------------------------- sd_notify


def test_sd_notify_sends_utf8_lines_to_the_socket_and_reads_the_watchdog_interval() -> None:
    folder = Path(tempfile.mkdtemp(prefix="fbn-"))
    path = folder / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sink:
        sink.bind(str(path))
        notifier = Notifier.from_env({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "3000000"})
        assert notifier.watchdog_period_s == 1.5
        assert notifier.notify(READY=1, STATUS="wall 3 ✓ — Ω")
        assert sink.recv(4096).decode("utf-8") == "READY=1\nSTATUS=wall 3 ✓ — Ω"
        notifier.close()
    name = f"fbtest-{os.getpid()}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sink:
        sink.bind("\0" + name)
        assert Notifier.from_env({"NOTIFY_SOCKET": "@" + name}).notify(WATCHDOG=1)
        assert sink.recv(4096) == b"WATCHDOG=1"
    other = Notifier.from_env(
        {"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000", "WATCHDOG_PID": "1"}
    )
    assert other.watchdog_period_s is None
    assert not Notifier.from_env({}).notify(READY=1)


# --------------------------------------------------------------------------- publisher + worker


class FakeClock:
    def __init__(self) -> None:
        self.now = 0

    def __call__(self) -> int:
        return self.now


def worker_config(store: Path, endpoint: str, **store_kw: Any) -> WorkerConfig:
    return WorkerConfig(
        zenoh=ZenohSection(listen=[endpoint]),
        store=StoreSection(dir=store, min_free_bytes=0, **store_kw),
        worker=WorkerSection(status_period_s=0.2),
    )


@contextlib.contextmanager
def robot(
    tmp: Path, endpoint: str, **capture_kw: Any
) -> Iterator[tuple[zenoh.Session, Spool, CaptureSection]]:
    with (
        open_session(ZenohSection(connect=[endpoint])) as session,
        Spool(
            tmp / "spool", robot_id="truck-1", max_bytes=10**9, min_free_bytes=0, first_seq=0
        ) as spool,
    ):
        yield session, spool, CaptureSection(**capture_kw)


@contextlib.contextmanager
def deaf_worker(endpoint: str) -> Iterator[tuple[zenoh.Session, queue.Queue[bytes]]]:
    """A session listening on ``endpoint`` that says a worker is present and hears every
    capture put, but acknowledges nothing unless told to (``session.put`` on the ack key)."""
    heard: queue.Queue[bytes] = queue.Queue()
    with open_session(ZenohSection(listen=[endpoint])) as deaf:
        token = deaf.liveliness().declare_token(KEYS.key("worker_alive", worker="deaf"))
        sub = deaf.declare_subscriber(
            KEYS.key("capture"), lambda s: heard.put(s.payload.to_bytes())
        )
        try:
            yield deaf, heard
        finally:
            sub.undeclare()
            token.undeclare()


async def write_frames(spool: Spool, n: int, publisher: Publisher) -> list[int]:
    seqs = []
    for _ in range(n):
        seq = spool.next_seq()
        await asyncio.to_thread(spool.write, small_jpeg(seq), make_meta(seq))
        publisher.wake()
        seqs.append(seq)
    return seqs


async def until(predicate: Any, what: str, timeout_s: float = 20.0) -> None:
    """Poll ``predicate`` (the publisher's health has no event to wait on) with a deadline."""
    try:
        async with asyncio.timeout(timeout_s):
            while not predicate():  # noqa: ASYNC110
                await asyncio.sleep(0.02)
    except TimeoutError:
        raise AssertionError(f"timed out waiting for {what}") from None


def test_frames_stream_to_the_worker_and_what_it_missed_while_away_is_resent(
    tmp_path: Path,
) -> None:
    endpoint = free_endpoint()

    async def scenario() -> None:
        with robot(tmp_path, endpoint, ack_timeout_s=5.0) as (session, spool, cfg):
            publisher = Publisher(session, spool, cfg, key_prefix=PREFIX)
            async with asyncio.TaskGroup() as tg:
                ready = asyncio.Event()
                first = tg.create_task(
                    Worker(worker_config(tmp_path / "store", endpoint), warm_pool=False).run(ready)
                )
                await ready.wait()
                started = asyncio.Event()
                sender = tg.create_task(publisher.run(started))
                await started.wait()
                await until(lambda: publisher.health().workers == 1, "the worker's token")
                seqs = await write_frames(spool, 20, publisher)
                await asyncio.wait_for(publisher.wait_acknowledged(seqs), 20)
                assert publisher.health().state == "ok"
                assert spool.pending() == []
                first.cancel()
                await until(lambda: publisher.health().state == "lost", "the worker gone")
                assert "no worker" in publisher.health().reason
                more = await write_frames(spool, 5, publisher)
                await asyncio.sleep(0.3)
                assert [e.seq for e in spool.pending()] == more  # kept while nobody stores them
                ready = asyncio.Event()
                second = tg.create_task(
                    Worker(worker_config(tmp_path / "store", endpoint), warm_pool=False).run(ready)
                )
                await asyncio.wait_for(publisher.wait_acknowledged(more), 20)
                assert publisher.counters.reconnects == 2
                assert publisher.counters.acked == 25
                second.cancel()
                sender.cancel()
        walls = read_walls(tmp_path / "store")
        assert [(w.wall_id, w.frames) for w in walls] == [(2, 25)]

    asyncio.run(scenario())


def test_unacknowledged_frames_are_resent_after_the_ack_timeout_and_malformed_acks_are_counted(
    tmp_path: Path,
) -> None:
    """A worker that hears but never acknowledges: the publisher resends once the (injected)
    clock passes ack_timeout_s, and its health says acknowledgements are overdue."""
    endpoint = free_endpoint()
    clock = FakeClock()

    async def scenario() -> None:
        with (
            deaf_worker(endpoint) as (deaf, heard),
            robot(tmp_path, endpoint, ack_timeout_s=2.0) as (session, spool, cfg),
        ):
            publisher = Publisher(session, spool, cfg, key_prefix=PREFIX, clock=clock)
            async with asyncio.TaskGroup() as tg:
                started = asyncio.Event()
                sender = tg.create_task(publisher.run(started))
                await started.wait()
                await until(lambda: publisher.health().workers == 1, "the token")
                await write_frames(spool, 3, publisher)
                for _ in range(3):
                    await asyncio.to_thread(heard.get, True, 10)
                # The publisher counts (and times) a batch once its puts' thread returns:
                # the worker may hear the last frame before that (CI: 2 of 3 counted).
                await until(lambda: publisher.counters.sent == 3, "3 frames sent")
                assert publisher.health().in_flight == 3
                assert publisher.health().state == "ok"
                assert publisher.counters.resent == 0
                clock.now += 2_100_000_000
                health = publisher.health()
                assert health.state == "degraded"
                assert "3 acknowledgement(s) overdue" in health.reason
                publisher.wake()
                for _ in range(3):
                    await asyncio.to_thread(heard.get, True, 10)
                await until(lambda: publisher.counters.resent >= 3, "the resends booked")
                assert publisher.counters.resent == 3
                states: queue.Queue[bytes] = queue.Queue()
                state_sub = deaf.declare_subscriber(
                    KEYS.key("state", robot="truck-1"),
                    lambda s: states.put(s.payload.to_bytes()),
                )
                got = b""
                for _ in range(100):  # until the subscription has propagated
                    publisher.publish_state({"mission": "scanning", "wall": 3})
                    with contextlib.suppress(queue.Empty):
                        got = await asyncio.to_thread(states.get, True, 0.05)
                        break
                assert json.loads(got) == {"mission": "scanning", "wall": 3}
                state_sub.undeclare()
                deaf.put(KEYS.key("ack", robot="truck-1"), b"not an ack")
                bogus = Ack(
                    worker_id="w",
                    robot_id="truck-2",
                    items=({"seq": 0, "kind": "capture", "status": "stored"},),
                )  # type: ignore[arg-type]
                deaf.put(KEYS.key("ack", robot="truck-1"), bogus.to_json())
                await until(
                    lambda: publisher.counters.acks_malformed == 2, "malformed acks counted"
                )
                assert len(spool.pending()) == 3  # an ack for another robot deletes nothing
                sender.cancel()

    asyncio.run(scenario())


class HeldPublisher(Publisher):
    """A publisher whose put thread, once ``hold`` is set, waits for ``release`` after putting:
    what a slow link does to the thread while the worker's acknowledgement races it."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.hold = threading.Event()
        self.holding = threading.Event()
        self.release = threading.Event()

    def _put_batch(self, batch: Any, capture_pub: Any, pass_pub: Any) -> Any:
        sent = super()._put_batch(batch, capture_pub, pass_pub)
        if self.hold.is_set():
            self.holding.set()
            self.release.wait(10)
        return sent


@pytest.mark.parametrize("held", ["first put", "resend"])
def test_an_ack_that_arrives_while_its_put_is_still_returning_ends_the_flight(
    tmp_path: Path, held: str
) -> None:
    """The worker stores and acknowledges frames before the put's thread returns: nothing may
    stay booked in flight (a lost window slot and 'acknowledgements overdue' for good)."""
    endpoint = free_endpoint()
    clock = FakeClock()

    async def scenario() -> None:
        with (
            deaf_worker(endpoint) as (deaf, heard),
            robot(tmp_path, endpoint, ack_timeout_s=2.0, max_in_flight=3) as (
                session,
                spool,
                cfg,
            ),
        ):
            publisher = HeldPublisher(session, spool, cfg, key_prefix=PREFIX, clock=clock)
            # Spooled before the publisher starts: its first put is of all three.
            seqs = await write_frames(spool, 3, publisher)
            if held == "first put":
                publisher.hold.set()
            async with asyncio.TaskGroup() as tg:
                started = asyncio.Event()
                sender = tg.create_task(publisher.run(started))
                await started.wait()
                for _ in range(3):
                    await asyncio.to_thread(heard.get, True, 10)
                if held == "resend":
                    await until(lambda: publisher.counters.sent == 3, "the first puts booked")
                    publisher.hold.set()
                    clock.now += 2_100_000_000
                    publisher.wake()
                    for _ in range(3):
                        await asyncio.to_thread(heard.get, True, 10)
                assert await asyncio.to_thread(publisher.holding.wait, 10)
                stored = Ack(
                    worker_id="deaf",
                    robot_id="truck-1",
                    items=tuple(AckItem(seq=s, kind="capture", status="stored") for s in seqs),
                )
                deaf.put(KEYS.key("ack", robot="truck-1"), stored.to_json())
                await until(lambda: publisher.counters.acked == 3, "the ack applied")
                publisher.hold.clear()
                publisher.release.set()
                counted = "sent" if held == "first put" else "resent"
                await until(lambda: getattr(publisher.counters, counted) == 3, "the puts counted")
                health = publisher.health()
                assert health.in_flight == 0
                clock.now += 10_000_000_000
                assert publisher.health().state == "ok", publisher.health().reason
                # The whole window is free: three more frames go at once.
                more = await write_frames(spool, 3, publisher)
                for _ in range(3):
                    await asyncio.to_thread(heard.get, True, 10)
                await until(lambda: publisher.health().in_flight == 3, "3 more in flight")
                assert {e.seq for e in spool.pending()} == set(more)
                sender.cancel()

    asyncio.run(scenario())


def test_a_mosaic_left_building_by_a_dead_worker_is_resumed_published_and_answered(
    tmp_path: Path,
) -> None:
    seq = render_sequence(SequenceSpec(width=240, height=160, n_frames=9, seed=1))
    write_sequence(seq, tmp_path / "seq")
    doc = json.loads((tmp_path / "seq" / "frames" / "frames.json").read_text())
    images = [(tmp_path / "seq" / "frames" / e["file"]).read_bytes() for e in doc["frames"]]
    templates = capture_templates(
        doc, images, robot_id="truck-1", wall_id=4, camera=CameraSection()
    )
    store = open_store(tmp_path / "store")
    items = []
    for s, (image, template) in enumerate(zip(images, templates, strict=True)):
        meta = CaptureMeta.from_json(
            json.dumps({**template, "seq": s, "t_mono_ns": 0, "t_utc_s": 0.0})
        )
        items.append(Incoming("capture", CAPTURE_KEY, encode_capture(meta, image)))
    items.append(pass_event(100, tuple(range(len(images))), wall=4))
    assert store.ingest(items).ready == [("truck-1", 100)]
    store.set_state(("truck-1", 100), "building")  # … and then the worker was killed
    store.close()
    endpoint = free_endpoint()
    reports: queue.Queue[bytes] = queue.Queue()

    async def scenario() -> None:
        with open_session(ZenohSection(connect=[endpoint])) as client:
            async with asyncio.TaskGroup() as tg:
                sub = client.declare_subscriber(
                    KEYS.key("mosaic"), lambda s: reports.put(s.payload.to_bytes())
                )
                ready = asyncio.Event()
                task = tg.create_task(
                    Worker(worker_config(tmp_path / "store", endpoint)).run(ready)
                )
                await ready.wait()
                report = MosaicReport.from_json(await asyncio.to_thread(reports.get, True, 120))
                assert report.state == "done"
                assert report.wall_id == 4
                assert report.frames_used >= 8
                assert report.metadata_error_px is not None
                assert report.metadata_error_px < 1.0
                replies = await asyncio.to_thread(
                    lambda: list(
                        client.get(KEYS.key("wall_status", robot="truck-1", wall=4), timeout=10)
                    )
                )
                status = WallStatus.from_json(replies[0].ok.payload.to_bytes())
                assert status.frames == 9
                assert status.mosaic.state == "done"
                assert status.mosaic.pass_seq == 100
                png = await asyncio.to_thread(
                    lambda: list(
                        client.get(KEYS.key("wall_mosaic", robot="*", wall="*"), timeout=10)
                    )
                )
                assert png[0].ok.payload.to_bytes().startswith(b"\x89PNG")
                missing = await asyncio.to_thread(
                    lambda: list(
                        client.get(KEYS.key("wall_mosaic", robot="truck-1", wall=7), timeout=10)
                    )
                )
                assert "no mosaic built" in missing[0].err.payload.to_string()
                info = await asyncio.to_thread(
                    lambda: list(
                        client.get(KEYS.key("worker_status", worker="worker-0"), timeout=10)
                    )
                )
                worker_status = WorkerStatus.from_json(info[0].ok.payload.to_bytes())
                assert worker_status.frames_stored == 9
                assert worker_status.mosaics == {"done": 1}
                sub.undeclare()
                task.cancel()

    asyncio.run(scenario())
    mosaic_dir = Path(read_walls(tmp_path / "store")[0].mosaic.dir or "")
    assert (mosaic_dir / "mosaic.png").is_file()
    assert not (mosaic_dir.parent / "mosaic.partial").exists()
    frames_json = json.loads((mosaic_dir.parent / "frames" / "frames.json").read_text())
    assert frames_json["reference"] == math.ceil(9 / 2) - 1
    truth = np.array(doc["frames"][3]["to_reference"])
    assert np.allclose(frames_json["frames"][3]["to_reference"], truth, atol=1e-6)
    assert all(  # each prediction with its covariance (px²) from the pose's
        np.linalg.eigvalsh(np.array(f["to_reference_cov_px2"])).min() > 0
        for f in frames_json["frames"]
    )
    summary = json.loads((mosaic_dir / "mosaic.json").read_text())
    errors = [
        f["metadata_error_px"] for f in summary["frames"] if f["metadata_error_px"] is not None
    ]
    assert len(errors) >= 8
    assert float(np.median(errors)) < 1.0
    # The worker's mosaic says which pixels were invented, as the CLI's does.
    for name in ("provenance.png", "provenance_codes.png", "confidence.png"):
        assert (mosaic_dir / name).is_file()
    classes = summary["provenance"]["classes"]
    assert sum(c["px"] for c in classes.values()) == (
        summary["canvas"]["width"] * summary["canvas"]["height"]
    )


@pytest.mark.parametrize("bad", [b"", b"\x00" * 40, b"FBCF" + b"\x01" * 60])
def test_pass_complete_and_ack_parsers_refuse_garbage_with_a_message_error(bad: bytes) -> None:
    from facadebot.capture.message import MessageError

    for parse in (PassComplete.from_json, Ack.from_json, WallStatus.from_json):
        with pytest.raises(MessageError):
            parse(bad)


def test_sd_notify_never_blocks_when_nobody_reads_the_socket() -> None:
    folder = Path(tempfile.mkdtemp(prefix="fbn-"))
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sink:
        sink.bind(str(folder / "notify"))
        notifier = Notifier(str(folder / "notify"))
        sent = [notifier.notify(STATUS=f"tick {k}") for k in range(200)]
        assert sent[0]
        assert not sent[-1]
        assert notifier.dropped == sent.count(False) > 0
        assert sink.recv(4096) == b"STATUS=tick 0"
        notifier.close()


def test_the_watchdog_is_fed_only_while_the_worker_is_healthy(tmp_path: Path) -> None:
    """WATCHDOG=1 comes from the status loop after its health check, never from a bare timer:
    a broken mosaic pool (or a stuck store batch, or a job past its timeout) stops it."""
    folder = Path(tempfile.mkdtemp(prefix="fbn-"))
    endpoint = free_endpoint()

    async def scenario(sink: socket.socket) -> None:
        notifier = Notifier(str(folder / "notify"), watchdog_usec=100_000)
        worker = Worker(
            worker_config(tmp_path / "store", endpoint), notifier=notifier, warm_pool=False
        )

        async def messages(n: int) -> list[str]:
            return [(await asyncio.to_thread(sink.recv, 4096)).decode() for _ in range(n)]

        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(worker.run())
            first = await messages(3)
            assert first[0].startswith("READY=1")
            assert "WATCHDOG=1" in first[-1]
            worker._pool_error = "the mosaic pool does not start: test"
            await messages(2)  # one may have been sent before the problem appeared
            sick = await messages(3)
            assert all("WATCHDOG=1" not in m and "STATUS=" in m for m in sick)
            assert worker.health_problem() == "the mosaic pool does not start: test"
            worker._pool_error = None
            worker._busy_since = 0.0  # a store batch "running" since the clock's epoch
            assert "store batch" in (worker.health_problem() or "")
            worker._busy_since = None
            await messages(1)
            assert "WATCHDOG=1" in (await messages(1))[0]
            task.cancel()
        assert (await messages(1))[0] == "STOPPING=1"

    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sink:
        sink.bind(str(folder / "notify"))
        sink.settimeout(20)
        asyncio.run(scenario(sink))
