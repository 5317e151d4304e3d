"""The simulator's control socket: fault injection and truth queries as JSON lines.

A UNIX domain stream socket (``OUT/control.sock``). Each request is one JSON object on one
line; each gets one reply line, ``{"ok": true, …}`` or ``{"ok": false, "error": "…"}``:

- ``{"fault": NAME}`` or ``{"fault": NAME, "duration_s": 20}`` — start a fault (one of
  :data:`FAULTS`), cleared by itself after the duration; the reply lists the active faults;
- ``{"clear": NAME}`` or ``{"clear": "all"}`` — end a fault;
- ``{"state": true}`` — the current truth (pose, speed, steering, PTZ, faults, collisions);
- ``{"watch": true}`` — from now on this connection also receives every event (fault started
  or cleared, collision, harness event due) as ``{"event": …}`` lines.

Anything else — not UTF-8, not JSON, not an object, an unknown key or fault, a line over
:data:`MAX_LINE` bytes — gets an error reply naming the problem; an over-long line also ends
that connection. The simulator never stops because of what a client sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

from facadebot.errors import InputError

log = logging.getLogger(__name__)

FAULTS: dict[str, str] = {
    "gps_unplug": "the GPS's USB serial adapter is pulled: its pty closes, the driver's reads "
    "fail; cleared: plugged back in (a new pty at the same path)",
    "gps_silent": "the GPS sends nothing; the port stays open",
    "gps_dropout": "the GPS loses its fix: sentences go on with GGA quality 0, RMC status V "
    "and empty positions",
    "gps_pull": "a reflection pulls the GPS fix toward the nearest building: it jumps to 0.2 m "
    "from the wall and keeps that offset, toward the nearest wall, until cleared",
    "esc_silent": "the ESC node is dead: no NodeStatus, no esc.Status, the motor stops",
    "servo_silent": "the steering servo node is dead: no NodeStatus, the wheels centre",
    "imu_heartbeat_off": "the sensor board sends no HEARTBEAT; its other streams go on",
    "imu_silent": "the sensor board sends nothing at all",
    "camera_stop": "the camera stream sends no frames; open connections stay open",
    "ptz_unplug": "the PTZ's serial adapter is pulled; cleared: plugged back in",
}
"""Every fault the simulator injects: name → what it does."""

MAX_LINE = 65536


class ControlError(InputError):
    """A control request that cannot be carried out; its message is the error reply."""


@dataclass(frozen=True)
class Request:
    kind: Literal["fault", "clear", "state", "watch"]
    name: str = ""
    duration_s: float | None = None


def parse_request(line: bytes) -> Request:
    """One request line → :class:`Request`; a :class:`ControlError` naming the problem."""
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ControlError(f"request is not UTF-8 (byte {err.start})") from err
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as err:
        raise ControlError(f"request is not JSON: {err.msg} (column {err.colno})") from err
    if not isinstance(obj, dict):
        raise ControlError(f"a request is a JSON object (got {type(obj).__name__})")
    keys = set(obj)
    if "fault" in obj:
        if not keys <= {"fault", "duration_s"}:
            raise ControlError(f"unknown key(s) {sorted(keys - {'fault', 'duration_s'})}")
        name = obj["fault"]
        if not isinstance(name, str) or name not in FAULTS:
            raise ControlError(f"unknown fault {name!r} (known: {', '.join(FAULTS)})")
        duration = obj.get("duration_s")
        if duration is not None and (
            isinstance(duration, bool)
            or not isinstance(duration, int | float)
            or not math.isfinite(duration)
            or duration <= 0
        ):
            raise ControlError(
                f"duration_s must be a positive number of seconds (got {duration!r})"
            )
        return Request("fault", name, None if duration is None else float(duration))
    if keys == {"clear"}:
        name = obj["clear"]
        if not isinstance(name, str) or (name not in FAULTS and name != "all"):
            raise ControlError(f"cannot clear {name!r} (known: all, {', '.join(FAULTS)})")
        return Request("clear", name)
    if keys == {"state"} and obj["state"] is True:
        return Request("state")
    if keys == {"watch"} and obj["watch"] is True:
        return Request("watch")
    raise ControlError(
        'unknown request (one of {"fault": NAME, "duration_s": S}, {"clear": NAME}, '
        '{"state": true}, {"watch": true})'
    )


class Controlled(Protocol):
    """What the control socket drives (the simulator)."""

    def inject(self, name: str, duration_s: float | None) -> None: ...

    def clear(self, name: str) -> None: ...

    def active_faults(self) -> list[str]: ...

    def state(self) -> dict[str, Any]: ...


@dataclass
class ControlServer:
    """Serves :class:`Controlled` on a UNIX socket; :meth:`announce` sends events to watchers."""

    target: Controlled
    path: Path
    _watchers: set[asyncio.Queue[dict[str, Any]]] | None = None
    _server: asyncio.AbstractServer | None = None

    async def start(self) -> None:
        self._watchers = set()
        if self.path.is_socket():
            self.path.unlink()  # a stale socket of a killed run
        self._server = await asyncio.start_unix_server(self._serve, self.path, limit=MAX_LINE)

    async def close(self) -> None:
        if self._server is not None:
            self._server.close()
            # 3.12+ waits for the handlers too; each ends when its connection closes.
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(1.0):
                    await self._server.wait_closed()
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def announce(self, event: dict[str, Any]) -> None:
        """Queue ``event`` for every watching connection (a slow watcher loses its oldest)."""
        for queue in self._watchers or ():
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(event)

    def handle(self, line: bytes) -> tuple[dict[str, Any], bool]:
        """The reply to one request line, and whether the connection now watches events."""
        try:
            req = parse_request(line)
            if req.kind == "fault":
                self.target.inject(req.name, req.duration_s)
                return {"ok": True, "fault": req.name, "active": self.target.active_faults()}, False
            if req.kind == "clear":
                self.target.clear(req.name)
                return {
                    "ok": True,
                    "cleared": req.name,
                    "active": self.target.active_faults(),
                }, False
            if req.kind == "state":
                return {"ok": True, "state": self.target.state()}, False
            return {"ok": True, "watching": True}, True
        except ControlError as err:
            return {"ok": False, "error": str(err)}, False

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        events: asyncio.Queue[dict[str, Any]] = asyncio.Queue(maxsize=256)
        """Events for this connection once it watches; a slow reader loses the oldest."""

        def send(obj: dict[str, Any]) -> None:
            writer.write((json.dumps(obj) + "\n").encode())

        try:
            async with asyncio.TaskGroup() as tg:
                forward = tg.create_task(self._forward(events, send, writer))
                try:
                    await self._requests(reader, writer, events, send)
                finally:
                    forward.cancel()
        except* (ConnectionError, OSError) as group:
            log.debug("control connection ended: %s", group.exceptions[0])
        finally:
            if self._watchers is not None:
                self._watchers.discard(events)
            writer.close()

    async def _requests(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        events: asyncio.Queue[dict[str, Any]],
        send: Callable[[dict[str, Any]], None],
    ) -> None:
        while True:
            try:
                line = await reader.readuntil(b"\n")
            except asyncio.IncompleteReadError as err:
                if err.partial.strip():
                    send(self.handle(err.partial)[0])
                    await writer.drain()
                return
            except asyncio.LimitOverrunError:
                send({"ok": False, "error": f"request longer than {MAX_LINE} bytes; closing"})
                await writer.drain()
                return
            if not line.strip():
                continue
            reply, watch = self.handle(line)
            if watch and self._watchers is not None:
                self._watchers.add(events)
            send(reply)
            await writer.drain()

    async def _forward(
        self,
        events: asyncio.Queue[dict[str, Any]],
        send: Callable[[dict[str, Any]], None],
        writer: asyncio.StreamWriter,
    ) -> None:
        while True:
            send(await events.get())
            await writer.drain()


def request(path: Path, obj: dict[str, Any], timeout_s: float = 5.0) -> dict[str, Any]:
    """Send one request to a running simulator's control socket and return its reply
    (blocking; for tests, benchmarks and scripts)."""
    import socket

    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout_s)
        sock.connect(str(path))
        sock.sendall((json.dumps(obj) + "\n").encode())
        data = b""
        while not data.endswith(b"\n"):
            chunk = sock.recv(65536)
            if not chunk:
                break
            data += chunk
    reply: dict[str, Any] = json.loads(data)
    return reply
