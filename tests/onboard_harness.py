"""Running the real onboard daemon against the simulator, for the hardware-in-the-loop tests.

The simulator (``facadebot sim devices``) and the daemon (``facadebot onboard``) are separate
processes, as on the robot; the test reads what the daemon does from the outside only:

- its JSON-lines log (``--log-json``: mission transitions and failsafe events carry fields),
- the CAN bus itself (:class:`CanTap`: a second python-can bus on the same TTL-0 multicast
  group, decoding the daemon's ``esc.RawCommand`` frames with their arrival times),
- systemd's notification socket (:class:`NotifySocket`, test-owned),
- the spool and the state file it writes, and the simulator's truth.

Waits are on conditions of those external processes, polled with a deadline.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from facadebot.capture.message import CaptureMeta
from facadebot.capture.wire import decode_capture
from facadebot.drivers import dronecan_codec as codec
from facadebot.drivers.can_bus import open_can_bus
from facadebot.sim.launch import SimProcess, launch

from .host_traffic import TEST_CAN_GROUPS, TEST_CAN_PORTS

ROOT = Path(__file__).resolve().parent.parent
SIM_CONFIG = ROOT / "config" / "sim.toml"
DAEMON_NODE_ID = 100


def wait_for(
    condition: Callable[[], Any], timeout_s: float, what: str, poll_s: float = 0.05
) -> Any:
    """Poll ``condition`` until it returns something truthy; AssertionError naming ``what``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(poll_s)


class CanTap:
    """Every RawCommand the daemon sends, with the monotonic time it arrived here."""

    def __init__(self, channel: str, port: int) -> None:
        self.bus = open_can_bus("udp_multicast", channel, port=port)
        self.commands: list[tuple[int, float]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        from dronecan.transport import Frame, Transfer

        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is None or not msg.is_extended_id or msg.arbitration_id & 0x7F != DAEMON_NODE_ID:
                continue
            frame = Frame(msg.arbitration_id, bytes(msg.data))
            if not (frame.start_of_transfer and frame.end_of_transfer):
                continue
            transfer = Transfer()
            transfer.from_frames([frame])
            if transfer.data_type_id == codec.ESC_RAW_COMMAND_DTID and transfer.payload.cmd:
                value = transfer.payload.cmd[0] / codec.RAW_COMMAND_MAX
                with self._lock:
                    self.commands.append((time.monotonic_ns(), value))

    def since(self, t_ns: int) -> list[tuple[int, float]]:
        with self._lock:
            return [c for c in self.commands if c[0] >= t_ns]

    def first_neutral_after(self, t_ns: int) -> int | None:
        return next((t for t, v in self.since(t_ns) if v == 0.0), None)

    def driving_since(self, t_ns: int) -> bool:
        return any(v > 0.05 for _t, v in self.since(t_ns))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.bus.shutdown()


class NotifySocket:
    """A test-owned ``NOTIFY_SOCKET``, read continuously as systemd reads it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.1)
        self._messages: list[str] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except (TimeoutError, OSError):
                continue
            with self._lock:
                self._messages.append(data.decode("utf-8"))

    @property
    def messages(self) -> list[str]:
        with self._lock:
            return list(self._messages)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


@dataclass
class Daemon:
    proc: subprocess.Popen[bytes]
    log_path: Path
    config: Path
    _offset: int = 0
    records: list[dict[str, Any]] = field(default_factory=list)

    def read(self) -> list[dict[str, Any]]:
        """Every log record so far (JSON lines; anything else is kept as a message)."""
        with open(self.log_path, "rb") as f:
            f.seek(self._offset)
            data = f.read()
        cut = data.rfind(b"\n") + 1
        self._offset += cut
        for line in data[:cut].decode("utf-8", "replace").splitlines():
            try:
                self.records.append(json.loads(line))
            except json.JSONDecodeError:
                self.records.append({"msg": line, "level": "RAW"})
        return self.records

    def transitions(self) -> list[tuple[str, str, str]]:
        return [
            (r["mission_from"], r["mission_to"], r["msg"]) for r in self.read() if "mission_to" in r
        ]

    def reached(self, state: str, after: int = 0) -> str | None:
        """The message of the first transition into ``state`` after the ``after``-th one."""
        found = [m for _f, to, m in self.transitions()[after:] if to == state]
        return found[0] if found else None

    def logged(self, text: str) -> str | None:
        return next((r["msg"] for r in self.read() if text in r.get("msg", "")), None)

    def signal(self, sig: int) -> None:
        self.proc.send_signal(sig)

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()


def start_sim(out: Path, *args: str, bus: int = 1, env: dict[str, str] | None = None) -> SimProcess:
    """The simulator on test CAN bus ``bus`` (a group and port of the test session's); ``env``
    added to its environment (a clock: ``Timebase.environ()``)."""
    return launch(
        out,
        "--config",
        str(SIM_CONFIG),
        "--can-channel",
        TEST_CAN_GROUPS[bus],
        "--can-port",
        str(TEST_CAN_PORTS[bus]),
        *args,
        env=env,
    )


def operator_robot_config(sim: SimProcess, out: Path, gcs_port: int) -> Path:
    """``out``: the simulator's robot config with ``[scan] start = "operator"`` (the daemon
    waits for a ground station's arm and AUTO) and its ground-station link sending to
    loopback UDP ``gcs_port``."""
    import tomli_w

    from facadebot.config import load_config

    config = load_config(Path(sim.devices["robot_config"]), kind="robot")
    data = config.model_dump(mode="json", exclude_none=True)
    data["scan"]["start"] = "operator"
    data["gcs"]["url"] = f"udpout:127.0.0.1:{gcs_port}"
    out.write_text(tomli_w.dumps(data))
    return out


def start_daemon(
    config: Path,
    log_path: Path,
    *,
    notify: NotifySocket | None = None,
    watchdog_usec: int = 2_000_000,
    extra_env: dict[str, str] | None = None,
) -> Daemon:
    env = {**os.environ, **(extra_env or {})}
    if notify is not None:
        env["NOTIFY_SOCKET"] = str(notify.path)
        env["WATCHDOG_USEC"] = str(watchdog_usec)
    with open(log_path, "ab") as log:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "facadebot.cli",
                "-v",
                "--log-json",
                "onboard",
                "--config",
                str(config),
            ],
            stdout=log,
            stderr=log,
            env=env,
        )
    return Daemon(proc, log_path, config)


def spool_captures(spool_dir: Path) -> list[CaptureMeta]:
    """The metadata of every capture still in the spool, in sequence order."""
    metas = []
    for path in sorted((spool_dir / "frames").glob("*.cap")):
        metas.append(decode_capture(path.read_bytes()).meta)
    return metas
