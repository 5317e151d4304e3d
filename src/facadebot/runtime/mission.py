"""The mission: one table of states and the events that move between them.

::

    IDLE ──arm──► ARMED ──start──► PLANNING ──guard──► DRIVING ──arrived──► CAPTURING
      ▲                              ▲  │                │  ▲                 │
      │                              │  └──done──► COMPLETE                   │
      │                              └────────────skip───┘  └──────────┐      │
      │                              └───────────────────captured──────┼──────┘
      └──disarm── (any)              pause: PLANNING/DRIVING/CAPTURING → HOLD ──resume──► (back)
                                     failsafe: ARMED…MANUAL → FAILSAFE ──cleared──► HOLD or (back)
                                     manual: ARMED/HOLD → MANUAL ──auto──► PLANNING
                                     rtl: (armed, not FAILSAFE) → RETURNING ──arrived──► HOLD

Every transition is a row of :data:`TRANSITIONS` (from states, event, to state); anything
else is refused with the reason. Each transition taken is logged and kept with its reason
and time (the last :data:`HISTORY` in memory, all of them in the daemon's log). ``HOLD`` and
``FAILSAFE`` remember the state they interrupted, so ``resume`` (and, with automatic
resumption, a cleared failsafe) returns there — a failsafe during a pause returns to the
pause. Whenever the state is not ``DRIVING``, ``RETURNING`` or ``MANUAL`` the drive command
is neutral (:attr:`MissionState.moves`).
"""

from __future__ import annotations

import enum
import logging
from collections import deque
from dataclasses import dataclass, field

log = logging.getLogger(__name__)


class State(enum.StrEnum):
    IDLE = "idle"
    """Disarmed: nothing moves."""
    ARMED = "armed"
    """Armed, waiting to start (or for every input to become healthy)."""
    PLANNING = "planning"
    """Choosing the next guard (the online planner)."""
    DRIVING = "driving"
    CAPTURING = "capturing"
    HOLD = "hold"
    """Paused by the operator."""
    FAILSAFE = "failsafe"
    """Held because an input or a limit failed; see the failsafe table."""
    MANUAL = "manual"
    """Driven by the operator's stick (ground station)."""
    RETURNING = "returning"
    """Driving back to where the scan started (RTL), then holding there."""
    COMPLETE = "complete"
    """Every coverable bucket is filled: the scan is done."""


ACTIVE = frozenset({State.PLANNING, State.DRIVING, State.CAPTURING})
"""The scan is going on (the ground station's AUTO)."""
ARMED_STATES = frozenset(set(State) - {State.IDLE})


@dataclass(frozen=True)
class Transition:
    sources: frozenset[State]
    event: str
    target: State | None
    """None: back to the interrupted state."""
    doc: str


TRANSITIONS: tuple[Transition, ...] = (
    Transition(frozenset({State.IDLE}), "arm", State.ARMED, "operator or autostart arms"),
    Transition(frozenset(ARMED_STATES), "disarm", State.IDLE, "operator disarms"),
    Transition(frozenset({State.ARMED}), "start", State.PLANNING, "the scan starts"),
    Transition(frozenset({State.PLANNING}), "guard", State.DRIVING, "a next guard was chosen"),
    Transition(frozenset({State.PLANNING}), "done", State.COMPLETE, "coverage reached"),
    Transition(frozenset({State.DRIVING}), "arrived", State.CAPTURING, "within tolerance"),
    Transition(frozenset({State.DRIVING}), "skip", State.PLANNING, "stuck: guard skipped"),
    Transition(frozenset({State.CAPTURING}), "captured", State.PLANNING, "spans on disk"),
    Transition(frozenset({State.CAPTURING}), "skip", State.PLANNING, "a shot kept failing"),
    Transition(frozenset(ACTIVE | {State.RETURNING}), "pause", State.HOLD, "operator pauses"),
    Transition(frozenset({State.HOLD}), "resume", None, "operator continues"),
    Transition(frozenset(ARMED_STATES - {State.FAILSAFE}), "failsafe", State.FAILSAFE, "hold"),
    Transition(frozenset({State.FAILSAFE}), "cleared", None, "conditions healthy again"),
    Transition(
        frozenset({State.FAILSAFE}), "cleared_hold", State.HOLD, "healthy; operator resumes"
    ),
    Transition(frozenset({State.ARMED, State.HOLD}), "manual", State.MANUAL, "operator drives"),
    Transition(frozenset({State.MANUAL, State.HOLD}), "auto", State.PLANNING, "back to the scan"),
    Transition(frozenset({State.MANUAL}), "hold", State.HOLD, "operator stops driving"),
    Transition(
        frozenset(ARMED_STATES - {State.FAILSAFE, State.RETURNING}),
        "rtl",
        State.RETURNING,
        "operator or failsafe: back to the start",
    ),
    Transition(frozenset({State.RETURNING}), "arrived", State.HOLD, "back at the start"),
)
"""Every allowed transition (see the module docstring's diagram)."""

HISTORY = 200
"""Transitions kept in memory (and in the state file)."""


class TransitionError(ValueError):
    """An event that the current state does not allow."""


@dataclass(frozen=True)
class Change:
    t_s: float
    source: State
    target: State
    event: str
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {
            "t_s": round(self.t_s, 3),
            "from": self.source.value,
            "to": self.target.value,
            "event": self.event,
            "reason": self.reason,
        }


@dataclass
class MissionState:
    state: State = State.IDLE
    paused_from: State | None = None
    """The state HOLD interrupted (where ``resume`` returns)."""
    failsafe_from: State | None = None
    """The state FAILSAFE interrupted (where ``cleared`` returns; it may be HOLD)."""
    history: deque[Change] = field(default_factory=lambda: deque(maxlen=HISTORY))

    @property
    def moves(self) -> bool:
        """Whether the drive command may be anything but neutral."""
        return self.state in (State.DRIVING, State.MANUAL, State.RETURNING)

    def allowed(self, event: str) -> Transition | None:
        for row in TRANSITIONS:
            if row.event == event and self.state in row.sources:
                return row
        return None

    def fire(self, event: str, reason: str, t_s: float) -> Change:
        """Take the transition of ``event`` from the current state, or raise TransitionError."""
        row = self.allowed(event)
        if row is None:
            raise TransitionError(f"{event!r} is not allowed in state {self.state.value}")
        source = self.state
        target = row.target
        if target is None:  # back to what HOLD or FAILSAFE interrupted
            back = self.failsafe_from if source == State.FAILSAFE else self.paused_from
            target = back or State.ARMED
        if target == State.FAILSAFE:
            self.failsafe_from = source
        elif target == State.HOLD:
            if source != State.FAILSAFE:
                self.paused_from = source
            elif self.failsafe_from != State.HOLD:
                self.paused_from = self.failsafe_from
            self.failsafe_from = None
        if target not in (State.HOLD, State.FAILSAFE):
            self.paused_from = self.failsafe_from = None
        self.state = target
        change = Change(t_s, source, target, event, reason)
        self.history.append(change)
        log.info(
            "mission: %s → %s (%s: %s)",
            source.value,
            target.value,
            event,
            reason,
            extra={"mission_from": source.value, "mission_to": target.value, "event": event},
        )
        return change

    def try_fire(self, event: str, reason: str, t_s: float) -> Change | None:
        """:meth:`fire` when allowed, else nothing."""
        return self.fire(event, reason, t_s) if self.allowed(event) else None
