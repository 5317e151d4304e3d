"""One logging format for every facadebot process.

Text lines for people (``2026-12-13T09:50:43.123Z INFO facadebot.world.buildings: message``)
or JSON lines for machines (``--log-json``): one object per line with ``ts`` (UTC, ISO 8601),
``level``, ``logger``, ``msg`` and any ``extra`` fields the call passed.

Our loggers (``facadebot.*``) and everyone else's have separate levels, so that ``-vv`` shows
our debug lines without matplotlib's font manager; and :func:`native_stderr_to_log` turns what
C libraries write straight to file descriptor 2 (libpng's ``Read Error``, OpenCV's
``[ WARN:…]``) into log records, so that stderr carries only our format (``--log-json`` stays
parseable).
"""

from __future__ import annotations

import io
import json
import logging
import os
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, TextIO

# Attributes every LogRecord has; anything else on a record came from ``extra=``.
_RECORD_ATTRS = frozenset(vars(logging.makeLogRecord({}))) | {"message", "asctime"}


def _utc_iso(created: float) -> str:
    secs = int(created)
    millis = int((created - secs) * 1000)
    return time.strftime("%Y-%m-%dT%H:%M:%S", time.gmtime(secs)) + f".{millis:03d}Z"


class TextFormatter(logging.Formatter):
    """``<UTC time> <LEVEL> <logger>: <message>`` with extras appended as ``key=value``."""

    def format(self, record: logging.LogRecord) -> str:
        extras = {k: v for k, v in vars(record).items() if k not in _RECORD_ATTRS}
        line = f"{_utc_iso(record.created)} {record.levelname} {record.name}: {record.getMessage()}"
        if extras:
            line += " " + " ".join(f"{k}={v!r}" for k, v in sorted(extras.items()))
        if record.exc_info:
            line += "\n" + self.formatException(record.exc_info)
        return line


class JsonFormatter(logging.Formatter):
    """One JSON object per line; values that JSON cannot hold are written with ``str``."""

    def format(self, record: logging.LogRecord) -> str:
        obj: dict[str, Any] = {
            "ts": _utc_iso(record.created),
            "level": record.levelname,
            "logger": record.name,
            "msg": record.getMessage(),
        }
        for key, value in vars(record).items():
            if key not in _RECORD_ATTRS:
                obj[key] = value
        if record.exc_info:
            obj["exc"] = self.formatException(record.exc_info)
        return json.dumps(obj, default=str)


def setup_logging(
    level: int = logging.INFO,
    *,
    json_lines: bool = False,
    stream: TextIO | None = None,
    third_party_level: int = logging.WARNING,
) -> None:
    """Install one handler on the root logger, replacing any that were there: ``facadebot.*``
    records from ``level`` up, everyone else's (matplotlib, PIL, asyncio, …) from
    ``third_party_level`` up. Python warnings become records of ``py.warnings``."""
    handler = logging.StreamHandler(stream if stream is not None else sys.stderr)
    handler.setFormatter(JsonFormatter() if json_lines else TextFormatter())
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(third_party_level)
    logging.getLogger("facadebot").setLevel(level)
    logging.captureWarnings(True)


NATIVE_LOGGER = "facadebot.native"
"""The logger that lines C libraries wrote to stderr come out of (at INFO: shown with ``-v``)."""


@contextmanager
def native_stderr_to_log(level: int = logging.INFO) -> Iterator[None]:
    """While inside, whatever is written to file descriptor 2 — by C libraries, which bypass
    ``sys.stderr`` — is logged line by line through :data:`NATIVE_LOGGER`; ``sys.stderr``
    itself is pointed at the real stderr for the duration, so our own log lines, progress bars
    and error messages are not affected.

    File descriptor 2 goes to an unlinked temporary file that a thread reads every 0.1 s (and
    once more at the end). Not a pipe: a C library holds the GIL while it writes, so once a
    pipe's buffer filled it would wait for a reader thread that cannot run.

    Only where ``sys.stderr`` is the process's own (not under a test's capture, which
    replaced it): elsewhere it does nothing."""
    original = sys.stderr
    native = original is sys.__stderr__ and original is not None
    if not native:
        yield
        return
    original.flush()
    real = os.dup(2)
    with tempfile.TemporaryFile() as spool:
        os.dup2(spool.fileno(), 2)
        sys.stderr = io.TextIOWrapper(
            io.FileIO(real, "w"),
            encoding=original.encoding or "utf-8",
            errors="backslashreplace",
            line_buffering=True,
            write_through=True,
        )
        reader = _SpoolReader(spool.fileno(), level)
        tail = threading.Thread(target=reader.follow, name="native-stderr", daemon=True)
        tail.start()
        try:
            yield
        finally:
            sys.stderr.flush()
            os.dup2(real, 2)
            reader.stop.set()
            tail.join(timeout=5.0)
            reader.drain(final=True)
            replaced, sys.stderr = sys.stderr, original
            replaced.close()


class _SpoolReader:
    """Reads what was appended to the spool file and logs it, complete lines only."""

    def __init__(self, fd: int, level: int) -> None:
        self.fd, self.level = fd, level
        self.offset = 0
        self.partial = b""
        self.stop = threading.Event()
        self.lock = threading.Lock()
        self.logger = logging.getLogger(NATIVE_LOGGER)

    def follow(self) -> None:
        while not self.stop.wait(0.1):
            self.drain()

    def drain(self, *, final: bool = False) -> None:
        with self.lock:
            while chunk := os.pread(self.fd, 65536, self.offset):
                self.offset += len(chunk)
                *lines, self.partial = (self.partial + chunk).split(b"\n")
                self._log(lines)
            if final and self.partial:
                self._log([self.partial])
                self.partial = b""

    def _log(self, lines: list[bytes]) -> None:
        for raw in lines:
            line = raw.decode("utf-8", "replace").rstrip()
            if line:
                self.logger.log(self.level, "%s", line)
