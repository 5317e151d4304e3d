"""The process's one clock: monotonic time, sleeps, waits and the asyncio loop, at a scale.

On the robot the scale is 1 and every function here is the standard library's: ``monotonic``
is :func:`time.monotonic`, :func:`sleep` is :func:`time.sleep`, :func:`run` is
:func:`asyncio.run` with the stock event loop. A simulation may run faster than real time
(``facadebot sim mission --speed 2``): its harness starts the simulator and the onboard daemon
with ``FACADEBOT_TIME_SCALE`` (simulated seconds per real second) and ``FACADEBOT_TIME_EPOCH_NS``
(the real ``time.monotonic_ns()`` at which simulated and real time agree, the same for every
process so that their timestamps compare), and then, in each of those processes:

- ``monotonic() = epoch + (time.monotonic() − epoch) × scale`` (and ``monotonic_ns``);
- ``sleep(s)`` and ``wait(event, s)`` block s / scale real seconds (threads: the ESC's command
  stream, the loop-stall watchdog);
- the asyncio loop (:func:`run`, :func:`new_event_loop`) is a :class:`ScaledEventLoop`: its
  ``time()`` is :func:`monotonic` and its selector divides every ``select()`` timeout by the
  scale, so ``asyncio.sleep``, ``asyncio.timeout`` and ``call_later`` all run scale × faster
  while the code that uses them is unchanged;
- ``utc()`` is the UTC of simulated time: ``time.time()`` at the epoch, advancing scale ×
  (the simulated GPS's UTC comes from the same clock, so fixes and capture times agree).

What is not scaled, because it is not this process's to scale: timeouts inside libraries and
the kernel (a serial port's, python-can's receive timeout, OpenCV's read timeout, zenoh's lease)
run in real time — they only get longer in simulated terms, never shorter. The scale is read
once, on first use, and a bad value is refused with :class:`~facadebot.errors.InputError`.
"""

from __future__ import annotations

import asyncio
import math
import os
import selectors
import threading
import time
from collections.abc import Coroutine, Mapping
from dataclasses import dataclass
from typing import Any, TypeVar

from facadebot.errors import InputError

ENV_SCALE = "FACADEBOT_TIME_SCALE"
ENV_EPOCH = "FACADEBOT_TIME_EPOCH_NS"
MAX_SCALE = 100.0
"""A bound on the scale: beyond it every 10 ms period would be under 0.1 ms of real time,
below what a Python process can keep."""

T = TypeVar("T")


@dataclass(frozen=True)
class Timebase:
    """Simulated time at ``scale`` simulated seconds per real second, equal to real monotonic
    time at ``epoch_ns`` (real ``time.monotonic_ns()``)."""

    scale: float = 1.0
    epoch_ns: int = 0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and 0.0 < self.scale <= MAX_SCALE):
            raise InputError(f"time scale: must be in (0, {MAX_SCALE:g}] (got {self.scale!r})")

    @property
    def real(self) -> bool:
        """True at scale 1 (real time: every function is the standard library's)."""
        return self.scale == 1.0

    def monotonic_ns(self) -> int:
        if self.scale == 1.0:
            return time.monotonic_ns()
        return self.epoch_ns + round((time.monotonic_ns() - self.epoch_ns) * self.scale)

    def monotonic(self) -> float:
        if self.scale == 1.0:
            return time.monotonic()
        epoch_s = self.epoch_ns * 1e-9
        return epoch_s + (time.monotonic() - epoch_s) * self.scale

    def utc(self) -> float:
        """UTC seconds of simulated time (``time.time()`` at scale 1)."""
        if self.scale == 1.0:
            return time.time()
        # simulated − real monotonic = (real − epoch) × (scale − 1)
        return time.time() + (time.monotonic() - self.epoch_ns * 1e-9) * (self.scale - 1.0)

    def sleep(self, seconds: float) -> None:
        """Block the calling thread for ``seconds`` of simulated time."""
        time.sleep(max(0.0, seconds) / self.scale)

    def wait(self, event: threading.Event, timeout_s: float | None) -> bool:
        """``event.wait`` with its timeout in simulated seconds."""
        return event.wait(None if timeout_s is None else max(0.0, timeout_s) / self.scale)

    def new_event_loop(self) -> asyncio.AbstractEventLoop:
        """The stock event loop at scale 1, else a :class:`ScaledEventLoop`."""
        return asyncio.new_event_loop() if self.scale == 1.0 else ScaledEventLoop(self)

    def run(self, main: Coroutine[Any, Any, T]) -> T:
        """Run ``main`` as :func:`asyncio.run` does, on :meth:`new_event_loop`'s loop."""
        if self.scale == 1.0:
            return asyncio.run(main)
        with asyncio.Runner(loop_factory=self.new_event_loop) as runner:
            return runner.run(main)

    def environ(self) -> dict[str, str]:
        """The variables that give a child process this time base."""
        return {ENV_SCALE: repr(self.scale), ENV_EPOCH: str(self.epoch_ns)}


