"""The daemon's state that must survive a restart, written atomically after every change.

One JSON document in ``[runtime] state_dir``/``mission.json``: the planner's state (coverage
buckets, guards so far, its random generator — :meth:`ParticlePlanner.save`), the guard being
driven to or captured with the shots already on disk, the walls whose pass is complete, the
mission's recent transitions, and a fingerprint of the scene so a state written for another
building or other bucket settings is refused rather than misapplied. Written as a temporary
file, fsynced, renamed over the old one, and the directory fsynced (a crash leaves either the
old or the new document, never half of one). Killed with SIGKILL and restarted, the daemon
resumes from it: no bucket is captured twice (coverage is deposited only once a guard's
frames are on disk, and the shots done at the current guard are recorded shot by shot), and
no sequence number is reused (the spool hands them out from its own durable counter).
"""

from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any

from facadebot.errors import InputError

log = logging.getLogger(__name__)

STATE_VERSION = 1
FILE_NAME = "mission.json"


def write_atomic(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data``: temporary file, fsync, rename, fsync of the folder."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class StateStore:
    """Reads and writes ``mission.json`` in one folder (created if missing)."""

    def __init__(self, folder: Path, fingerprint: str) -> None:
        self.folder = Path(folder)
        self.fingerprint = fingerprint
        self.path = self.folder / FILE_NAME
        self.writes = 0
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"{self.folder}: cannot create the state folder ({err})") from err

    def load(self) -> dict[str, Any] | None:
        """The saved state, or None when there is none; an unreadable or foreign state is an
        InputError naming the file (a person decides: move it away to start afresh)."""
        if not self.path.exists():
            return None
        try:
            doc = json.loads(self.path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise InputError(
                f"{self.path}: unreadable state ({err}); move it away to start afresh"
            ) from err
        if not isinstance(doc, dict) or doc.get("version") != STATE_VERSION:
            raise InputError(f"{self.path}: not a version {STATE_VERSION} mission state")
        if doc.get("fingerprint") != self.fingerprint:
            raise InputError(
                f"{self.path}: written for another building or other planning settings "
                f"(fingerprint {doc.get('fingerprint')!r}, now {self.fingerprint!r}); "
                "move it away to start a new scan"
            )
        state: dict[str, Any] = doc["state"]
        return state

    def save(self, state: dict[str, Any]) -> None:
        doc = {"version": STATE_VERSION, "fingerprint": self.fingerprint, "state": state}
        write_atomic(self.path, (json.dumps(doc, separators=(",", ":")) + "\n").encode())
        self.writes += 1
