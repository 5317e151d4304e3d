"""The worker's durable frame store: image files plus an index in SQLite (WAL).

Layout under ``[store] dir``::

    index.sqlite3 (+ -wal, -shm)         frames, passes and mosaic states
    robots/<robot>/walls/<wall>/frames/<seq>.jpg|png     every stored frame
    robots/<robot>/walls/<wall>/passes/<seq>/frames/     a pass's frames (hard links) + frames.json
    robots/<robot>/walls/<wall>/passes/<seq>/mosaic/     its mosaic outputs (once built)

:meth:`Store.ingest` takes a batch of received messages and stores them with one group
commit: each image is written to a temporary file, fsync'd and renamed; the folders are
fsync'd; the index rows go in one SQLite transaction (``synchronous=FULL``: durable at
COMMIT). Only then does it return the acknowledgements, so a frame is acknowledged only
once it would survive a power cut. Idempotent by (robot, seq): a frame stored before is
acknowledged again and not stored twice; the same (robot, seq) with other bytes is a
conflict (rejected, counted, logged). Nothing here raises on a peer's bytes: each bad
message becomes a rejection with a reason, counted in :attr:`Store.counters`.

Past ``[store] max_bytes`` (or ``min_free_bytes`` of free disk) new frames are *refused*:
not stored, not acknowledged as stored, and the reason is acknowledged instead so the robot
keeps them and says why. Synchronous; the worker calls it from a thread, under one lock.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import re
import sqlite3
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from facadebot.capture.keys import KeySpace
from facadebot.capture.message import (
    AckItem,
    CaptureMeta,
    MessageError,
    MosaicInfo,
    MosaicState,
    PassComplete,
    WallStatus,
)
from facadebot.capture.spool import fsync_dir, lock_folder
from facadebot.capture.wire import CaptureFormatError, decode_capture
from facadebot.config.schema import ROBOT_ID, ShardSection, StoreSection
from facadebot.errors import InputError

log = logging.getLogger(__name__)

SCHEMA = """
CREATE TABLE IF NOT EXISTS frames (
    robot TEXT NOT NULL, seq INTEGER NOT NULL, wall INTEGER NOT NULL,
    file TEXT NOT NULL, bytes INTEGER NOT NULL, crc INTEGER NOT NULL,
    meta TEXT NOT NULL, stored_utc REAL NOT NULL,
    PRIMARY KEY (robot, seq)
) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS frames_by_wall ON frames (robot, wall);
CREATE TABLE IF NOT EXISTS passes (
    robot TEXT NOT NULL, seq INTEGER NOT NULL, wall INTEGER NOT NULL,
    frames TEXT NOT NULL, received_utc REAL NOT NULL,
    state TEXT NOT NULL, dir TEXT, detail TEXT NOT NULL DEFAULT '',
    PRIMARY KEY (robot, seq)
) WITHOUT ROWID;
CREATE INDEX IF NOT EXISTS passes_by_wall ON passes (robot, wall);
"""
INDEX_FILE = "index.sqlite3"
MAX_ID = 2**63
EXTENSIONS = {"jpeg": ".jpg", "png": ".png"}
_ROBOT_ID = re.compile(ROBOT_ID)

PassKey = tuple[str, int]
"""(robot, pass seq)."""


@dataclass(frozen=True)
class Incoming:
    """A message as received: its kind (which subscription), key and payload bytes."""

    kind: Literal["capture", "pass"]
    key: str
    payload: bytes


@dataclass
class IngestResult:
    acks: dict[str, list[AckItem]] = field(default_factory=dict)
    """Robot → its acknowledgement items."""
    ready: list[PassKey] = field(default_factory=list)
    """Passes whose frames are now all stored: their mosaics can be built."""


def owns(wall_id: int, shard: ShardSection) -> bool:
    """Whether this worker's shard builds ``wall_id`` (walls split by id modulo count)."""
    return wall_id % shard.count == shard.index