def from_environ(environ: Mapping[str, str]) -> Timebase:
    """The time base that ``FACADEBOT_TIME_SCALE`` and ``FACADEBOT_TIME_EPOCH_NS`` say
    (scale 1 when unset; the epoch defaults to now); a bad value raises :class:`InputError`."""
    raw = environ.get(ENV_SCALE, "").strip()
    try:
        scale = float(raw) if raw else 1.0
    except ValueError:
        raise InputError(f"{ENV_SCALE}: not a number (got {raw!r})") from None
    if not (math.isfinite(scale) and 0.0 < scale <= MAX_SCALE):
        raise InputError(
            f"{ENV_SCALE}: simulated seconds per real second, must be in (0, {MAX_SCALE:g}] "
            f"(got {raw!r}); leave it unset on a robot"
        )
    raw_epoch = environ.get(ENV_EPOCH, "").strip()
    if not raw_epoch:
        return Timebase(scale, time.monotonic_ns())
    try:
        epoch = int(raw_epoch)
    except ValueError:
        raise InputError(
            f"{ENV_EPOCH}: not an integer of nanoseconds (got {raw_epoch!r})"
        ) from None
    return Timebase(scale, epoch)


_process: Timebase | None = None
_lock = threading.Lock()


def process() -> Timebase:
    """This process's time base, read from the environment once, on first use."""
    global _process
    if _process is None:
        with _lock:
            if _process is None:
                _process = from_environ(os.environ)
    return _process


def monotonic() -> float:
    return process().monotonic()


def monotonic_ns() -> int:
    return process().monotonic_ns()


def utc() -> float:
    return process().utc()


def sleep(seconds: float) -> None:
    process().sleep(seconds)


def wait(event: threading.Event, timeout_s: float | None) -> bool:
    return process().wait(event, timeout_s)


def run(main: Coroutine[Any, Any, T]) -> T:
    return process().run(main)


class _ScaledSelector(selectors.BaseSelector):
    """A selector that blocks ``timeout / scale`` real seconds: the loop computes its timeouts
    from its scaled ``time()``, the kernel waits in real time."""

    def __init__(self, inner: selectors.BaseSelector, scale: float) -> None:
        self._inner, self._scale = inner, scale

    def register(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.register(fileobj, events, data)

    def unregister(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.unregister(fileobj)

    def modify(self, fileobj: Any, events: int, data: Any = None) -> selectors.SelectorKey:
        return self._inner.modify(fileobj, events, data)

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        return self._inner.select(None if timeout is None else timeout / self._scale)

    def get_key(self, fileobj: Any) -> selectors.SelectorKey:
        return self._inner.get_key(fileobj)

    def get_map(self) -> Mapping[Any, selectors.SelectorKey]:
        return self._inner.get_map()

    def close(self) -> None:
        self._inner.close()


class ScaledEventLoop(asyncio.SelectorEventLoop):
    """A selector event loop on a :class:`Timebase`: ``time()`` is its monotonic clock, and
    the selector's waits are shortened by its scale (see the module docstring)."""

    def __init__(self, timebase: Timebase) -> None:
        super().__init__(selector=_ScaledSelector(selectors.DefaultSelector(), timebase.scale))
        self._timebase = timebase
        # Callbacks due within the clock's resolution run now; in simulated units.
        self._clock_resolution *= timebase.scale  # type: ignore[attr-defined]

    def time(self) -> float:
        return self._timebase.monotonic()
