"""The offboard worker process: capture subscriber, durable store, mosaic jobs, queries.

:class:`Worker` wires the library parts to one zenoh session and one asyncio loop:

- captures (``P/*/capture``) and pass-complete events (``P/*/pass``) are handed off from
  zenoh's threads into bounded queues (:mod:`facadebot.capture.handoff`); the store task
  takes them in batches, stores each batch with one group commit in a thread
  (:meth:`Store.ingest`) and only then publishes the acknowledgements (``P/R/ack``);
- a pass whose frames are all stored is queued for its mosaic; the mosaic task runs at most
  ``[worker] processes`` jobs at once in a process pool (forkserver: never a fork of this
  threaded process), the queued pass with the most frames first (the longest job first: a
  robot ends its scan with most walls complete at once, and the last mosaic is done soonest
  when the longest starts first), records each state in the store, and publishes a
  :class:`MosaicReport` on ``P/R/mosaic/WALL``; mosaics queued or building when the worker
  stopped are resumed when it starts;
- queryables answer ``P/R/wall/WALL/status``, ``P/R/wall/WALL/mosaic`` (mosaic.png) and
  ``P/worker/W/status``; the status is also published every ``status_period_s``;
- a liveliness token ``P/worker/W/alive``, declared once everything above is in place, tells
  robots to (re)send what they have not had acknowledged;
- sd_notify: READY=1 once the store and session are open and subscribed; STATUS= with the
  counts; WATCHDOG=1 only while the loop turns, no store batch is stuck and the pool is
  usable with no job past ``mosaic_timeout_s``.

Which walls a worker stores and builds: ``[shard]`` (wall id modulo count); the others'
captures are ignored, unacknowledged, for their own worker.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import multiprocessing
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import zenoh

from facadebot.capture.handoff import Handoff
from facadebot.capture.keys import SPECS, KeySpace
from facadebot.capture.message import Ack, AckItem, MosaicReport, WallStatus, WorkerStatus
from facadebot.capture.session import close_session, open_session
from facadebot.config.schema import WorkerConfig
from facadebot.errors import RetryLaterError
from facadebot.mosaic.parallel import share_cores

from .jobs import MosaicJob, build_pass_mosaic
from .notify import Notifier
from .store import Incoming, PassKey, Store

log = logging.getLogger(__name__)

PASS_QUEUE = 256
QUERY_QUEUE = 64
ACK_CHUNK = 4096
STORE_STALL_S = 120.0
"""A store batch taking longer than this is wedged (a hung disk): the watchdog stops."""


def next_pass(ready: dict[PassKey, int]) -> PassKey:
    """The queued pass to build next: the one with the most frames (the longest job first),
    of those the oldest."""
    return max(ready, key=lambda k: (ready[k], -k[1], k[0]))


def _pool_ping() -> int:
    """A no-op job: the pool starts its process (and imports the mosaic code) before a pass."""
    return 0


class Worker:
    """One worker process's state and tasks (module docstring)."""

    def __init__(
        self, config: WorkerConfig, *, notifier: Notifier | None = None, warm_pool: bool = True
    ) -> None:
        """``warm_pool``: start the mosaic pool's process at once (the first mosaic then does
        not wait ~1 s for it); tests that build no mosaic turn it off."""
        self.config = config
        self.warm_pool = warm_pool
        self.keys = KeySpace(config.zenoh.key_prefix)
        self.worker_id = config.worker.id
        self.notifier = notifier or Notifier(None)
        self.counters: collections.Counter[str] = collections.Counter()
        self.store: Store | None = None
        self.session: zenoh.Session | None = None
        self._pool: ProcessPoolExecutor | None = None
        self._pool_error: str | None = None
        self._ready: dict[PassKey, int] = {}
        """Passes queued for their mosaic, with their frame counts."""
        self._running: dict[PassKey, float] = {}
        self._busy_since: float | None = None
        self._arrived = asyncio.Event()
        self._mosaic_wake = asyncio.Event()
        self._handoffs: list[Handoff[Any]] = []

    # ------------------------------------------------------------------ process lifetime

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Serve until cancelled (the CLI cancels on SIGTERM/SIGINT)."""
        cfg = self.config
        loop = asyncio.get_running_loop()
        store = await asyncio.to_thread(
            Store,
            cfg.store,
            shard=cfg.shard,
            worker_id=self.worker_id,
            key_prefix=cfg.zenoh.key_prefix,
        )
        self.store = store
        declared: list[Any] = []
        try:
            try:
                session = await asyncio.to_thread(open_session, cfg.zenoh)
            except zenoh.ZError as err:
                raise RetryLaterError(f"cannot open the zenoh session: {err}") from err
            self.session = session
            self._pool = self._make_pool()
            captures: Handoff[Incoming] = Handoff(
                loop, cfg.worker.queue_frames, "capture", on_item=self._arrived.set
            )
            passes: Handoff[Incoming] = Handoff(
                loop, PASS_QUEUE, "pass-complete", on_item=self._arrived.set
            )
            queries: Handoff[tuple[str, zenoh.Query]] = Handoff(loop, QUERY_QUEUE, "query")
            self._handoffs = [captures, passes, queries]
            declared.append(
                session.declare_subscriber(
                    self.keys.key("capture"),
                    lambda s: captures.offer(
                        Incoming("capture", str(s.key_expr), s.payload.to_bytes())
                    ),
                )
            )
            declared.append(
                session.declare_subscriber(
                    self.keys.key("pass"),
                    lambda s: passes.offer(Incoming("pass", str(s.key_expr), s.payload.to_bytes())),
                )
            )
            for name, key_expr in (
                ("wall_status", self.keys.key("wall_status")),
                ("wall_mosaic", self.keys.key("wall_mosaic")),
                ("worker_status", self.keys.key("worker_status", worker=self.worker_id)),
            ):
                declared.append(session.declare_queryable(key_expr, _hand_off_query(queries, name)))
            resumed = await asyncio.to_thread(store.resumable)
            for pass_key, frames in (await asyncio.to_thread(store.frame_counts, resumed)).items():
                log.info("resuming the mosaic of pass %s/%d", *pass_key)
                self._ready[pass_key] = frames
            declared.append(
                session.liveliness().declare_token(
                    self.keys.key("worker_alive", worker=self.worker_id)
                )
            )
            self.notifier.notify(READY=1, STATUS=self._status_line(await self._status()))
            log.info(
                "worker %s ready: store %s (%d frames), shard %d/%d, listening %s, connecting %s",
                self.worker_id,
                store.dir,
                store.frames_stored,
                cfg.shard.index,
                cfg.shard.count,
                cfg.zenoh.listen,
                cfg.zenoh.connect,
            )
            if started is not None:
                started.set()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._store_loop(captures, passes), name="store")
                tg.create_task(self._mosaic_loop(), name="mosaics")
                tg.create_task(self._query_loop(queries), name="queries")
                tg.create_task(self._status_loop(), name="status")
                if self.warm_pool:
                    tg.create_task(self._warm_pool(), name="pool warm-up")
        finally:
            self.notifier.notify(STOPPING=1)
            for item in reversed(declared):
                with contextlib.suppress(zenoh.ZError):
                    item.undeclare()
            if self.session is not None:
                close_session(self.session)
            self._stop_pool()
            store.close()

    def _make_pool(self) -> ProcessPoolExecutor:
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(["facadebot.worker.jobs"])
        processes = self.config.worker.processes
        return ProcessPoolExecutor(
            max_workers=processes,
            mp_context=context,
            initializer=share_cores,  # each process its share of the cores
            initargs=(processes,),
        )

    def _stop_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        # A running mosaic would otherwise finish first; it is resumed after a restart.
        for process in list(getattr(pool, "_processes", {}).values()):
            with contextlib.suppress(OSError):
                process.terminate()
        pool.shutdown(wait=False, cancel_futures=True)

    async def _warm_pool(self) -> None:
        pool = self._pool
        if pool is None:
            return
        try:
            await asyncio.get_running_loop().run_in_executor(pool, _pool_ping)
        except BrokenProcessPool as err:
            self._pool_error = f"the mosaic pool does not start: {err}"
            log.error("%s", self._pool_error)

    # ------------------------------------------------------------------ storing

    async def _store_loop(self, captures: Handoff[Incoming], passes: Handoff[Incoming]) -> None:
        store = self.store
        assert store is not None
        batch = self.config.worker.batch_frames
        while True:
            await self._arrived.wait()
            self._arrived.clear()
            while True:
                # Captures first, then passes: a pass that arrives with its last frames
                # finds them stored in the same batch.
                items = captures.take(batch) + passes.take(PASS_QUEUE)
                if not items:
                    break
                self._busy_since = time.monotonic()
                try:
                    result = await asyncio.to_thread(store.ingest, items)
                finally:
                    self._busy_since = None
                log.debug(
                    "stored a batch of %d message(s): %d acknowledgement item(s), %d pass(es) ready",
                    len(items),
                    sum(len(a) for a in result.acks.values()),
                    len(result.ready),
                )
                if result.acks:
                    sent, failed = await asyncio.to_thread(self._send_acks, result.acks)
                    self.counters["acks_sent"] += sent
                    self.counters["ack_errors"] += failed
                if result.ready:
                    self._ready.update(await asyncio.to_thread(store.frame_counts, result.ready))
                    self._mosaic_wake.set()

    def _send_acks(self, acks: dict[str, list[AckItem]]) -> tuple[int, int]:
        """Put the acknowledgements (in a thread); (messages sent, failed)."""
        session = self.session
        assert session is not None
        spec = SPECS["ack"]
        sent = failed = 0
        for robot, items in acks.items():
            for start in range(0, len(items), ACK_CHUNK):
                ack = Ack(
                    worker_id=self.worker_id,
                    robot_id=robot,
                    items=tuple(items[start : start + ACK_CHUNK]),
                )
                try:
                    session.put(
                        self.keys.key("ack", robot=robot),
                        ack.to_json(),
                        congestion_control=spec.congestion,
                        priority=spec.priority,
                    )
                    sent += 1
                except zenoh.ZError as err:
                    # The robot resends what it does not hear acknowledged; nothing is lost.
                    failed += 1
                    log.warning("acknowledgement to %s not sent: %s", robot, err)
        return sent, failed

    # ------------------------------------------------------------------ mosaics

    async def _mosaic_loop(self) -> None:
        async with asyncio.TaskGroup() as tg:
            while True:
                self._mosaic_wake.clear()
                while self._ready and len(self._running) < self.config.worker.processes:
                    key = next_pass(self._ready)
                    del self._ready[key]
                    self._running[key] = time.monotonic()
                    tg.create_task(self._build(key), name=f"mosaic {key[0]}/{key[1]}")
                await self._mosaic_wake.wait()

    async def _build(self, key: PassKey) -> None:
        store, loop = self.store, asyncio.get_running_loop()
        assert store is not None
        robot, pass_seq = key
        wall = -1
        try:
            wall, frames, folder = await asyncio.to_thread(store.pass_job, key)
            await asyncio.to_thread(store.set_state, key, "building")
            job = MosaicJob(
                robot=robot,
                wall=wall,
                pass_seq=pass_seq,
                frames=frames,
                folder=str(folder),
                mosaic=self.config.mosaic.model_dump(),
            )
            log.info(
                "building the mosaic of %s wall %d (pass %d, %d frames)",
                robot,
                wall,
                pass_seq,
                len(frames),
            )
            pool = self._pool
            if pool is None:
                raise RetryLaterError("no mosaic pool")
            try:
                summary = await loop.run_in_executor(pool, build_pass_mosaic, job)
            except BrokenProcessPool as err:
                self._replace_pool()
                raise RetryLaterError(f"the mosaic process died ({err})") from err
            report = MosaicReport(
                robot_id=robot, wall_id=wall, pass_seq=pass_seq, state="done", **summary
            )
            await asyncio.to_thread(store.set_state, key, "done", dir=summary["dir"])
            self.counters["mosaics_done"] += 1
            log.info(
                "mosaic of %s wall %d done in %.1f s: %s (%d frames, %d dropped)",
                robot,
                wall,
                summary["build_s"],
                summary["dir"],
                summary["frames_used"],
                summary["frames_dropped"],
            )
        except asyncio.CancelledError:
            raise
        except Exception as err:  # a job's failure is the wall's, never the worker's
            detail = f"{type(err).__name__}: {err}"[:1000]
            log.error("mosaic of %s wall %d (pass %d) failed: %s", robot, wall, pass_seq, detail)
            self.counters["mosaics_failed"] += 1
            await asyncio.to_thread(store.set_state, key, "failed", detail=detail)
            report = MosaicReport(
                robot_id=robot,
                wall_id=max(wall, 0),
                pass_seq=pass_seq,
                state="failed",
                dir=None,
                detail=detail,
            )
        finally:
            self._running.pop(key, None)
            self._mosaic_wake.set()
        self._publish(
            self.keys.key("mosaic", robot=robot, wall=report.wall_id), report.to_json(), "mosaic"
        )

    def _replace_pool(self) -> None:
        self._stop_pool()
        try:
            self._pool = self._make_pool()
            self._pool_error = None
        except OSError as err:
            self._pool_error = f"cannot restart the mosaic pool: {err}"
            log.error("%s", self._pool_error)

    def _publish(self, key: str, payload: bytes, spec_name: str) -> None:
        session = self.session
        if session is None:
            return
        spec = SPECS[spec_name]
        try:
            session.put(key, payload, congestion_control=spec.congestion, priority=spec.priority)
        except zenoh.ZError as err:
            log.warning("%s not published: %s", key, err)

    # ------------------------------------------------------------------ queries and status

    async def _query_loop(self, queries: Handoff[tuple[str, zenoh.Query]]) -> None:
        while True:
            kind, query = await queries.queue.get()
            self.counters["queries"] += 1
            try:
                with query:
                    await self._answer(kind, query)
            except zenoh.ZError as err:
                log.warning("query %s not answered: %s", query.selector, err)

    async def _answer(self, kind: str, query: zenoh.Query) -> None:
        store = self.store
        assert store is not None
        if kind == "worker_status":
            status = await self._status()
            query.reply(self.keys.key("worker_status", worker=self.worker_id), status.to_json())
            return
        walls: list[WallStatus] = await asyncio.to_thread(store.walls)
        answered = 0
        for wall in walls:
            key = self.keys.key(kind, robot=wall.robot_id, wall=wall.wall_id)
            if not query.key_expr.intersects(key):
                continue
            if kind == "wall_status":
                query.reply(key, wall.to_json(), encoding=zenoh.Encoding.APPLICATION_JSON)
                answered += 1
            elif wall.mosaic.state == "done" and wall.mosaic.dir:
                png = await asyncio.to_thread(_read_or_none, Path(wall.mosaic.dir) / "mosaic.png")
                if png is not None:
                    query.reply(key, png, encoding=zenoh.Encoding.IMAGE_PNG)
                    answered += 1
        fields = self.keys.parse(kind, str(query.key_expr))
        if not answered and fields is not None and "*" not in str(query.key_expr):
            wall_id = int(fields["wall"]) if fields["wall"].isdigit() else -1
            if wall_id >= 0 and wall_id % self.config.shard.count == self.config.shard.index:
                what = "frames or passes" if kind == "wall_status" else "mosaic built"
                query.reply_err(f"no {what} for {fields['robot']}/{fields['wall']}".encode())

    async def _status(self) -> WorkerStatus:
        """The worker's status: the store's part read in a thread (under its lock), the
        loop's own counters read here, on the loop that alone changes them."""
        store = self.store
        assert store is not None
        counters = collections.Counter(self.counters)
        for handoff in self._handoffs:
            counters[f"dropped_{handoff.name.replace('-', '_')}"] = handoff.dropped
        depth = sum(h.queue.qsize() for h in self._handoffs)
        stored, frames, nbytes, full, states = await asyncio.to_thread(store.snapshot)
        counters.update(stored)
        return WorkerStatus(
            worker_id=self.worker_id,
            shard_index=self.config.shard.index,
            shard_count=self.config.shard.count,
            frames_stored=frames,
            store_bytes=nbytes,
            store_full=full,
            queue_depth=depth,
            counters=dict(counters),
            mosaics=states,
        )

    @staticmethod
    def _status_line(status: WorkerStatus) -> str:
        mosaics = ", ".join(f"{n} {s}" for s, n in sorted(status.mosaics.items())) or "none"
        line = (
            f"{status.frames_stored} frames ({status.store_bytes / 1e6:.1f} MB) stored; "
            f"queue {status.queue_depth}; rejected {status.counters.get('rejected', 0)}; "
            f"mosaics: {mosaics}"
        )
        return f"STORE FULL ({status.store_full}); {line}" if status.store_full else line

    def health_problem(self) -> str | None:
        """Why the watchdog must not be fed now; None while healthy."""
        now = time.monotonic()
        if self._busy_since is not None and now - self._busy_since > STORE_STALL_S:
            return f"a store batch has been running for {now - self._busy_since:.0f} s"
        if self._pool_error is not None:
            return self._pool_error
        limit = self.config.worker.mosaic_timeout_s
        for (robot, seq), started in self._running.items():
            if now - started > limit:
                return f"the mosaic of pass {robot}/{seq} has run past {limit:.0f} s"
        return None

    async def _status_loop(self) -> None:
        period = self.config.worker.status_period_s
        watchdog = self.notifier.watchdog_period_s
        tick = min(period, watchdog) if watchdog else period
        last_published = -float("inf")
        last_problem: str | None = None
        while True:
            status = await self._status()
            problem = self.health_problem()
            if problem != last_problem:
                if problem is not None:
                    log.error("unhealthy, the watchdog is no longer fed: %s", problem)
                last_problem = problem
            fields: dict[str, str | int] = {"STATUS": self._status_line(status)}
            if problem is None:
                fields["WATCHDOG"] = 1
            self.notifier.notify(**fields)
            now = time.monotonic()
            if now - last_published >= period:
                self._publish(
                    self.keys.key("worker_status", worker=self.worker_id),
                    status.to_json(),
                    "worker_status",
                )
                last_published = now
            await asyncio.sleep(tick)


def _hand_off_query(
    queries: Handoff[tuple[str, zenoh.Query]], name: str
) -> Callable[[zenoh.Query], None]:
    """A queryable's callback: hand the query, tagged ``name``, to the loop."""

    def offer(query: zenoh.Query) -> None:
        queries.offer((name, query))

    return offer


def _read_or_none(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None


__all__ = ["Worker"]