def _connect(path: Path, *, readonly: bool = False) -> sqlite3.Connection:
    uri = f"file:{path}?mode=ro" if readonly else f"file:{path}"
    db = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False)
    db.execute("PRAGMA busy_timeout = 5000")
    if not readonly:
        db.execute("PRAGMA journal_mode = WAL")
        db.execute("PRAGMA synchronous = FULL")
    return db


class Store:
    """The store folder (module docstring); one process opens it for writing."""

    def __init__(
        self,
        section: StoreSection,
        *,
        shard: ShardSection,
        worker_id: str,
        key_prefix: str,
    ) -> None:
        self.dir = Path(section.dir)
        self.max_bytes = section.max_bytes
        self.min_free_bytes = section.min_free_bytes
        self.shard = shard
        self.worker_id = worker_id
        self.keys = KeySpace(key_prefix)
        self.counters: collections.Counter[str] = collections.Counter()
        self._lock = threading.Lock()
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"{self.dir}: cannot create the frame store: {err}") from err
        # One worker per store: two would both acknowledge and both build mosaics.
        self._lock_fd = lock_folder(self.dir, "the frame store")
        try:
            self._db = _connect(self.dir / INDEX_FILE)
            self._db.executescript(SCHEMA)
        except (OSError, sqlite3.Error) as err:
            os.close(self._lock_fd)
            raise InputError(f"{self.dir}: cannot open the frame store: {err}") from err
        row = self._db.execute("SELECT COUNT(*), COALESCE(SUM(bytes), 0) FROM frames").fetchone()
        self.frames_stored, self.bytes_stored = int(row[0]), int(row[1])
        self._full: str | None = None
        self._batch_bytes = 0
        """Bytes of the batch being ingested (counted against the limits before its commit)."""
        self._waiting: dict[PassKey, set[int]] = {}
        """Passes waiting for frames → the seqs still missing."""
        for robot, seq, frames in self._db.execute(
            "SELECT robot, seq, frames FROM passes WHERE state = 'waiting'"
        ):
            self._waiting[(robot, seq)] = set(json.loads(frames)) - self._stored_seqs(robot)

    def close(self) -> None:
        """Close the index and release the folder."""
        with self._lock:
            self._db.close()
            if self._lock_fd >= 0:
                os.close(self._lock_fd)
                self._lock_fd = -1

    # ------------------------------------------------------------------ ingest

    def ingest(self, items: Iterable[Incoming]) -> IngestResult:
        """Store a batch (module docstring); returns the acknowledgements to send and the
        passes now ready. On an I/O or database error nothing of the batch is
        acknowledged (the robots resend it) and the error is logged and counted."""
        with self._lock:
            result = IngestResult()
            items = list(items)
            captures = [i for i in items if i.kind == "capture"]
            passes = [i for i in items if i.kind == "pass"]
            touched_dirs: set[Path] = set()
            rows: list[tuple[object, ...]] = []
            seen: dict[tuple[str, int], int] = {}
            self._batch_bytes = 0
            try:
                for item in captures:
                    self._ingest_capture(item, result, touched_dirs, rows, seen)
                for d in sorted(touched_dirs):
                    fsync_dir(d)
                self._db.execute("BEGIN IMMEDIATE")
                self._db.executemany("INSERT INTO frames VALUES (?, ?, ?, ?, ?, ?, ?, ?)", rows)
                new_passes = [p for i in passes if (p := self._accept_pass(i, result))]
                for event in new_passes:
                    self._insert_pass(event)
                self._db.execute("COMMIT")
            except (OSError, sqlite3.Error) as err:
                if self._db.in_transaction:
                    self._db.execute("ROLLBACK")
                self.counters["io_errors"] += 1
                log.error(
                    "store: a batch of %d was not stored (%s); robots will resend", len(items), err
                )
                self._reload_totals()
                return IngestResult()
            for row in rows:
                robot, seq = str(row[0]), int(str(row[1]))
                self.frames_stored += 1
                self.bytes_stored += int(str(row[4]))
                for key, missing in self._waiting.items():
                    if key[0] == robot:
                        missing.discard(seq)
            for event in new_passes:
                missing = set(event.frames) - self._stored_seqs(event.robot_id)
                if event.frames and missing:
                    self._waiting[(event.robot_id, event.seq)] = missing
            for key in [k for k, missing in self._waiting.items() if not missing]:
                del self._waiting[key]
                self._set_state(key, "queued")
                result.ready.append(key)
            for event in new_passes:
                key = (event.robot_id, event.seq)
                if not event.frames:
                    self._set_state(key, "failed", detail="the pass lists no frames")
                elif key not in self._waiting and key not in result.ready:
                    self._set_state(key, "queued")
                    result.ready.append(key)
            return result

    def _reject(
        self,
        result: IngestResult,
        robot: str | None,
        seq: int | None,
        kind: str,
        reason: str,
        why: str,
    ) -> None:
        self.counters["rejected"] += 1
        self.counters[f"rejected_{reason}"] += 1
        if self.counters["rejected"] <= 10 or self.counters["rejected"] % 1000 == 0:
            log.warning("rejected a %s message (%s): %s", kind, reason, why)
        if robot is not None and seq is not None:
            item = AckItem(seq=seq, kind=kind, status="rejected", reason=why[:1000])  # type: ignore[arg-type]
            result.acks.setdefault(robot, []).append(item)

    def _robot_of(self, kind: str, key: str) -> str | None:
        """The robot a key names, if it is a usable robot id (a key chunk, a folder name)."""
        fields = self.keys.parse(kind, key)
        robot = fields["robot"] if fields else None
        return robot if robot is not None and _ROBOT_ID.match(robot) else None

    def _ingest_capture(
        self,
        item: Incoming,
        result: IngestResult,
        touched_dirs: set[Path],
        rows: list[tuple[object, ...]],
        seen: dict[tuple[str, int], int],
    ) -> None:
        self.counters["received"] += 1
        robot = self._robot_of("capture", item.key)
        try:
            capture = decode_capture(item.payload)
        except CaptureFormatError as err:
            self._reject(result, robot, err.seq, "capture", err.reason, str(err))
            return
        meta = capture.meta
        if robot is None or meta.robot_id != robot:
            self._reject(
                result, None, None, "capture", "key", f"{item.key}: capture of {meta.robot_id!r}"
            )
            return
        if meta.wall.id >= MAX_ID:
            self._reject(result, robot, meta.seq, "capture", "meta", "wall id out of range")
            return
        if not owns(meta.wall.id, self.shard):
            self.counters["other_shard"] += 1
            return
        ack = result.acks.setdefault(robot, [])
        key = (robot, meta.seq)
        before = seen.get(key)
        if before is None:
            row = self._db.execute(
                "SELECT crc FROM frames WHERE robot = ? AND seq = ?", key
            ).fetchone()
            before = None if row is None else int(row[0])
        if before is not None:
            if before == capture.crc:
                self.counters["duplicates"] += 1
                ack.append(AckItem(seq=meta.seq, kind="capture", status="stored"))
            else:
                self._reject(
                    result,
                    robot,
                    meta.seq,
                    "capture",
                    "conflict",
                    f"capture {robot}/{meta.seq}: stored before with other bytes (a reused seq?)",
                )
            return
        full = self._full_reason(self._batch_bytes + len(capture.image))
        if full is not None:
            self.counters["refused_full"] += 1
            ack.append(AckItem(seq=meta.seq, kind="capture", status="refused", reason=full))
            return
        rel = Path("robots", robot, "walls", str(meta.wall.id), "frames")
        folder = self.dir / rel
        name = f"{meta.seq:020d}{EXTENSIONS[meta.encoding]}"
        folder.mkdir(parents=True, exist_ok=True)
        tmp = folder / (name + ".tmp")
        with open(tmp, "wb") as f:
            f.write(capture.image)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, folder / name)
        touched_dirs.add(folder)
        seen[key] = capture.crc
        self._batch_bytes += len(capture.image)
        rows.append(
            (
                robot,
                meta.seq,
                meta.wall.id,
                str(rel / name),
                len(capture.image),
                capture.crc,
                meta.to_json().decode(),
                time.time(),
            )
        )
        self.counters["stored"] += 1
        ack.append(AckItem(seq=meta.seq, kind="capture", status="stored"))

    def _accept_pass(self, item: Incoming, result: IngestResult) -> PassComplete | None:
        """A new pass to insert, or None (rejected, not ours, or known: acknowledged)."""
        self.counters["passes_received"] += 1
        robot = self._robot_of("pass", item.key)
        try:
            event = PassComplete.from_json(item.payload)
        except MessageError as err:
            self._reject(result, None, None, "pass", "pass", str(err))
            return None
        if robot is None or event.robot_id != robot:
            self._reject(
                result, None, None, "pass", "key", f"{item.key}: pass of {event.robot_id!r}"
            )
            return None
        if not owns(event.wall_id, self.shard):
            self.counters["other_shard"] += 1
            return None
        ack = AckItem(seq=event.seq, kind="pass", status="stored")
        result.acks.setdefault(robot, []).append(ack)
        known = self._db.execute(
            "SELECT 1 FROM passes WHERE robot = ? AND seq = ?", (robot, event.seq)
        ).fetchone()
        if known is not None:
            self.counters["duplicates"] += 1
            return None
        return event

    def _insert_pass(self, event: PassComplete) -> None:
        self._db.execute(
            "INSERT INTO passes VALUES (?, ?, ?, ?, ?, 'waiting', NULL, '')",
            (event.robot_id, event.seq, event.wall_id, json.dumps(event.frames), time.time()),
        )
        self.counters["passes"] += 1
        log.info(
            "pass %s/%d over wall %d complete: %d frames",
            event.robot_id,
            event.seq,
            event.wall_id,
            len(event.frames),
        )

    def _stored_seqs(self, robot: str) -> set[int]:
        return {s for (s,) in self._db.execute("SELECT seq FROM frames WHERE robot = ?", (robot,))}

    def _reload_totals(self) -> None:
        row = self._db.execute("SELECT COUNT(*), COALESCE(SUM(bytes), 0) FROM frames").fetchone()
        self.frames_stored, self.bytes_stored = int(row[0]), int(row[1])

    def _full_reason(self, nbytes: int) -> str | None:
        reason = None
        if self.bytes_stored + nbytes > self.max_bytes:
            reason = (
                f"store {self.dir} full: {self.bytes_stored} of max_bytes {self.max_bytes} "
                "bytes of frames stored"
            )
        else:
            st = os.statvfs(self.dir)
            free = st.f_bavail * st.f_frsize
            if free - nbytes < self.min_free_bytes:
                reason = (
                    f"store {self.dir}: the disk would keep {free - nbytes} B free, "
                    f"less than min_free_bytes {self.min_free_bytes}"
                )
        if reason != self._full:
            if reason is not None:
                log.warning("%s: refusing new frames; the robots keep them", reason)
            else:
                log.info("store %s has room again: accepting frames", self.dir)
            self._full = reason
        return reason

    @property
    def full(self) -> str | None:
        """Why new frames are refused (as of the last frame offered); None when they fit."""
        return self._full

    # ------------------------------------------------------------------ passes and mosaics

    def _set_state(
        self, key: PassKey, state: MosaicState, *, dir: str | None = None, detail: str = ""
    ) -> None:
        self._db.execute(
            "UPDATE passes SET state = ?, dir = ?, detail = ? WHERE robot = ? AND seq = ?",
            (state, dir, detail, *key),
        )

    def set_state(
        self, key: PassKey, state: MosaicState, *, dir: str | None = None, detail: str = ""
    ) -> None:
        """Record a pass's mosaic state (autocommit: durable when it returns)."""
        with self._lock:
            self._set_state(key, state, dir=dir, detail=detail)

    def resumable(self) -> list[PassKey]:
        """Passes whose mosaic was queued or being built when the worker stopped."""
        with self._lock:
            rows = self._db.execute(
                "SELECT robot, seq FROM passes WHERE state IN ('queued', 'building') ORDER BY seq"
            ).fetchall()
        return [(str(r), int(s)) for r, s in rows]

    def frame_counts(self, keys: Iterable[PassKey]) -> dict[PassKey, int]:
        """How many frames each pass lists (0 for a pass not in the store)."""
        out = {}
        with self._lock:
            for key in keys:
                row = self._db.execute(
                    "SELECT frames FROM passes WHERE robot = ? AND seq = ?", key
                ).fetchone()
                out[key] = 0 if row is None else len(json.loads(row[0]))
        return out

    def pass_job(self, key: PassKey) -> tuple[int, list[tuple[str, str]], Path]:
        """(wall, [(frame file, metadata JSON)] in seq order, the pass's folder)."""
        with self._lock:
            row = self._db.execute(
                "SELECT wall, frames FROM passes WHERE robot = ? AND seq = ?", key
            ).fetchone()
            if row is None:
                raise KeyError(key)
            wall, seqs = int(row[0]), json.loads(row[1])
            frames = []
            for seq in seqs:
                found = self._db.execute(
                    "SELECT file, meta FROM frames WHERE robot = ? AND seq = ?", (key[0], seq)
                ).fetchone()
                if found is not None:
                    frames.append((str(self.dir / found[0]), str(found[1])))
        folder = self.dir / "robots" / key[0] / "walls" / str(wall) / "passes" / f"{key[1]:020d}"
        return wall, frames, folder

    def wall_status(self, robot: str, wall: int) -> WallStatus:
        """A wall's frames and its latest pass's mosaic."""
        with self._lock:
            return _wall_status(self._db, robot, wall)

    def walls(self) -> list[WallStatus]:
        """Every (robot, wall) with frames or passes, sorted."""
        with self._lock:
            return _walls(self._db)

    def snapshot(self) -> tuple[dict[str, int], int, int, str | None, dict[str, int]]:
        """(counters, frames stored, bytes stored, full reason, walls per mosaic state),
        consistent: taken under the lock that ingest holds while it counts."""
        with self._lock:
            counters = dict(self.counters)
            states: collections.Counter[str] = collections.Counter(
                str(w.mosaic.state) for w in _walls(self._db)
            )
            return counters, self.frames_stored, self.bytes_stored, self._full, dict(states)

    def waiting(self) -> dict[PassKey, int]:
        """Passes waiting for frames → how many are missing."""
        with self._lock:
            return {k: len(v) for k, v in self._waiting.items()}


