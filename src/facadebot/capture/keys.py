"""Every zenoh key of the capture stream, in one table (README "Capture stream and worker").

Keys live under ``[zenoh] key_prefix`` (``P``) and, for a robot's traffic, its id (``R``), so
several robots and workers share one zenoh network: a worker subscribes to ``P/*/capture``
and hears every robot; a robot hears only the acknowledgements addressed to it.

:data:`KEYS` is the table: each row's key shape, payload, direction and QoS/queue policy.
Code asks :class:`KeySpace` for concrete keys, wildcards and declared publishers with the
row's QoS, and never spells a key itself. README's copy is :func:`markdown_table`'s output
(a test compares them).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

import zenoh

Direction = Literal["robot → worker", "worker → robot", "worker → all", "robot → all", "query"]


@dataclass(frozen=True)
class KeySpec:
    """One row of the key table."""

    name: str
    pattern: str
    """With ``{prefix}``, ``{robot}``, ``{worker}``, ``{wall}`` placeholders."""
    payload: str
    direction: Direction
    policy: str
    congestion_name: Literal["block", "drop"] = "block"
    priority_name: Literal["data", "data_high"] = "data"
    express: bool = False

    # zenoh's enums are unhashable, so a frozen dataclass keeps their names.
    @property
    def congestion(self) -> zenoh.CongestionControl:
        return {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}[
            self.congestion_name
        ]

    @property
    def priority(self) -> zenoh.Priority:
        return {"data": zenoh.Priority.DATA, "data_high": zenoh.Priority.DATA_HIGH}[
            self.priority_name
        ]


KEYS: tuple[KeySpec, ...] = (
    KeySpec(
        "capture",
        "{prefix}/{robot}/capture",
        "framed capture (facadebot.capture.wire)",
        "robot → worker",
        "reliable, BLOCK; resent until acknowledged; worker queue `[worker] queue_frames`, when full the newest is dropped unacknowledged (the robot resends it)",
    ),
    KeySpec(
        "pass",
        "{prefix}/{robot}/pass",
        "PassComplete JSON",
        "robot → worker",
        "reliable, BLOCK, DATA_HIGH; resent until acknowledged; worker queue 256, drop newest",
        priority_name="data_high",
    ),
    KeySpec(
        "ack",
        "{prefix}/{robot}/ack",
        "Ack JSON",
        "worker → robot",
        "reliable, BLOCK, DATA_HIGH; robot queue 1024, drop newest (a lost ack only causes a resend)",
        priority_name="data_high",
    ),
    KeySpec(
        "worker_alive",
        "{prefix}/worker/{worker}/alive",
        "liveliness token",
        "worker → all",
        "presence; a new token makes every robot resend what is unacknowledged",
    ),
    KeySpec(
        "worker_status",
        "{prefix}/worker/{worker}/status",
        "WorkerStatus JSON",
        "worker → all",
        "latest value: DROP, every status_period_s; also answered as a query",
        congestion_name="drop",
    ),
    KeySpec(
        "mosaic",
        "{prefix}/{robot}/mosaic/{wall}",
        "MosaicReport JSON",
        "worker → all",
        "reliable, BLOCK; once per mosaic built or failed",
    ),
    KeySpec(
        "wall_status",
        "{prefix}/{robot}/wall/{wall}/status",
        "WallStatus JSON",
        "query",
        "queryable, the wall's shard owner replies; worker query queue 64, drop newest (the get times out)",
    ),
    KeySpec(
        "wall_mosaic",
        "{prefix}/{robot}/wall/{wall}/mosaic",
        "mosaic.png bytes",
        "query",
        "queryable; an error reply while no mosaic is built",
    ),
    KeySpec(
        "state",
        "{prefix}/{robot}/state",
        "robot state JSON",
        "robot → all",
        "latest value only: DROP, express",
        congestion_name="drop",
        express=True,
    ),
)
SPECS = {spec.name: spec for spec in KEYS}

_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass(frozen=True)
class KeySpace:
    """The concrete keys under one prefix (``[zenoh] key_prefix``)."""

    prefix: str

    def key(self, name: str, *, robot: str = "*", worker: str = "*", wall: int | str = "*") -> str:
        """The key (or, with a field left at ``*``, the wildcard) of row ``name``."""
        for value in (robot, worker, str(wall)):
            if value != "*" and not _CHUNK.match(value):
                raise ValueError(f"{value!r} is not a plain key chunk")
        return SPECS[name].pattern.format(prefix=self.prefix, robot=robot, worker=worker, wall=wall)

    def publisher(self, session: zenoh.Session, name: str, **fields: str | int) -> zenoh.Publisher:
        """A declared publisher for row ``name`` with the table's QoS."""
        spec = SPECS[name]
        return session.declare_publisher(
            self.key(name, **fields),  # type: ignore[arg-type]
            congestion_control=spec.congestion,
            priority=spec.priority,
            express=spec.express,
        )

    def parse(self, name: str, key: str) -> dict[str, str] | None:
        """The placeholders' values in ``key`` if it is row ``name``'s shape, else None."""
        pattern = SPECS[name].pattern
        regex = "^" + re.escape(pattern.replace("{prefix}", self.prefix)) + "$"
        for field in ("robot", "worker", "wall"):
            regex = regex.replace(re.escape("{" + field + "}"), f"(?P<{field}>[^/]+)")
        match = re.match(regex, key)
        return None if match is None else match.groupdict()


def markdown_table() -> str:
    """The key table as Markdown (README's copy is checked against it by a test)."""
    rows = [
        "| name | key expression | payload | direction | QoS / queue policy |",
        "| --- | --- | --- | --- | --- |",
    ]
    for spec in KEYS:
        pattern = (
            spec.pattern.replace("{prefix}", "P")
            .replace("{robot}", "R")
            .replace("{worker}", "W")
            .replace("{wall}", "WALL")
        )
        rows.append(
            f"| `{spec.name}` | `{pattern}` | {spec.payload} | {spec.direction} | {spec.policy} |"
        )
    return "\n".join(rows)
