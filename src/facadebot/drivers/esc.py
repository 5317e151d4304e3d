"""Drive ESC and steering servo over DroneCAN, through python-can.

While it runs, the driver streams ``esc.RawCommand`` (throttle) and ``actuator.ArrayCommand``
(steering) at ``command_rate_hz`` (50 Hz) from a thread of its own (absolute deadlines, so the
period does not wait for a busy event loop), paused while the event loop has not run for
``LOOP_STALE_S`` — so that if this process stalls or dies the ESC's own command timeout stops
the truck; :meth:`neutral` sends explicit neutral commands at
once, and so does leaving :meth:`run`. Our own ``NodeStatus`` goes out at 1 Hz. Every node's
``NodeStatus`` is watched: one silent for ``node_timeout_s`` (3 s) makes the driver ``lost``
with the node named, and it stays ``lost`` (however much the other nodes talk) until that node
is heard again — the driver's health is the worst of its nodes'; ``esc.Status`` telemetry is
published as
:class:`~facadebot.messages.EscStatus`. A send that fails (``CanOperationError``, e.g.
ENOBUFS on a full socketcan queue) is retried on the next period; ``MAX_SEND_FAILURES`` in a
row is a lost link, and the bus is reopened with backoff.

python-can's asyncio path is its ``Notifier`` (a reader thread handing frames to the loop);
our code only awaits ``AsyncBufferedReader``.
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from typing import Any

from facadebot import timebase
from facadebot.errors import InputError
from facadebot.messages import EscStatus, NodeStatus

from . import dronecan_codec as codec
from .base import Driver, Health, LinkError
from .can_bus import DEFAULT_HOP_LIMIT, DEFAULT_PORT, open_can_bus

log = logging.getLogger(__name__)

MAX_SEND_FAILURES = 25
LOOP_STALE_S = 0.1
"""The stream thread pauses while the event loop has not run for this long (5 periods)."""
_SEND_FAILING: Any = object()
"""Put on the reader's queue when sends keep failing: the reading loop reopens the bus."""


def check_command(
    throttle: float, steering: float, names: tuple[str, str] = ("throttle", "steering")
) -> None:
    """:class:`InputError` unless both are within −1 … 1 (``names`` say what to call them)."""
    for name, v in zip(names, (throttle, steering), strict=True):
        if not -1.0 <= v <= 1.0:  # NaN fails this too
            raise InputError(f"{name} must be within −1 … 1 (got {v})")


