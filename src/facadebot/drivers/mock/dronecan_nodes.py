"""Mock DroneCAN ESC and servo nodes on a python-can bus, behaving like real ones.

Each publishes its NodeStatus at 1 Hz; the ESC also publishes esc.Status at 10 Hz. Each obeys
its own command timeout (0.5 s, like a VESC): with no command for that long the output goes
to neutral by itself. A node made ``silent`` has fallen off the bus: it sends nothing and hears
nothing until it is made talkative again.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from facadebot.messages import EscStatus

from .. import dronecan_codec as codec


@dataclass
class MockNode:
    bus: Any
    node_id: int
    command_timeout_s: float = 0.5
    output: float = 0.0
    commands: int = 0
    last_command_t: float | None = None
    timed_out: asyncio.Event = field(default_factory=asyncio.Event)
    got_command: asyncio.Event = field(default_factory=asyncio.Event)
    history: list[float] = field(default_factory=list)
    silent: bool = False
    """Off the bus: no frames out, no commands in."""
    rpm: Callable[[], float] | None = None
    """The motor's speed its esc.Status reports (a simulated truck's wheels); without it, the
    output × 20000 (an unloaded motor)."""
    _tid: int = 0

    def _send(self, frames: list[tuple[int, bytes]]) -> None:
        import can

        if self.silent:
            return
        for cid, data in frames:
            self.bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=True))

    def command(self, value: float, now: float) -> None:
        if self.silent:
            return
        self.output = value
        self.commands += 1
        self.last_command_t = now
        self.history.append(value)
        self.timed_out.clear()
        self.got_command.set()

    def check_timeout(self, now: float) -> None:
        if self.last_command_t is not None and now - self.last_command_t > self.command_timeout_s:
            self.output = 0.0
            self.last_command_t = None
            self.timed_out.set()

    def tid(self) -> int:
        self._tid = (self._tid + 1) % 32
        return self._tid


async def run_nodes(
    bus: Any, esc: MockNode, servo: MockNode, *, esc_index: int = 0, servo_id: int = 0
) -> None:
    """Serve both nodes on ``bus`` until cancelled."""
    import can
    from dronecan.transport import Frame, Transfer

    loop = asyncio.get_running_loop()
    reader = can.AsyncBufferedReader()
    notifier = can.Notifier(bus, [reader], loop=loop)
    partial: dict[Any, list[Any]] = {}
    next_status = loop.time()
    next_telemetry = loop.time()
    uptime0 = loop.time()
    try:
        while True:
            try:
                async with asyncio.timeout(0.02):
                    msg = await reader.get_message()
            except TimeoutError:
                msg = None
            now = loop.time()
            if msg is not None and msg.is_extended_id:
                frame = Frame(msg.arbitration_id, bytes(msg.data))
                if frame.start_of_transfer:
                    partial[frame.transfer_key] = []
                if frame.transfer_key in partial:
                    partial[frame.transfer_key].append(frame)
                    if frame.end_of_transfer:
                        t = Transfer()
                        t.from_frames(partial.pop(frame.transfer_key))
                        if (
                            t.data_type_id == codec.ESC_RAW_COMMAND_DTID
                            and len(t.payload.cmd) > esc_index
                        ):
                            esc.command(t.payload.cmd[esc_index] / codec.RAW_COMMAND_MAX, now)
                        elif t.data_type_id == codec.ACTUATOR_ARRAY_COMMAND_DTID:
                            for c in t.payload.commands:
                                if c.actuator_id == servo_id:
                                    servo.command(float(c.command_value), now)
            esc.check_timeout(now)
            servo.check_timeout(now)
            if now >= next_status:
                next_status += 1.0
                for node in (esc, servo):
                    node._send(
                        codec.node_status(
                            int(now - uptime0), node_id=node.node_id, transfer_id=node.tid()
                        )
                    )
            if now >= next_telemetry:
                next_telemetry += 0.1
                rpm = round(esc.rpm() if esc.rpm is not None else esc.output * 20000)
                esc._send(
                    codec.esc_status(
                        EscStatus(
                            0,
                            esc.node_id,
                            esc_index,
                            rpm,
                            12.0,
                            abs(esc.output) * 8.0,
                            310.0,
                            0,
                            round(abs(esc.output) * 100),
                        ),
                        transfer_id=esc.tid(),
                    )
                )
    finally:
        notifier.stop()
