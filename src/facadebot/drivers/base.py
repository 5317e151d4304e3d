"""What every device driver shares: health, counters, a bounded output queue, reconnects.

A driver owns one device link. :meth:`Driver.run` is a long-lived coroutine for the caller's
TaskGroup: it opens the link, signals ``started`` once it is reading, decodes, publishes typed
messages, and on any link error reports ``lost`` with the reason, closes, and reopens with
exponential backoff (``backoff_initial_s`` doubling to ``backoff_max_s``). It never returns
on a device error and never lets a decoding error escape; when it is cancelled it closes the
link (so a restarted driver finds the port free).

Health is the worst of the conditions that hold now, each with its reason:

| condition | health |
| --- | --- |
| the link failed or cannot be opened | ``lost`` |
| no good message for ``timeout_s`` (since the last one, or since the link opened) | ``lost`` |
| the link was reopened after a loss and nothing good came yet | ``lost`` |
| a driver's own rule (:meth:`Driver.faults`): an ESC node silent, no MAVLink heartbeat | ``lost`` |
| nothing good yet since the first open, within ``timeout_s`` | ``starting`` |
| more than half of the recent inputs (≥ 10 of the last :attr:`Driver.RECENT`) rejected, until at most a quarter are | ``degraded`` |
| none of these | ``ok`` |

It is re-evaluated on every input and, while :meth:`run` runs, by a timer task that wakes at
the moment the next time-based condition can fire (a millisecond after it), and at least every
``health_check_period_s`` (default: 0.25 s or a quarter of ``timeout_s``, whichever is less —
the safety net for a clock that jumps, as an injected test clock does), reading the injected
``clock``: a device that goes silent is ``lost`` as its timeout passes, not when a test
happens to look. Because health is derived from all the
conditions at once, one fault cannot be masked by other good input (an ESC stays ``lost``
while one of its two nodes is silent, however much the other one talks).

Every change of health is logged, kept in :attr:`Driver.health_changes` (the last
:data:`HEALTH_HISTORY`), and handed synchronously to the listeners of
:meth:`Driver.add_health_listener`, in the event loop, in the same loop iteration as the
input or timer tick that caused it — so a failsafe can command neutral before anything else
runs.

Output queue: bounded (``queue_size``); when full the *oldest* message is dropped and
counted — a consumer that falls behind wants the newest fix, not a backlog.
"""

from __future__ import annotations

import asyncio
import enum
import logging
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Self

from facadebot import timebase

if TYPE_CHECKING:
    from facadebot.config.schema import Section

log = logging.getLogger(__name__)

HEALTH_HISTORY = 256
"""How many health changes :attr:`Driver.health_changes` keeps (oldest forgotten first): a
device that flaps for hours costs bounded memory, and the daemon logs every change anyway."""


class Health(enum.StrEnum):
    STARTING = "starting"
    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


_SEVERITY = {Health.OK: 0, Health.DEGRADED: 1, Health.STARTING: 2, Health.LOST: 3}

HealthListener = Callable[["Driver"], None]
"""Called with the driver after its health changed (read ``.health`` / ``.health_reason``)."""


@dataclass
class DriverStats:
    messages: int = 0
    rejects: int = 0
    reconnects: int = 0
    dropped: int = 0
    """Messages dropped from the full output queue (oldest first)."""
    input_dropped: int = 0
    """Inputs dropped before decoding because the link's own buffer was full (oldest first)."""
    health_checks: int = 0
    """Timer checks of the time-based health conditions so far."""
    listener_errors: int = 0
    """Health listeners that raised (logged with their traceback; the driver carries on)."""
    last_message_ns: int | None = None
    recent: deque[bool] = field(default_factory=lambda: deque(maxlen=Driver.RECENT))
    """The last inputs: True accepted, False rejected (for the degraded rule)."""

    def age_s(self, now_ns: int) -> float | None:
        return None if self.last_message_ns is None else (now_ns - self.last_message_ns) * 1e-9


class LinkError(Exception):
    """The link to the device failed (unplugged, port busy, I/O error); the driver reconnects."""


class Backoff:
    """Reconnect delays: ``initial_s``, doubling after each failure up to ``max_s``."""

    def __init__(self, initial_s: float, max_s: float) -> None:
        self.initial_s, self.max_s = initial_s, max_s
        self.delay_s = initial_s

    def next_s(self) -> float:
        """The delay to wait now; the one after it is twice as long (capped)."""
        delay = self.delay_s
        self.delay_s = min(self.delay_s * 2.0, self.max_s)
        return delay

    def reset(self) -> None:
        self.delay_s = self.initial_s


