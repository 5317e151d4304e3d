"""The daemon's in-process topics: one table, latest-value reads, bounded subscriber queues.

Every topic the onboard daemon passes between its tasks is a row of :data:`TOPICS`: its name,
the message type it carries, the rate it is expected at, and how old its last message may be
before the topic counts as dead (openpilot's ``services.py`` and SubMaster ``alive`` rule:
a few expected periods). :class:`Topics` holds the latest message of each, and hands each
subscriber its own bounded queue. **When a subscriber's queue is full the oldest message in it
is dropped and counted**: every consumer here wants the newest pose or fix, not a backlog, and a
slow consumer must never hold up a driver. Publishing never blocks and never raises for a
subscriber's sake.

Times are the injected monotonic clock in nanoseconds (the messages' own ``t_ns``).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from facadebot import timebase
from facadebot.messages import (
    Attitude,
    CameraFrame,
    DriveCommand,
    EscStatus,
    GpsFix,
    VehiclePose,
    WheelSpeed,
    YawRate,
)

T = TypeVar("T")


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type: type
    rate_hz: float
    """The rate it is expected at (for the staleness budget and the ground station)."""
    stale_s: float
    """A topic whose last message is older than this is not alive."""
    doc: str


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec("gps/fix", GpsFix, 5.0, 2.0, "GPS fixes from the receiver (gps driver)"),
    TopicSpec("imu/attitude", Attitude, 50.0, 0.5, "orientation from the sensor board"),
    TopicSpec("imu/yaw_rate", YawRate, 50.0, 0.5, "gyro rate about the vertical"),
    TopicSpec("esc/status", EscStatus, 10.0, 3.0, "ESC telemetry (DroneCAN esc.Status)"),
    TopicSpec(
        "wheel/speed",
        WheelSpeed,
        10.0,
        3.0,
        "forward speed from the ESC's motor rpm ([vehicle] motor_rpm_per_mps)",
    ),
    TopicSpec("camera/frame", CameraFrame, 10.0, 1.0, "the newest frame of the capture camera"),
    TopicSpec("pose", VehiclePose, 50.0, 0.25, "the EKF's fused pose with covariance and health"),
    TopicSpec("drive/command", DriveCommand, 50.0, 0.25, "throttle and steering sent to the ESC"),
)
"""Every in-process topic (name, message type, expected rate, staleness budget)."""

BY_NAME = {spec.name: spec for spec in TOPICS}
BY_TYPE: dict[type, TopicSpec] = {}
for _spec in TOPICS:
    BY_TYPE.setdefault(_spec.type, _spec)


@dataclass
class Subscription(Generic[T]):
    """One subscriber's bounded queue on one topic (oldest dropped when full)."""

    topic: str
    queue: asyncio.Queue[T]
    dropped: int = 0

    async def get(self) -> T:
        return await self.queue.get()

    def get_nowait(self) -> T | None:
        try:
            return self.queue.get_nowait()
        except asyncio.QueueEmpty:
            return None

    def _offer(self, message: T) -> None:
        if self.queue.full():
            self.queue.get_nowait()
            self.dropped += 1
        self.queue.put_nowait(message)


@dataclass
class TopicState:
    latest: Any = None
    latest_ns: int | None = None
    """When the latest message was published (the clock's time, not the message's)."""
    count: int = 0
    subscribers: list[Subscription[Any]] = field(default_factory=list)


class Topics:
    """The registry's live state (see the module docstring)."""

    def __init__(
        self,
        specs: tuple[TopicSpec, ...] = TOPICS,
        *,
        clock: Callable[[], int] = timebase.monotonic_ns,
    ) -> None:
        self.specs = {s.name: s for s in specs}
        self.clock = clock
        self._state = {name: TopicState() for name in self.specs}

    def _spec(self, name: str) -> TopicSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise KeyError(f"unknown topic {name!r} (known: {', '.join(self.specs)})") from None

    def publish(self, name: str, message: Any) -> None:
        spec = self._spec(name)
        if not isinstance(message, spec.type):
            raise TypeError(
                f"topic {name} carries {spec.type.__name__}, not {type(message).__name__}"
            )
        state = self._state[name]
        state.latest, state.latest_ns = message, self.clock()
        state.count += 1
        for sub in state.subscribers:
            sub._offer(message)

    def subscribe(self, name: str, maxsize: int = 8) -> Subscription[Any]:
        """A new bounded queue that receives every later message of ``name``."""
        self._spec(name)
        sub: Subscription[Any] = Subscription(name, asyncio.Queue(maxsize=maxsize))
        self._state[name].subscribers.append(sub)
        return sub

    def latest(self, name: str) -> Any:
        """The last message published on ``name`` (None before the first)."""
        self._spec(name)
        return self._state[name].latest

    def age_s(self, name: str) -> float | None:
        """Seconds since the last message on ``name`` (None before the first)."""
        seen = self._state[self._spec(name).name].latest_ns
        return None if seen is None else (self.clock() - seen) * 1e-9

    def alive(self, name: str) -> bool:
        """Whether the last message is younger than the topic's staleness budget."""
        age = self.age_s(name)
        return age is not None and age <= self.specs[name].stale_s

    def snapshot(self) -> dict[str, dict[str, Any]]:
        """Per topic: messages published, age of the last, alive, drops per subscriber."""
        return {
            name: {
                "count": st.count,
                "age_s": None if (age := self.age_s(name)) is None else round(age, 3),
                "alive": self.alive(name),
                "dropped": [s.dropped for s in st.subscribers],
            }
            for name, st in self._state.items()
        }
