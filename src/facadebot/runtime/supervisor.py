"""The supervisor: every task of the daemon, from one declarative table, under one TaskGroup.

Each :class:`TaskSpec` names a task, the factory that makes a fresh coroutine for each
(re)start, its restart policy, whether it is critical, and where its health comes from.
:meth:`Supervisor.run` starts them all in one ``asyncio.TaskGroup``:

- a **non-critical** task that raises is logged with its traceback, counted, and restarted
  after a backoff (``backoff_initial_s`` doubling to ``backoff_max_s``; a run that lasted
  longer than ``backoff_reset_s`` starts the backoff afresh) — unless its policy is
  ``never``, in which case it stays failed (and the supervisor's health says so);
- a **critical** task that raises calls ``on_critical`` first (the daemon sends neutral on the
  CAN bus there and enters hold), then :class:`CriticalTaskError` ends the TaskGroup — every
  other task is cancelled and the daemon exits non-zero so systemd restarts it;
- a task that returns is restarted only under ``always``.

:meth:`Supervisor.healthy` is what the liveness signals (the ground-station heartbeat, the
systemd watchdog) are gated on: every critical task is running and no task has failed for
good. A device that is unplugged is *not* a sick process — its driver keeps reconnecting and
the failsafe holds the robot — so a task's health source (its device link) is reported in
:meth:`snapshot`, not counted here.
"""

from __future__ import annotations

import asyncio
import enum
import logging
from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

from facadebot import timebase
from facadebot.errors import FacadebotError

log = logging.getLogger(__name__)


class Restart(enum.StrEnum):
    ALWAYS = "always"
    """Restart whenever it ends, by returning or by raising."""
    ON_FAILURE = "on_failure"
    """Restart when it raises; a return is the end of its work."""
    NEVER = "never"


class CriticalTaskError(FacadebotError):
    """A critical task failed: the daemon holds and exits non-zero."""


HealthSource = Callable[[], tuple[str, str]]
"""Returns (state, reason); state is ``ok``, ``degraded``, ``lost`` or ``starting``."""


@dataclass(frozen=True)
class TaskSpec:
    name: str
    factory: Callable[[], Coroutine[Any, Any, None]]
    restart: Restart
    critical: bool
    health: HealthSource | None = None
    """Where the task's health comes from beyond "it is running" (a driver's link state)."""
    doc: str = ""


@dataclass
class TaskState:
    status: str = "pending"
    """pending, running, restarting, done, failed."""
    starts: int = 0
    failures: int = 0
    last_error: str = ""
    started_s: float | None = None


@dataclass
class Supervisor:
    specs: list[TaskSpec]
    on_critical: Callable[[str, BaseException], None] = lambda name, err: None
    backoff_initial_s: float = 0.2
    backoff_max_s: float = 5.0
    backoff_reset_s: float = 30.0
    clock: Callable[[], float] = timebase.monotonic
    states: dict[str, TaskState] = field(default_factory=dict)
    critical_failure: str | None = None

    def __post_init__(self) -> None:
        names = [s.name for s in self.specs]
        if len(set(names)) != len(names):
            raise ValueError(f"task names must be unique: {names}")
        self.states = {s.name: TaskState() for s in self.specs}

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Run every task; returns only if every task ended for good."""
        async with asyncio.TaskGroup() as tg:
            for spec in self.specs:
                tg.create_task(self._supervise(spec), name=spec.name)
            if started is not None:
                started.set()

    async def _supervise(self, spec: TaskSpec) -> None:
        state = self.states[spec.name]
        backoff = self.backoff_initial_s
        while True:
            state.status, state.started_s = "running", self.clock()
            state.starts += 1
            try:
                await spec.factory()
            except asyncio.CancelledError:
                state.status = "done"
                raise
            except Exception as err:  # every failure of a task is handled here, by policy
                state.failures += 1
                state.last_error = f"{type(err).__name__}: {err}"
                if spec.critical:
                    state.status = "failed"
                    self.critical_failure = f"{spec.name}: {state.last_error}"
                    log.critical("critical task %s failed", spec.name, exc_info=err)
                    self.on_critical(spec.name, err)
                    raise CriticalTaskError(f"critical task {spec.name} failed: {err}") from err
                log.error("task %s failed (%d so far)", spec.name, state.failures, exc_info=err)
                if spec.restart == Restart.NEVER:
                    state.status = "failed"
                    return
            else:
                if spec.restart != Restart.ALWAYS:
                    state.status = "done"
                    return
                log.warning("task %s returned; restarting it", spec.name)
            ran_s = self.clock() - (state.started_s or 0.0)
            if ran_s > self.backoff_reset_s:
                backoff = self.backoff_initial_s
            state.status = "restarting"
            await asyncio.sleep(backoff)
            backoff = min(backoff * 2.0, self.backoff_max_s)

    def healthy(self) -> tuple[bool, str]:
        """(healthy, reason): see the module docstring."""
        if self.critical_failure is not None:
            return False, f"critical task failed: {self.critical_failure}"
        for spec in self.specs:
            state = self.states[spec.name]
            if state.status == "failed" or (spec.critical and state.status != "running"):
                return False, f"task {spec.name} {state.status}"
        return True, "all tasks running"

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """Per task: status, starts, failures, last error, health."""
        out: dict[str, dict[str, Any]] = {}
        for spec in self.specs:
            st = self.states[spec.name]
            health = spec.health() if spec.health is not None else ("ok", "running")
            out[spec.name] = {
                "status": st.status,
                "starts": st.starts,
                "failures": st.failures,
                "last_error": st.last_error,
                "critical": spec.critical,
                "restart": spec.restart.value,
                "health": health[0],
                "health_reason": health[1],
            }
        return out