def _wall_status(db: sqlite3.Connection, robot: str, wall: int) -> WallStatus:
    (frames,) = db.execute(
        "SELECT COUNT(*) FROM frames WHERE robot = ? AND wall = ?", (robot, wall)
    ).fetchone()
    row = db.execute(
        "SELECT seq, state, dir, detail FROM passes WHERE robot = ? AND wall = ? "
        "ORDER BY seq DESC LIMIT 1",
        (robot, wall),
    ).fetchone()
    mosaic = (
        MosaicInfo(state="none")
        if row is None
        else MosaicInfo(state=row[1], dir=row[2], pass_seq=int(row[0]), detail=row[3])
    )
    return WallStatus(robot_id=robot, wall_id=wall, frames=int(frames), mosaic=mosaic)


def _walls(db: sqlite3.Connection) -> list[WallStatus]:
    pairs = db.execute(
        "SELECT robot, wall FROM frames UNION SELECT robot, wall FROM passes ORDER BY 1, 2"
    ).fetchall()
    return [_wall_status(db, str(r), int(w)) for r, w in pairs]


def read_walls(store_dir: Path) -> list[WallStatus]:
    """The walls of the store at ``store_dir``, read-only (a running worker may hold it)."""
    path = Path(store_dir) / INDEX_FILE
    if not path.is_file():
        raise InputError(f"{store_dir}: no frame store here (no {INDEX_FILE})")
    try:
        db = _connect(path, readonly=True)
        try:
            return _walls(db)
        finally:
            db.close()
    except sqlite3.Error as err:
        raise InputError(f"{path}: unreadable frame index: {err}") from err


def frame_meta(meta_json: str) -> CaptureMeta:
    """A stored frame's metadata (stored as it was validated on the way in)."""
    return CaptureMeta.from_json(meta_json)
