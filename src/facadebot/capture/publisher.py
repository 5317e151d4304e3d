"""The onboard publisher: streams the spool to the workers until each item is acknowledged.

:class:`Publisher` runs inside the daemon's TaskGroup (``await publisher.run(started)``) on a
zenoh session the daemon opened. It sends from the :class:`~facadebot.capture.spool.Spool`,
never from memory, so what it sends is what survives a crash:

- new captures and pass-complete events, in sequence order, at most ``[capture]
  max_in_flight`` unacknowledged at a time (``wake()`` after a write makes it look at once);
- again, whatever is not acknowledged ``ack_timeout_s`` after it was sent (zenoh's ``put``
  never fails during an outage — the sample just vanishes — so only an acknowledgement
  proves delivery);
- again, everything unacknowledged when a worker appears (its liveliness token: a worker
  started, restarted, or came back after the link was down);
- not at all while no worker is present (the sends would vanish);
- again after ``resend_interval_s``, what a worker refused (its store full) or rejected.

A ``stored`` acknowledgement deletes the item from the spool (:meth:`Spool.ack`); that is
the only way anything leaves it. Acknowledgements and liveliness changes arrive on zenoh
threads and are handed to the loop through bounded queues (:mod:`.handoff`).

:meth:`Publisher.health` is ``lost`` while no worker is present, ``degraded`` while
acknowledgements are overdue, a worker refuses frames or the spool is full, else ``ok``;
its ``reason`` says which. Spool reads and zenoh puts run in a worker thread (a put with
congestion control BLOCK can wait on a slow link); everything else runs on the loop.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from facadebot import timebase
from facadebot.config.schema import CaptureSection

from .handoff import Handoff
from .keys import SPECS, KeySpace
from .message import Ack, MessageError
from .spool import Spool, SpoolEntry, SpoolStats

log = logging.getLogger(__name__)

HealthState = Literal["ok", "degraded", "lost"]
SEND_BATCH = 64
"""Items read and put per hop to the sending thread."""
ACK_QUEUE = 1024
PRESENCE_QUEUE = 1024


@dataclass(frozen=True)
class PublisherHealth:
    """The stream's health for the daemon (failsafe, GCS status, sd_notify STATUS=)."""

    state: HealthState
    reason: str
    """Empty when ok; else each problem, separated by '; '."""
    workers: int
    in_flight: int
    overdue: int
    spool: SpoolStats


@dataclass
class PublisherCounters:
    sent: int = 0
    """Items put for the first time."""
    resent: int = 0
    acked: int = 0
    """Items a worker stored (deleted from the spool)."""
    refused: int = 0
    rejected: int = 0
    acks_malformed: int = 0
    acks_dropped: int = 0
    reconnects: int = 0
    """Times a worker (re)appeared."""
    send_errors: int = 0


@dataclass
class _InFlight:
    first_ns: int
    sent_ns: int
    attempts: int
    hold_until_ns: int = 0
    hold_reason: str = ""