class Driver(ABC):
    """Base of every device driver (see the module docstring)."""

    name = "device"
    RECENT = 50

    def __init__(
        self,
        *,
        timeout_s: float = 2.0,
        queue_size: int = 64,
        backoff_initial_s: float = 0.1,
        backoff_max_s: float = 5.0,
        health_check_period_s: float | None = None,
        clock: Callable[[], int] = timebase.monotonic_ns,
    ) -> None:
        self.timeout_s = timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.health_check_period_s = (
            min(0.25, timeout_s / 4) if health_check_period_s is None else health_check_period_s
        )
        """The longest the health timer sleeps; it wakes earlier, at the next deadline."""
        self.clock = clock
        self.queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=queue_size)
        self.stats = DriverStats()
        self.health = Health.STARTING
        self.health_reason = "not connected yet"
        self.health_changes: deque[tuple[int, Health, str]] = deque(maxlen=HEALTH_HISTORY)
        """(clock ns, health, reason) of the last :data:`HEALTH_HISTORY` changes."""
        self.link_up = False
        """True between a successful :meth:`open` and the next link error."""
        self.link_opened_ns: int | None = None
        """Clock time of the last successful open."""
        self._link_fault: str | None = None
        self._awaiting_data = True
        self._degraded: str | None = None
        self._listeners: list[HealthListener] = []
        self._health_changed = asyncio.Event()

    @classmethod
    def from_config(cls, section: Section, **kw: Any) -> Self:
        """The driver for its ``[devices.*]`` section (nothing is opened yet): each key of the
        section is the constructor argument of the same name; ``kw`` adds or overrides
        arguments (the probes' ``publish_node_status``, a test's clock)."""
        return cls(**{**dict(section), **kw})

    # ----------------------------------------------------------------------- subclasses

    @abstractmethod
    async def open(self) -> None:
        """Open the link; raise :class:`LinkError` when it cannot be opened."""

    @abstractmethod
    async def read_some(self) -> Any:
        """The next input from the device — bytes, or a CAN frame (waits); raise
        :class:`LinkError` on link failure."""

    @abstractmethod
    def close(self) -> None:
        """Close the link (idempotent)."""

    @abstractmethod
    def decode(self, data: Any) -> None:
        """Turn bytes into messages with :meth:`publish` and count with :meth:`accepted`/:meth:`rejected`."""

    def faults(self, now_ns: int) -> list[tuple[Health, str]]:
        """A driver's own health conditions that hold at ``now_ns`` (none by default)."""
        return []

    def next_fault_s(self, now_ns: int) -> float | None:
        """Seconds from ``now_ns`` until one of :meth:`faults` may start to hold (None: none
        pending); the health timer wakes then."""
        return None

    def on_stop(self) -> None:
        """Called once when :meth:`run` ends, while the link is still open (before close)."""
        return None

    # ----------------------------------------------------------------------- the loop

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Serve the device until cancelled (see the module docstring); closes on the way out."""
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self._watch_health(), name=f"{self.name} health")
                await self._serve_link(started)
        finally:
            try:
                self.on_stop()
            finally:
                self.close()
                self.link_up = False

    async def _serve_link(self, started: asyncio.Event | None) -> None:
        backoff = Backoff(self.backoff_initial_s, self.backoff_max_s)
        while True:
            try:
                await self.open()
            except LinkError as err:
                await self._link_failed(f"cannot open: {err}", backoff)
                continue
            backoff.reset()
            self._link_opened()
            if started is not None:
                started.set()
            try:
                while True:
                    data = await self.read_some()
                    self.decode(data)
            except LinkError as err:
                await self._link_failed(f"link lost: {err}", backoff)

    def _link_opened(self) -> None:
        self.link_up = True
        self.link_opened_ns = self.clock()
        self._link_fault = None
        self._awaiting_data = True
        self._update_health(self.link_opened_ns)

    async def _link_failed(self, reason: str, backoff: Backoff) -> None:
        """Lost with ``reason``; close; wait the backoff; count the reconnect."""
        self.link_up = False
        self._link_fault = reason
        self._update_health(self.clock())
        self.close()
        await asyncio.sleep(backoff.next_s())
        self.stats.reconnects += 1

    async def _watch_health(self) -> None:
        while True:
            due_s = self.check_health()
            self.stats.health_checks += 1
            period = self.health_check_period_s
            # Wake when the next condition can fire (plus a hair, so it has), but at least
            # once a period: an injected clock may jump (tests).
            delay = period if due_s is None else min(period, max(due_s, 0.0) + 1e-3)
            await asyncio.sleep(delay)

    # ----------------------------------------------------------------------- health

    def check_health(self) -> float | None:
        """Re-evaluate health now (the running driver does this on a timer); returns the
        seconds until a time-based condition may next change it (None: none pending)."""
        now = self.clock()
        self._update_health(now)
        return self._next_condition_s(now)

    def check_silence(self) -> float | None:
        """The same as :meth:`check_health` (kept for callers of the older name)."""
        return self.check_health()

    def add_health_listener(self, listener: HealthListener) -> None:
        """Call ``listener(driver)`` synchronously, in the event loop, after every change of
        health (not for a reason that changes within the same health). A listener that raises
        is logged with its traceback and counted in ``stats.listener_errors``; the driver and
        the other listeners carry on."""
        self._listeners.append(listener)

    def remove_health_listener(self, listener: HealthListener) -> None:
        self._listeners.remove(listener)

    def _conditions(self, now: int) -> list[tuple[Health, str]]:
        found: list[tuple[Health, str]] = []
        if self._link_fault is not None:
            found.append((Health.LOST, self._link_fault))
        elif self.link_opened_ns is None:
            found.append((Health.STARTING, "not connected yet"))
        elif self._awaiting_data:
            waited = (now - self.link_opened_ns) * 1e-9
            if waited > self.timeout_s:
                found.append(
                    (
                        Health.LOST,
                        f"no data for {waited:.1f} s since the link opened "
                        f"(timeout {self.timeout_s:g} s)",
                    )
                )
            elif self.stats.last_message_ns is not None:
                found.append((Health.LOST, "link reopened, waiting for data"))
            else:
                found.append((Health.STARTING, "link open, waiting for data"))
        else:
            age = self.stats.age_s(now)
            if age is not None and age > self.timeout_s:
                found.append(
                    (Health.LOST, f"no data for {age:.1f} s (timeout {self.timeout_s:g} s)")
                )
        found.extend(self.faults(now))
        if self._degraded is not None:
            found.append((Health.DEGRADED, self._degraded))
        return found

    def _next_condition_s(self, now: int) -> float | None:
        due: list[float] = []
        if self._link_fault is None and self.link_opened_ns is not None:
            since = self.link_opened_ns if self._awaiting_data else self.stats.last_message_ns
            if since is not None:
                left = self.timeout_s - (now - since) * 1e-9
                if left >= 0.0:
                    due.append(left)
        own = self.next_fault_s(now)
        if own is not None:
            due.append(own)
        return min(due) if due else None

    def _update_health(self, now: int) -> None:
        conditions = self._conditions(now)
        if not conditions:
            self._set_health(Health.OK, "receiving", now=now)
            return
        worst = max(_SEVERITY[health] for health, _ in conditions)
        health = next(h for h, _ in conditions if _SEVERITY[h] == worst)
        reason = "; ".join(r for h, r in conditions if h == health)
        self._set_health(health, reason, now=now)

    def _set_health(self, health: Health, reason: str, *, now: int | None = None) -> None:
        changed = health != self.health
        self.health, self.health_reason = health, reason
        if not changed:
            return
        log.info("%s: %s (%s)", self.name, health.value, reason, extra={"device": self.name})
        self.health_changes.append((self.clock() if now is None else now, health, reason))
        self._health_changed.set()
        for listener in list(self._listeners):
            try:
                listener(self)
            except Exception:  # a listener's bug must not stop the driver or the others
                self.stats.listener_errors += 1
                log.exception("%s: a health listener raised", self.name)

    async def wait_for_health(self, health: Health) -> None:
        """Return once the driver's health is ``health`` (use inside a timeout scope)."""
        while self.health != health:
            self._health_changed.clear()
            await self._health_changed.wait()

    # ----------------------------------------------------------------------- helpers

    def publish(self, message: Any) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.stats.dropped += 1
        self.queue.put_nowait(message)

    def accepted(self, n: int = 1) -> None:
        now = self.clock()
        self.stats.messages += n
        self.stats.last_message_ns = now
        self._awaiting_data = False
        self._recent(True, n, "")
        if self.health is not Health.OK or self._degraded is not None:
            self._update_health(now)
        # else: a good message cannot make an ok driver worse (it resets the silence; the
        # link is up since we decode), and any deadline passing is the timer's to see.

    def rejected(self, n: int = 1, reason: str = "") -> None:
        self.stats.rejects += n
        self._recent(False, n, reason)
        self._update_health(self.clock())

    def _recent(self, good: bool, n: int, reason: str) -> None:
        recent = self.stats.recent
        recent.extend([good] * min(n, self.RECENT))
        if good and self._degraded is None:
            return  # good input cannot degrade: skip the count (the per-message path)
        bad = recent.count(False)
        if len(recent) >= 10 and bad > len(recent) / 2:
            self._degraded = f"{bad} of the last {len(recent)} inputs rejected" + (
                f" ({reason})" if reason else ""
            )
        elif self._degraded is not None and bad <= len(recent) / 4:
            self._degraded = None


DRIVERS: dict[str, tuple[str, str]] = {
    "nmea_gps": ("facadebot.drivers.gps", "GpsDriver"),
    "visca_ptz": ("facadebot.drivers.ptz", "PtzDriver"),
    "dronecan_esc": ("facadebot.drivers.esc", "EscDriver"),
    "mavlink_imu": ("facadebot.drivers.imu", "ImuDriver"),
    "video": ("facadebot.drivers.video", "CameraDriver"),
    "sim_video": ("facadebot.drivers.video", "SimulatedCamera"),
}
"""Config names → (module, class), imported only when used."""


def driver_class(name: str) -> type[Driver]:
    import importlib

    from facadebot.errors import InputError

    if name not in DRIVERS:
        raise InputError(f"unknown driver {name!r} (known: {', '.join(DRIVERS)})")
    module, cls = DRIVERS[name]
    found: type[Driver] = getattr(importlib.import_module(module), cls)
    return found
