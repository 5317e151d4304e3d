"""Shared pieces of the capture-stream tests: small frames, metadata, loopback endpoints, and
the worker / router / robot processes with a test-owned sd_notify socket as their readiness
handshake."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from facadebot.camera_geometry import Intrinsics
from facadebot.capture.encoding import encode_image
from facadebot.capture.message import CaptureMeta

ROOT = Path(__file__).resolve().parent.parent


def free_endpoint() -> str:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"


def small_image(seed: int, width: int = 64, height: int = 48) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 255, (height, width, 3), dtype=np.uint8)


def small_jpeg(seed: int) -> bytes:
    return encode_image(small_image(seed), "jpeg", jpeg_quality=80)


def meta_doc(
    seq: int, *, robot: str = "truck-1", wall: int = 2, encoding: str = "jpeg"
) -> dict[str, Any]:
    k = Intrinsics.from_fov(60.0, 46.8, 64, 48)
    return {
        "schema": 1,
        "robot_id": robot,
        "seq": seq,
        "wall": {"id": wall, "start_m": [10.0, -20.0], "end_m": [10.0, 20.0], "height_m": 15.0},
        "span_m": [4.0, 16.0],
        "guard_id": 3,
        "shot": 0,
        "t_mono_ns": 1_000 + seq,
        "t_utc_s": 1_797_000_000.0 + seq,
        "pose": {
            "x_m": 1.5,
            "y_m": -2.0,
            "yaw_rad": 0.3,
            "covariance": [[0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.001]],
            "lat_deg": 42.36,
            "lon_deg": -71.09,
        },
        "ptz": {"pan_deg": 35.0, "tilt_deg": 15.0, "zoom": 0},
        "camera": {**k.to_dict(), "mount_height_m": 0.5, "mount_forward_m": 0.0},
        "encoding": encoding,
    }


def make_meta(seq: int, **kw: Any) -> CaptureMeta:
    return CaptureMeta.from_json(json.dumps(meta_doc(seq, **kw)))


def wait_for(
    predicate: Callable[[], Any], timeout_s: float, what: str, every_s: float = 0.05
) -> Any:
    """Poll ``predicate`` until truthy (an external process has no other handshake)."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(every_s)


class NotifySocket:
    """A test-owned sd_notify socket: what a process sends to $NOTIFY_SOCKET arrives here."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.messages: list[str] = []

    def wait(self, field: str, timeout_s: float, alive: Callable[[], bool] = lambda: True) -> str:
        """The next message carrying ``field`` (e.g. ``READY=1``), while ``alive()``."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or not alive():
                raise AssertionError(
                    f"no {field} on {self.path} within {timeout_s} s: {self.messages[-3:]}"
                )
            self.sock.settimeout(min(left, 0.2))
            try:
                data = self.sock.recv(65536).decode("utf-8")
            except TimeoutError:
                continue
            self.messages.append(data)
            if field in data.split("\n"):
                return data

    def close(self) -> None:
        self.sock.close()


class Process:
    """A facadebot process in its own session (process group), ready once it said READY=1."""

    def __init__(self, args: list[str], workdir: Path, name: str, *, ready: bool = True) -> None:
        self.name = name
        # A short folder of its own: a Unix socket path must fit 108 bytes.
        self._notify_dir = Path(tempfile.mkdtemp(prefix="fbn-"))
        self.notify = NotifySocket(self._notify_dir / "notify")
        self.log_path = workdir / f"{name}.log"
        env = {**os.environ, "NOTIFY_SOCKET": str(self.notify.path)}
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "facadebot.cli", *args],
            cwd=ROOT,
            env=env,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
        if ready:
            try:
                self.notify.wait("READY=1", 30, alive=lambda: self.proc.poll() is None)
            except AssertionError:
                self.stop()
                raise AssertionError(f"{name} not ready:\n{self.log()}") from None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill9(self) -> None:
        """SIGKILL the process and whatever it started (its process group)."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)

    def stop(self, timeout_s: float = 15) -> int:
        """SIGTERM, wait; SIGKILL the group if it does not end."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(10)
        self._log.close()
        self.notify.close()
        shutil.rmtree(self._notify_dir, ignore_errors=True)
        return self.proc.returncode

    def wait(self, timeout_s: float) -> int:
        return self.proc.wait(timeout_s)


def worker_toml(
    path: Path,
    store: Path,
    *,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
    mode: str = "peer",
    max_bytes: int | None = None,
    worker_id: str = "worker-0",
    level: str = "info",
    shard: tuple[int, int] = (0, 1),
) -> Path:
    lines = [
        "[zenoh]",
        f'mode = "{mode}"',
        f"listen = {json.dumps(listen or [])}",
        f"connect = {json.dumps(connect or [])}",
        "[worker]",
        f'id = "{worker_id}"',
        "status_period_s = 0.2",
        "[store]",
        f'dir = "{store}"',
        "min_free_bytes = 0",
        *([f"max_bytes = {max_bytes}"] if max_bytes else []),
        "[shard]",
        f"index = {shard[0]}",
        f"count = {shard[1]}",
        "[logging]",
        f'level = "{level}"',
    ]
    path.write_text("\n".join(lines) + "\n")
    return path