class Publisher:
    """Streams ``spool`` on ``session`` under ``key_prefix`` (module docstring)."""

    def __init__(
        self,
        session: zenoh.Session,
        spool: Spool,
        config: CaptureSection,
        *,
        key_prefix: str,
        clock: Callable[[], int] = timebase.monotonic_ns,
    ) -> None:
        if spool.robot_id != config.robot_id:
            raise ValueError(
                f"spool of robot {spool.robot_id!r}, capture config of {config.robot_id!r}"
            )
        self.session = session
        self.spool = spool
        self.config = config
        self.keys = KeySpace(key_prefix)
        self.robot_id = config.robot_id
        self.counters = PublisherCounters()
        self._clock = clock
        self._timeout_ns = int(config.ack_timeout_s * 1e9)
        self._hold_ns = int(config.resend_interval_s * 1e9)
        self._in_flight: dict[int, _InFlight] = {}
        self._workers: set[str] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._wake = asyncio.Event()
        self._acked = asyncio.Event()
        self._acks: Handoff[bytes] | None = None

    # ------------------------------------------------------------------ the daemon's API

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Stream until cancelled; ``started`` is set once the subscriptions are declared."""
        loop = asyncio.get_running_loop()
        self._loop, self._loop_thread = loop, threading.get_ident()
        acks: Handoff[bytes] = Handoff(loop, ACK_QUEUE, "acknowledgement")
        presence: Handoff[tuple[str, bool]] = Handoff(loop, PRESENCE_QUEUE, "worker liveliness")
        self._acks = acks
        rid = self.robot_id
        declared: list[Any] = []
        try:
            capture_pub = self.keys.publisher(self.session, "capture", robot=rid)
            declared.append(capture_pub)
            pass_pub = self.keys.publisher(self.session, "pass", robot=rid)
            declared.append(pass_pub)
            declared.append(
                self.session.declare_subscriber(
                    self.keys.key("ack", robot=rid), lambda s: acks.offer(s.payload.to_bytes())
                )
            )
            declared.append(
                self.session.liveliness().declare_subscriber(
                    self.keys.key("worker_alive"),
                    lambda s: presence.offer((str(s.key_expr), s.kind == zenoh.SampleKind.PUT)),
                    history=True,
                )
            )
            if started is not None:
                started.set()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._ack_loop(acks), name="capture acks")
                tg.create_task(self._presence_loop(presence), name="worker presence")
                tg.create_task(self._send_loop(capture_pub, pass_pub), name="capture send")
        finally:
            for item in reversed(declared):
                with contextlib.suppress(zenoh.ZError):
                    item.undeclare()

    def wake(self) -> None:
        """Look at the spool now (call after :meth:`Spool.write`); safe from any thread."""
        loop = self._loop
        if loop is None:
            return  # not running yet: run() starts by looking at the spool
        if threading.get_ident() == self._loop_thread:
            self._wake.set()
        else:
            with contextlib.suppress(RuntimeError):  # the loop closed: shutting down
                loop.call_soon_threadsafe(self._wake.set)

    def publish_state(self, state: Mapping[str, Any]) -> None:
        """Put the robot's state (JSON-able) on its state key: latest value only, dropped
        rather than queued behind captures on a slow link."""
        spec = SPECS["state"]
        self.session.put(
            self.keys.key("state", robot=self.robot_id),
            json.dumps(state, separators=(",", ":"), default=str).encode(),
            congestion_control=spec.congestion,
            priority=spec.priority,
            express=spec.express,
        )

    def health(self) -> PublisherHealth:
        """ok / degraded / lost with the reason (module docstring)."""
        now = self._clock()
        stats = self.spool.stats()
        problems: list[str] = []
        state: HealthState = "ok"
        if not self._workers:
            state = "lost"
            problems.append(f"no worker present (no token under {self.keys.key('worker_alive')})")
        overdue = [f for f in self._in_flight.values() if now - f.first_ns >= self._timeout_ns]
        unheld = [f for f in overdue if f.hold_until_ns <= now]
        if unheld:
            oldest = max(now - f.first_ns for f in unheld) / 1e9
            problems.append(f"{len(unheld)} acknowledgement(s) overdue (oldest {oldest:.1f} s)")
        held = [f for f in self._in_flight.values() if f.hold_until_ns > now]
        if held:
            problems.append(f"worker refused {len(held)} item(s): {held[0].hold_reason}")
        if stats.full is not None:
            problems.append(stats.full)
        if problems and state == "ok":
            state = "degraded"
        return PublisherHealth(
            state=state,
            reason="; ".join(problems),
            workers=len(self._workers),
            in_flight=len(self._in_flight),
            overdue=len(overdue),
            spool=stats,
        )

    async def wait_acknowledged(self, seqs: Collection[int]) -> None:
        """Return once none of ``seqs`` is left in the spool (each stored by a worker)."""
        wanted = set(seqs)
        while True:
            self._acked.clear()
            if not wanted & {e.seq for e in self.spool.pending()}:
                return
            await self._acked.wait()

    # ------------------------------------------------------------------ sending

    async def _send_loop(self, capture_pub: zenoh.Publisher, pass_pub: zenoh.Publisher) -> None:
        while True:
            self._wake.clear()
            now = self._clock()
            batch = self._select(now)
            if batch:
                # Booked before the put: a worker may store an item and acknowledge it before
                # the put's thread returns, and the ack must find it in flight to end it.
                booked = {}
                for entry in batch:
                    flight = self._in_flight.get(entry.seq)
                    if flight is None:
                        flight = self._in_flight[entry.seq] = _InFlight(now, now, 0)
                    booked[entry.seq] = flight
                sent = await asyncio.to_thread(self._put_batch, batch, capture_pub, pass_pub)
                self._book_sent(booked, {entry.seq for entry in sent})
                if len(sent) == len(batch):
                    continue
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(self._next_due_s(self._clock())):
                    await self._wake.wait()

    def _book_sent(self, booked: dict[int, _InFlight], sent: set[int]) -> None:
        """Count what the put sent; end the booking of new items it did not send.

        An item acknowledged while it was being put has left ``_in_flight`` (its booking is no
        longer the one there): it is counted as sent, not booked again.
        """
        now = self._clock()
        for seq, flight in booked.items():
            current = self._in_flight.get(seq) is flight
            if seq in sent:
                if flight.attempts == 0:
                    self.counters.sent += 1
                else:
                    self.counters.resent += 1
                flight.attempts += 1
                if current:
                    flight.sent_ns = now
            elif flight.attempts == 0 and current:
                del self._in_flight[seq]  # never put: not in flight

    def _select(self, now: int) -> list[SpoolEntry]:
        """What to send now: new items within the window, overdue ones, in seq order."""
        if not self._workers:
            return []
        room = self.config.max_in_flight - len(self._in_flight)
        out: list[SpoolEntry] = []
        for entry in self.spool.pending():
            flight = self._in_flight.get(entry.seq)
            if flight is None:
                if room <= 0:
                    continue
                room -= 1
                out.append(entry)
            elif now >= flight.hold_until_ns and now - flight.sent_ns >= self._timeout_ns:
                out.append(entry)
            if len(out) >= SEND_BATCH:
                break
        return out

    def _next_due_s(self, now: int) -> float:
        """Seconds until an in-flight item is due again (at most 1 s: the spool may grow)."""
        due = [max(f.sent_ns + self._timeout_ns, f.hold_until_ns) for f in self._in_flight.values()]
        if not due or not self._workers:
            return 1.0
        return min(1.0, max(0.001, (min(due) - now) / 1e9))

    def _put_batch(
        self, batch: list[SpoolEntry], capture_pub: zenoh.Publisher, pass_pub: zenoh.Publisher
    ) -> list[SpoolEntry]:
        """Read and put each entry (in a thread); returns those put."""
        sent = []
        for entry in batch:
            data = self.spool.read(entry)
            if data is None:
                continue  # acknowledged meanwhile
            try:
                (capture_pub if entry.kind == "capture" else pass_pub).put(data)
            except zenoh.ZError as err:
                self.counters.send_errors += 1
                log.warning("capture %d: put failed (%s); it will be resent", entry.seq, err)
                break
            sent.append(entry)
        return sent

    # ------------------------------------------------------------------ acknowledgements

    async def _ack_loop(self, acks: Handoff[bytes]) -> None:
        while True:
            first = await acks.queue.get()
            stored: set[int] = set()
            held: dict[int, str] = {}
            for payload in acks.drain(first, 256):
                try:
                    ack = Ack.from_json(payload)
                except MessageError as err:
                    self.counters.acks_malformed += 1
                    log.warning("malformed acknowledgement ignored: %s", err)
                    continue
                if ack.robot_id != self.robot_id:
                    self.counters.acks_malformed += 1
                    log.warning("acknowledgement for robot %r on our key ignored", ack.robot_id)
                    continue
                for item in ack.items:
                    if item.status == "stored":
                        stored.add(item.seq)
                    else:
                        held[item.seq] = f"{item.status} by {ack.worker_id}: {item.reason}"
            self.counters.acks_dropped = acks.dropped
            if stored:
                self.counters.acked += await asyncio.to_thread(self.spool.ack, stored)
                for seq in stored:
                    self._in_flight.pop(seq, None)
            now = self._clock()
            for seq, reason in held.items():
                flight = self._in_flight.get(seq)
                if flight is None or seq in stored:
                    continue
                if reason.startswith("refused"):
                    self.counters.refused += 1
                else:
                    self.counters.rejected += 1
                if flight.hold_until_ns <= now:
                    log.warning("capture stream item %d %s", seq, reason)
                flight.hold_until_ns, flight.hold_reason = now + self._hold_ns, reason
            self._acked.set()
            self._wake.set()

    async def _presence_loop(self, presence: Handoff[tuple[str, bool]]) -> None:
        while True:
            key, alive = await presence.queue.get()
            fields = self.keys.parse("worker_alive", key)
            if fields is None:
                continue
            worker = fields["worker"]
            if alive and worker not in self._workers:
                self._workers.add(worker)
                self.counters.reconnects += 1
                # A worker (re)appeared: whatever it may have missed goes again, now.
                for flight in self._in_flight.values():
                    flight.sent_ns = -self._timeout_ns
                log.info(
                    "worker %s present: resending %d unacknowledged item(s)",
                    worker,
                    len(self._in_flight),
                )
            elif not alive and worker in self._workers:
                self._workers.discard(worker)
                log.warning(
                    "worker %s gone (%d left); %d item(s) unacknowledged",
                    worker,
                    len(self._workers),
                    len(self._in_flight),
                )
            self._wake.set()
