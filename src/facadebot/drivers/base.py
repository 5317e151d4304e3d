"""What every device driver shares: health, counters, a bounded output queue, reconnects.

A driver owns one device link. :meth:`Driver.run` is a long-lived coroutine for the caller's
TaskGroup: it opens the link, signals ``started`` once it is reading, decodes, publishes typed
messages, and on any link error reports ``lost`` with the reason, closes, and reopens with
exponential backoff (``backoff_initial_s`` doubling to ``backoff_max_s``). It never returns
on a device error and never lets a decoding error escape.

Health: ``starting`` → ``ok`` on the first good message; ``degraded`` while more than half of
the recent input is rejected; ``lost`` when the link fails or no message came for
``timeout_s`` (checked against the injectable clock by :meth:`check_silence`).

Output queue: bounded (``queue_size``); when full the *oldest* message is dropped and
counted — a consumer that falls behind wants the newest fix, not a backlog.
"""

from __future__ import annotations

import asyncio
import enum
import logging
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)


class Health(enum.StrEnum):
    STARTING = "starting"
    OK = "ok"
    DEGRADED = "degraded"
    LOST = "lost"


@dataclass
class DriverStats:
    messages: int = 0
    rejects: int = 0
    reconnects: int = 0
    dropped: int = 0
    """Messages dropped from the full output queue (oldest first)."""
    last_message_ns: int | None = None
    recent: list[bool] = field(default_factory=list)
    """The last inputs: True accepted, False rejected (for the degraded rule)."""

    def age_s(self, now_ns: int) -> float | None:
        return None if self.last_message_ns is None else (now_ns - self.last_message_ns) * 1e-9


class LinkError(Exception):
    """The link to the device failed (unplugged, port busy, I/O error); the driver reconnects."""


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
        clock: Callable[[], int] = time.monotonic_ns,
    ) -> None:
        self.timeout_s = timeout_s
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self.clock = clock
        self.queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=queue_size)
        self.stats = DriverStats()
        self.health = Health.STARTING
        self.health_reason = "not connected yet"
        self.health_changes: list[tuple[int, Health, str]] = []
        self._health_changed = asyncio.Event()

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

    # ----------------------------------------------------------------------- the loop

    async def run(self, started: asyncio.Event | None = None) -> None:
        backoff = self.backoff_initial_s
        while True:
            try:
                await self.open()
            except LinkError as err:
                self._set_health(Health.LOST, f"cannot open: {err}")
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, self.backoff_max_s)
                self.stats.reconnects += 1
                continue
            backoff = self.backoff_initial_s
            if self.health != Health.OK:
                self.health_reason = "link open, waiting for data"
            if started is not None:
                started.set()
            try:
                while True:
                    data = await self.read_some()
                    self.decode(data)
            except LinkError as err:
                self._set_health(Health.LOST, f"link lost: {err}")
                self.close()
                await asyncio.sleep(backoff)
                backoff = min(backoff * 2.0, self.backoff_max_s)
                self.stats.reconnects += 1

    # ----------------------------------------------------------------------- helpers

    def publish(self, message: Any) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.stats.dropped += 1
        self.queue.put_nowait(message)

    def accepted(self, n: int = 1) -> None:
        self.stats.messages += n
        self.stats.last_message_ns = self.clock()
        self._recent([True] * n)
        if self.health != Health.DEGRADED:
            self._set_health(Health.OK, "receiving")

    def rejected(self, n: int = 1, reason: str = "") -> None:
        self.stats.rejects += n
        self._recent([False] * n)
        bad = self.stats.recent.count(False)
        if len(self.stats.recent) >= 10 and bad > len(self.stats.recent) / 2:
            self._set_health(
                Health.DEGRADED,
                f"{bad} of the last {len(self.stats.recent)} inputs rejected"
                + (f" ({reason})" if reason else ""),
            )
        elif self.health == Health.DEGRADED and bad <= len(self.stats.recent) / 4:
            self._set_health(Health.OK, "receiving")

    def check_silence(self) -> None:
        """Mark the device lost when nothing good arrived for ``timeout_s``."""
        age = self.stats.age_s(self.clock())
        if age is not None and age > self.timeout_s and self.health != Health.LOST:
            self._set_health(Health.LOST, f"no data for {age:.1f} s (timeout {self.timeout_s:g} s)")

    def _recent(self, values: list[bool]) -> None:
        self.stats.recent.extend(values)
        del self.stats.recent[: max(0, len(self.stats.recent) - self.RECENT)]
        if (
            all(values)
            and self.health == Health.DEGRADED
            and self.stats.recent.count(False) <= len(self.stats.recent) / 4
        ):
            self._set_health(Health.OK, "receiving")

    def _set_health(self, health: Health, reason: str) -> None:
        if health != self.health:
            log.info("%s: %s (%s)", self.name, health.value, reason, extra={"device": self.name})
            self.health_changes.append((self.clock(), health, reason))
            self._health_changed.set()
        self.health, self.health_reason = health, reason

    async def wait_for_health(self, health: Health) -> None:
        """Return once the driver's health is ``health`` (use inside a timeout scope)."""
        while self.health != health:
            self._health_changed.clear()
            await self._health_changed.wait()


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