class EscDriver(Driver):
    name = "esc"

    def __init__(
        self,
        *,
        interface: str = "socketcan",
        channel: str = "can0",
        bitrate: int = 1_000_000,
        node_id: int = 100,
        esc_index: int = 0,
        servo_actuator_id: int = 0,
        command_rate_hz: float = 50.0,
        node_timeout_s: float = 3.0,
        publish_node_status: bool = False,
        slcan_open_delay_s: float = 2.0,
        hop_limit: int = DEFAULT_HOP_LIMIT,
        port: int = DEFAULT_PORT,
        stream_priority: int = 0,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.interface, self.channel, self.bitrate = interface, channel, bitrate
        self.node_id, self.esc_index, self.servo_actuator_id = node_id, esc_index, servo_actuator_id
        self.period_s = 1.0 / command_rate_hz
        self.node_timeout_s = node_timeout_s
        self.publish_node_status = publish_node_status
        """Also put every node's NodeStatus on the queue (``probe esc``), not only esc.Status."""
        self.slcan_open_delay_s = slcan_open_delay_s
        """slcan: wait after opening the serial port (USB adapters that reset on open)."""
        self.hop_limit = hop_limit
        self.stream_priority = stream_priority
        """SCHED_FIFO priority of the stream thread (0: the normal scheduler)."""
        self.port = port
        """udp_multicast: the UDP port (it, not the group, separates buses on one host)."""
        """udp_multicast: 0 keeps the frames on this host (see :mod:`.can_bus`)."""
        self.throttle = 0.0
        self.steering = 0.0
        self.nodes: dict[int, tuple[int, NodeStatus]] = {}
        self.decoder = codec.FrameDecoder()
        self.sent_frames = 0
        self.send_failures = 0
        self.last_send_error = ""
        self.command_times: list[float] = []
        """``timebase.monotonic()`` of the last 1000 command periods (for the jitter benchmarks;
        appended by the stream thread: copy it with ``list()`` before reading)."""
        self._bus: Any = None
        self._notifier: Any = None
        self._reader: Any = None
        self._tids: dict[str, int] = {}
        self.last_sent: tuple[float, float] | None = None
        """Throttle and steering of the last command pair handed to the bus."""
        self.stream_paused = 0
        """Periods not sent because the event loop had stalled (see :data:`LOOP_STALE_S`)."""
        self._loop_beat = timebase.monotonic()
        self._send_lock = threading.RLock()
        """Serialises sends of the loop and of :meth:`neutral_from_thread`."""
        self._started_ns = self.clock()

    # ----------------------------------------------------------------------- API

    def set(self, throttle: float, steering: float) -> None:
        """Throttle and steering in −1 … 1 (0 is neutral); streamed from the next period on."""
        check_command(throttle, steering)
        self.throttle, self.steering = throttle, steering

    def neutral(self) -> None:
        """Neutral now: set zero and send the commands immediately, not at the next period."""
        self.throttle = self.steering = 0.0
        self.send_now()

    def keep_neutral(self) -> None:
        """Neutral: sent at once unless neutral is what the bus was last sent (then the stream
        repeats it at its period) — for callers that ask for neutral at the control rate."""
        self.throttle = self.steering = 0.0
        if self.last_sent != (0.0, 0.0):
            self.send_now()

    def send_now(self) -> None:
        """Send the current throttle and steering at once (the stream goes on at its period)."""
        if self._bus is not None:
            self._send_commands()

    def neutral_from_thread(self) -> None:
        """Neutral from another thread, while the event loop may be stalled (the daemon's
        loop-stall watchdog): the send is serialised with the loop's by a lock."""
        self.throttle = self.steering = 0.0
        self.send_now()

    # ----------------------------------------------------------------------- Driver

    async def open(self) -> None:
        import can

        try:
            # In a thread: opening can block (slcan waits for an adapter that resets on open).
            self._bus = await asyncio.to_thread(
                open_can_bus,
                self.interface,
                self.channel,
                bitrate=self.bitrate,
                hop_limit=self.hop_limit,
                port=self.port,
                slcan_open_delay_s=self.slcan_open_delay_s,
            )
        except (can.CanError, OSError, ValueError, ImportError) as err:
            raise LinkError(f"{self.interface}:{self.channel}: {err}") from err
        import dronecan  # noqa: F401 - load the DSDL now, not inside the first 20 ms period

        self._reader = can.AsyncBufferedReader()
        self._notifier = can.Notifier(self._bus, [self._reader], loop=asyncio.get_running_loop())
        self.send_failures = 0

    async def read_some(self) -> Any:
        msg = await self._reader.get_message()
        if msg is _SEND_FAILING:
            raise LinkError(
                f"{self.interface}:{self.channel}: CAN send failing "
                f"({self.send_failures} in a row: {self.last_send_error})"
            )
        return msg

    def close(self) -> None:
        with self._send_lock:  # first, so the stream thread sends nothing more (not mid-send)
            bus, self._bus = self._bus, None
        if self._notifier is not None:
            self._notifier.stop()  # joins its reader thread: can take the bus's recv timeout
            self._notifier = None
        if bus is not None:
            bus.shutdown()

    def decode(self, data: Any) -> None:
        if not data.is_extended_id:
            return  # DroneCAN uses 29-bit ids only
        if data.arbitration_id & 0x7F == self.node_id:
            return  # our own frames, echoed by interfaces that loop back (udp_multicast)
        try:
            msg = self.decoder.push(data.arbitration_id, bytes(data.data), self.clock())
        except codec.DroneCanError as err:
            self.rejected(1, str(err))
            return
        if isinstance(msg, NodeStatus):
            self.nodes[msg.node_id] = (self.clock(), msg)  # before accepted(): it re-judges health
        self.accepted()
        if isinstance(msg, NodeStatus):
            if self.publish_node_status:
                self.publish(msg)
        elif isinstance(msg, EscStatus):
            self.publish(msg)

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Read and stream at once; neutral commands go out when this is cancelled."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(super().run(started))
            tg.create_task(self._stream())

    def on_stop(self) -> None:
        """Leaving :meth:`run`: neutral on the bus before it closes."""
        self.throttle = self.steering = 0.0
        if self._bus is not None:
            self._send_commands()

    # ----------------------------------------------------------------------- node health

    def faults(self, now_ns: int) -> list[tuple[Health, str]]:
        """Lost while sends keep failing, or while any node we have heard from is silent for
        more than node_timeout_s."""
        found: list[tuple[Health, str]] = []
        if self.send_failures >= MAX_SEND_FAILURES:
            found.append(
                (
                    Health.LOST,
                    f"CAN send failing ({self.send_failures} in a row: {self.last_send_error})",
                )
            )
        silent = sorted(
            (nid, (now_ns - seen) * 1e-9)
            for nid, (seen, _s) in self.nodes.items()
            if (now_ns - seen) * 1e-9 > self.node_timeout_s
        )
        if silent:
            which = (
                f"node {silent[0][0]} silent for {silent[0][1]:.1f} s"
                if len(silent) == 1
                else "nodes " + ", ".join(f"{nid} ({age:.1f} s)" for nid, age in silent) + " silent"
            )
            found.append((Health.LOST, f"{which} (timeout {self.node_timeout_s:g} s)"))
        return found

    def next_fault_s(self, now_ns: int) -> float | None:
        left = [
            self.node_timeout_s - (now_ns - seen) * 1e-9
            for seen, _s in self.nodes.values()
            if (now_ns - seen) * 1e-9 <= self.node_timeout_s
        ]
        return min(left) if left else None

    def check_nodes(self) -> float | None:
        """The same as :meth:`check_health` (the node rule is one of its conditions)."""
        return self.check_health()

    # ----------------------------------------------------------------------- streaming

    async def _stream(self) -> None:
        """Run the command stream's thread for as long as this task runs."""
        loop = asyncio.get_running_loop()
        stop = threading.Event()
        thread = threading.Thread(
            target=self._stream_thread, args=(loop, stop), name="esc-stream", daemon=True
        )
        thread.start()
        try:
            while True:  # the loop's beat: the thread streams only while the loop runs
                self._loop_beat = timebase.monotonic()
                await asyncio.sleep(self.period_s)
        finally:
            stop.set()
            await asyncio.to_thread(thread.join, 1.0)

    def _stream_thread(self, loop: asyncio.AbstractEventLoop, stop: threading.Event) -> None:
        """The 50 Hz stream, on its own thread against absolute deadlines: an event loop busy
        with a frame or an EKF step does not delay it, and its sleeps are not rounded to the
        loop's millisecond timer (measured: bench/runtime.py, bench/drivers.py). It pauses
        while the loop has not beaten for ``LOOP_STALE_S``: a stalled or dead process falls
        silent, and the ESC's own command timeout stops the truck, as a loop-driven stream
        would."""
        self._realtime()
        next_t = timebase.monotonic()
        next_status = next_t
        while True:
            next_t += self.period_s
            now = timebase.monotonic()
            if now - next_t > self.period_s:
                next_t = now  # after a stall, skip the missed periods instead of bursting them
            if timebase.wait(stop, max(0.0, next_t - now)):
                return
            if self._bus is None:
                next_t = timebase.monotonic()
                continue
            if timebase.monotonic() - self._loop_beat > LOOP_STALE_S:
                self.stream_paused += 1
                continue
            self.command_times.append(timebase.monotonic())
            del self.command_times[:-1000]
            self._send_commands(loop)
            if timebase.monotonic() >= next_status:
                next_status += 1.0
                uptime = int((self.clock() - self._started_ns) * 1e-9)
                health = 0 if self.health == Health.OK else 1
                self._send(
                    codec.node_status(
                        uptime, node_id=self.node_id, transfer_id=self._tid("status"), health=health
                    ),
                    loop,
                )

    def _realtime(self) -> None:
        """On the stream thread: SCHED_FIFO at ``stream_priority``, where allowed. The thread
        still needs the GIL to send — the daemon shortens the interpreter's switch interval so
        that a busy loop hands it over within a millisecond."""
        if self.stream_priority <= 0 or not hasattr(os, "sched_setscheduler"):
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.stream_priority))
        except OSError as err:
            log.warning(
                "esc: the command stream runs at normal priority: SCHED_FIFO %d refused (%s); "
                "allow it with LimitRTPRIO=%d in the unit, or set [devices.can] "
                "stream_priority = 0",
                self.stream_priority,
                err.strerror,
                self.stream_priority,
            )

    def _send_commands(self, loop: asyncio.AbstractEventLoop | None = None) -> None:
        with self._send_lock:  # transfer ids too: the stream and the loop-stall threads send
            throttle, steering = self.throttle, self.steering
            raw = [0] * (self.esc_index + 1)
            raw[self.esc_index] = round(throttle * codec.RAW_COMMAND_MAX)
            sent = self._send(
                codec.esc_raw_command(raw, node_id=self.node_id, transfer_id=self._tid("esc")),
                loop,
            )
            sent &= self._send(
                codec.actuator_array_command(
                    self.servo_actuator_id,
                    steering,
                    node_id=self.node_id,
                    transfer_id=self._tid("servo"),
                ),
                loop,
            )
            self.last_sent = (throttle, steering) if sent else None

    def _send(
        self, frames: list[tuple[int, bytes]], loop: asyncio.AbstractEventLoop | None = None
    ) -> bool:
        """Send frames; True when all were handed to the bus. ``loop`` is the event loop when
        called from another thread (the failing link is then handed to it, not judged here)."""
        import can

        try:
            with self._send_lock:
                bus = self._bus
                if bus is None:
                    return False
                for can_id, data in frames:
                    bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=True))
                    self.sent_frames += 1
            self.send_failures = 0
            return True
        except (can.CanError, OSError) as err:
            self.send_failures += 1
            self.last_send_error = str(err)
            if self.send_failures == MAX_SEND_FAILURES:
                if loop is None:
                    self._send_failing()
                else:
                    loop.call_soon_threadsafe(self._send_failing)
            return False

    def _send_failing(self) -> None:
        """Sends keep failing: lost now (a fault), and the reading loop reopens the bus."""
        self._update_health(self.clock())
        if self._reader is not None:
            self._reader.on_message_received(_SEND_FAILING)

    def _tid(self, stream: str) -> int:
        tid = self._tids.get(stream, 0)
        self._tids[stream] = (tid + 1) % 32
        return tid
