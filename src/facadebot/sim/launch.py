"""Running ``facadebot sim devices`` as a child process, for harnesses, tests and benchmarks.

:func:`launch` starts it with ``--json`` and waits for its readiness line (the device
manifest, printed once every device is up); :class:`SimProcess` talks to its control socket
and stops it with SIGINT, returning the run's summary (the last stdout line).
"""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from facadebot.errors import GiveUpError

from .control import request


@dataclass
class SimProcess:
    proc: subprocess.Popen[str]
    devices: dict[str, Any]
    """The manifest (``devices.json``)."""
    out: Path

    def control(self, obj: dict[str, Any]) -> dict[str, Any]:
        """One control request (see :mod:`.control`); a refused one raises."""
        reply = request(Path(self.devices["control"]["socket"]), obj)
        if not reply.get("ok"):
            raise GiveUpError(f"the simulator refused {obj}: {reply.get('error')}")
        return reply

    def state(self) -> dict[str, Any]:
        """The truth now."""
        state: dict[str, Any] = self.control({"state": True})["state"]
        return state

    def stop(self, timeout_s: float = 20.0) -> dict[str, Any]:
        """SIGINT, wait for the exit, and return its summary; a failed exit raises with its
        stderr."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, err = self.proc.communicate()
            raise GiveUpError(f"the simulator did not stop within {timeout_s:g} s: {err}") from None
        if self.proc.returncode != 0:
            raise GiveUpError(f"the simulator exited with {self.proc.returncode}: {err}")
        last: dict[str, Any] = json.loads(out.splitlines()[-1])
        summary: dict[str, Any] = last["summary"]
        return summary


def launch(
    out: Path,
    *args: str,
    timeout_s: float = 60.0,
    log: Path | None = None,
    env: dict[str, str] | None = None,
) -> SimProcess:
    """Start ``facadebot sim devices -o OUT --json ARGS…`` and return once it is ready (its
    first stdout line); a process that exits or stays silent for ``timeout_s`` (real seconds)
    raises. With ``log``, its stderr goes to that file (a long run must not fill an unread
    pipe); ``env`` is added to this process's environment (the clock: ``Timebase.environ``)."""
    stderr: Any = subprocess.PIPE
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        stderr = open(log, "ab")  # noqa: SIM115 - handed to the child, closed below
    proc = subprocess.Popen(
        [sys.executable, "-m", "facadebot.cli", "sim", "devices", "-o", str(out), "--json", *args],
        stdout=subprocess.PIPE,
        stderr=stderr,
        text=True,
        env=None if env is None else {**os.environ, **env},
    )
    if log is not None:
        stderr.close()
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else ""
    if not line:
        if proc.poll() is None:
            proc.kill()
        _, err = proc.communicate()
        raise GiveUpError(f"the simulator did not become ready within {timeout_s:g} s: {err}")
    return SimProcess(proc, json.loads(line)["devices"], out)
