"""The onboard capture spool: the source of truth for every frame until the worker stores it.

A frame is written here (temporary file, fsync, rename, fsync of the folder) before it is
published, and deleted only when a worker has acknowledged that it is stored. Nothing else
ever removes one: when a limit would be exceeded, :meth:`Spool.write` raises
:class:`SpoolFullError` and the frame is not taken (capturing stops, with that reason in the
health), rather than older frames being dropped.

Layout of the folder (one spool per robot; a lock file keeps a second process out)::

    lock                      flock'd while open; holds the owner's pid
    seq                       the first sequence number not yet reserved (see next_seq)
    frames/<seq>.cap          one capture each: the wire frame (facadebot.capture.wire)
    passes/<seq>.pass         a pass-complete event (PassComplete JSON), until acknowledged
    passes/<seq>.acked        … acknowledged, kept while any of its frames is still here
    walls/<wall>.seqs         the frames of the wall's open pass, one seq per line

Sequence numbers are never reused, across restarts and even across a spool folder that was
wiped: they are reserved in blocks (the ``seq`` file is made durable before a number of the
block is handed out, so a crash skips numbers but never repeats them), and a new spool
starts at the Unix time in milliseconds (a later spool starts above every number an earlier
one could have reached at ≤ 1000 captures/s). The worker is idempotent by (robot, seq).

Crash safety of the pass bookkeeping: a frame is appended to its wall's ledger after its
rename; a ledger line is fsync'd before any frame is deleted; on open, a frame claimed by no
ledger and no pass file is put back into its wall's ledger (the crash fell between its rename
and its ledger line). :meth:`Spool.mark_pass_complete` makes the pass file durable before it
removes the ledger, and on open a ledger loses the frames a pass file already lists.

Synchronous and thread-safe (one lock around the in-memory index): the daemon calls it through
``asyncio.to_thread``, the publisher reads and acknowledges from its own threads.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import logging
import os
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Literal

from facadebot import timebase
from facadebot.config.schema import SpoolSection
from facadebot.errors import InputError, RetryLaterError

from .message import CaptureMeta, MessageError, PassComplete
from .wire import HEADER, encode_capture

log = logging.getLogger(__name__)

SEQ_BLOCK = 256
"""Sequence numbers reserved per durable write of the ``seq`` file."""


class SpoolFullError(RetryLaterError):
    """A frame was not taken because a spool limit would be exceeded; ``reason`` says which.
    Nothing stored was dropped; retry once the worker has acknowledged frames."""

    def __init__(self, reason: str) -> None:
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True)
class SpoolEntry:
    """One pending item: a capture or a pass-complete event, by its sequence number."""

    kind: Literal["capture", "pass"]
    seq: int
    wall_id: int
    nbytes: int
    path: Path


@dataclass(frozen=True)
class SpoolStats:
    """What the health and the counters report."""

    frames: int
    passes: int
    bytes: int
    free_bytes: int
    full: str | None
    """Why the last write was refused, while that is still so; None when frames fit."""
    max_bytes: int


def lock_folder(folder: Path, what: str) -> int:
    """Take ``folder/lock`` (flock, exclusive) for this process, writing our pid into it;
    InputError naming the holder when another process has it. Close the fd to release."""
    path = folder / "lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise InputError(f"{folder}: {what} is in use by another process (pid {holder})") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd


def fsync_dir(path: Path) -> None:
    """fsync a folder, so the renames and unlinks in it are durable."""
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """``data`` at ``path``, all or nothing: a temporary file, fsync, rename, fsync the folder."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    fsync_dir(path.parent)


def _seq_of(path: Path) -> int | None:
    try:
        return int(path.name.split(".", 1)[0])
    except ValueError:
        return None


class Spool:
    """The spool folder ``dir`` of robot ``robot_id`` (see the module docstring).

    ``max_bytes``: frames and events held at most; ``min_free_bytes``: free space the
    filesystem keeps. ``first_seq``: where a new spool's numbers start (default: the Unix
    time in ms; tests pass 0)."""

    def __init__(
        self,
        dir: Path,
        *,
        robot_id: str,
        max_bytes: int,
        min_free_bytes: int,
        first_seq: int | None = None,
    ) -> None:
        self.dir = Path(dir)
        self.robot_id = robot_id
        self.max_bytes = max_bytes
        self.min_free_bytes = min_free_bytes
        self._lock = threading.Lock()
        self._frames_dir = self.dir / "frames"
        self._passes_dir = self.dir / "passes"
        self._walls_dir = self.dir / "walls"
        try:
            for d in (self.dir, self._frames_dir, self._passes_dir, self._walls_dir):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise InputError(f"{self.dir}: cannot create the spool: {err.strerror or err}") from err
        self._lock_fd = lock_folder(self.dir, "the spool")
        try:
            self._open(first_seq)
        except BaseException:
            self.close()
            raise

    @classmethod
    def from_config(cls, section: SpoolSection, robot_id: str) -> Spool:
        """The spool ``[spool]`` describes."""
        return cls(
            section.dir,
            robot_id=robot_id,
            max_bytes=section.max_bytes,
            min_free_bytes=section.min_free_bytes,
        )

    # ------------------------------------------------------------------ open and close

    def close(self) -> None:
        """Release the folder (a later Spool, in this process or another, may open it)."""
        if self._lock_fd >= 0:
            os.close(self._lock_fd)
            self._lock_fd = -1

    def __enter__(self) -> Spool:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _open(self, first_seq: int | None) -> None:
        for d in (self.dir, self._frames_dir, self._passes_dir, self._walls_dir):
            for tmp in d.glob("*.tmp"):
                tmp.unlink()  # a write that crashed before its rename: never taken
        self._frames: dict[int, SpoolEntry] = {}
        self._passes: dict[int, SpoolEntry] = {}
        self._acked_passes: dict[int, set[int]] = {}
        """Acknowledged passes still on disk → their frames still in the spool."""
        self._bytes = 0
        self._issued: set[int] = set()
        self._full: str | None = None
        self._refused_size = 0
        self._dirty_ledgers: set[int] = set()
        self._stale_ledgers: set[int] = set()
        """Walls whose ledger file missed an append (an I/O error): rewritten before acks."""
        for path in sorted(self._frames_dir.glob("*.cap")):
            seq = _seq_of(path)
            if seq is None:
                log.warning("%s: not a spool file name; left alone", path)
                continue
            size = path.stat().st_size
            self._frames[seq] = SpoolEntry("capture", seq, -1, size, path)
            self._bytes += size
        claimed: set[int] = set()
        for path in sorted(self._passes_dir.iterdir()):
            seq = _seq_of(path)
            if seq is None or path.suffix not in (".pass", ".acked"):
                log.warning("%s: not a spool file name; left alone", path)
                continue
            try:
                event = PassComplete.from_json(path.read_bytes())
            except MessageError as err:
                # Ours, written atomically: unreadable means the disk lies. Keep it and say so.
                log.error("%s: unreadable pass-complete event (%s); left in place", path, err)
                continue
            claimed.update(event.frames)
            if path.suffix == ".pass":
                size = path.stat().st_size
                self._passes[seq] = SpoolEntry("pass", seq, event.wall_id, size, path)
                self._bytes += size
            else:
                self._acked_passes[seq] = set(event.frames) & set(self._frames)
        self._ledgers: dict[int, list[int]] = {}
        for path in sorted(self._walls_dir.glob("*.seqs")):
            wall = _seq_of(path)
            if wall is None:
                continue
            seqs = []
            text = path.read_text(errors="replace")
            # Every line is written with its newline: a last line without one was torn by a
            # crash (its frame, if renamed, is claimed by no ledger and is put back below).
            for line in text.split("\n")[:-1]:
                with contextlib.suppress(ValueError):
                    seqs.append(int(line))
            kept = sorted(set(seqs) - claimed)
            self._ledgers[wall] = kept
            claimed.update(kept)
            if kept != seqs or not text.endswith("\n"):
                self._rewrite_ledger(wall)
        for seq, entry in sorted(self._frames.items()):
            wall_id = self._read_wall_id(entry.path)
            self._frames[seq] = SpoolEntry("capture", seq, wall_id, entry.nbytes, entry.path)
            if seq not in claimed and wall_id >= 0:
                log.info("spool: capture %d was in no pass ledger (a crash); added back", seq)
                self._ledgers.setdefault(wall_id, []).append(seq)
                self._ledgers[wall_id].sort()
                self._rewrite_ledger(wall_id)
        self._drop_finished_passes()
        known = [*self._frames, *self._passes, *self._acked_passes]
        seq_path = self.dir / "seq"
        try:
            stored = int(seq_path.read_text().strip())
        except FileNotFoundError:
            stored = (time.time_ns() // 1_000_000) if first_seq is None else first_seq
        except ValueError as err:
            raise InputError(f"{seq_path}: not a sequence number ({err})") from None
        self._next = max([stored, *(s + 1 for s in known)])
        self._reserved = self._next
        self._write_reserved(self._next)

    def _read_wall_id(self, path: Path) -> int:
        """The wall of a spooled capture, from its header and metadata (-1 if unreadable)."""
        try:
            with open(path, "rb") as f:
                head = f.read(HEADER.size)
                meta_len = HEADER.unpack(head)[3]
                meta = CaptureMeta.from_json(f.read(meta_len))
        except (OSError, ValueError, IndexError) as err:
            log.error("%s: unreadable spooled capture (%s); kept, will be resent", path, err)
            return -1
        return meta.wall.id

    def _write_reserved(self, value: int) -> None:
        write_atomic(self.dir / "seq", f"{value}\n".encode())

    def _rewrite_ledger(self, wall_id: int) -> None:
        path = self._walls_dir / f"{wall_id}.seqs"
        seqs = self._ledgers.get(wall_id, [])
        if seqs:
            write_atomic(path, "".join(f"{s}\n" for s in seqs).encode())
        else:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        self._dirty_ledgers.discard(wall_id)

    # ------------------------------------------------------------------ writing

    def next_seq(self) -> int:
        """A new capture sequence number, never handed out before (see the module docstring)."""
        with self._lock:
            if self._next >= self._reserved:
                self._reserved = self._next + SEQ_BLOCK
                self._write_reserved(self._reserved)
            seq = self._next
            self._next += 1
            self._issued.add(seq)
            return seq

    def _check_room(self, nbytes: int) -> None:
        """Raise SpoolFullError when ``nbytes`` more would break a limit (lock held)."""
        reason = None
        if self._bytes + nbytes > self.max_bytes:
            reason = (
                f"spool {self.dir} full: {self._bytes} of {self.max_bytes} bytes held, "
                f"a {nbytes} B frame does not fit"
            )
        else:
            st = os.statvfs(self.dir)
            free = st.f_bavail * st.f_frsize
            if free - nbytes < self.min_free_bytes:
                reason = (
                    f"spool {self.dir}: the disk would keep {free - nbytes} B free, "
                    f"less than min_free_bytes {self.min_free_bytes}"
                )
        if reason is not None:
            if self._full is None:
                log.warning("%s; capturing must wait for acknowledgements", reason)
            self._full, self._refused_size = reason, nbytes
            raise SpoolFullError(reason)
        self._full = None

    def write(self, image: bytes, meta: CaptureMeta) -> SpoolEntry:
        """Store the encoded ``image`` with ``meta`` (whose ``seq`` came from
        :meth:`next_seq`), durably and atomically. Raises :class:`SpoolFullError` when a
        limit would be exceeded (nothing is written, nothing dropped), ValueError when
        ``meta`` is not this spool's or its seq was not issued, RetryLaterError on an I/O
        error."""
        if meta.robot_id != self.robot_id:
            raise ValueError(f"capture of robot {meta.robot_id!r} in {self.robot_id!r}'s spool")
        frame = encode_capture(meta, image)
        with self._lock:
            if meta.seq not in self._issued:
                raise ValueError(f"capture {meta.seq}: seq not issued by this spool's next_seq")
            self._check_room(len(frame))
            self._issued.discard(meta.seq)
            self._bytes += len(frame)  # reserved now, so concurrent writers see it
        path = self._frames_dir / f"{meta.seq:020d}.cap"
        try:
            write_atomic(path, frame)
        except OSError as err:
            with self._lock:
                self._bytes -= len(frame)
                self._issued.add(meta.seq)
            if err.errno in (errno.ENOSPC, errno.EDQUOT):
                with self._lock:
                    self._full, self._refused_size = f"spool {self.dir}: disk full", len(frame)
                raise SpoolFullError(f"spool {self.dir}: disk full writing capture") from err
            raise RetryLaterError(f"{path}: cannot write the capture: {err}") from err
        entry = SpoolEntry("capture", meta.seq, meta.wall.id, len(frame), path)
        with self._lock:
            self._frames[meta.seq] = entry
            self._ledgers.setdefault(meta.wall.id, []).append(meta.seq)
            try:
                with open(self._walls_dir / f"{meta.wall.id}.seqs", "a") as ledger:
                    ledger.write(f"{meta.seq}\n")
                self._dirty_ledgers.add(meta.wall.id)
            except OSError as err:
                # The frame is durable; its ledger line is not. Rewrite the ledger from
                # memory before any frame is deleted (ack), so no pass can miss it.
                log.warning("spool: wall %d ledger append failed (%s)", meta.wall.id, err)
                self._stale_ledgers.add(meta.wall.id)
        return entry

    def pass_frames(self, wall_id: int) -> int:
        """How many frames the pass over ``wall_id`` holds so far (written since its
        previous pass)."""
        with self._lock:
            return len(self._ledgers.get(wall_id, []))

    def mark_pass_complete(self, wall_id: int, *, t_utc_s: float | None = None) -> SpoolEntry:
        """Spool the event "the pass over ``wall_id`` is complete", listing the frames
        written for the wall since its previous pass (possibly none: the worker then
        reports the mosaic failed). Resent until acknowledged, like a frame."""
        seq = self.next_seq()
        with self._lock:
            self._issued.discard(seq)
            frames = tuple(sorted(self._ledgers.get(wall_id, [])))
            event = PassComplete(
                robot_id=self.robot_id,
                seq=seq,
                wall_id=wall_id,
                frames=frames,
                t_utc_s=timebase.utc() if t_utc_s is None else t_utc_s,
            )
            data = event.to_json()
            path = self._passes_dir / f"{seq:020d}.pass"
            # Passes are tiny and must get out even when frames no longer fit: no max_bytes.
            try:
                write_atomic(path, data)
            except OSError as err:
                raise RetryLaterError(f"{path}: cannot write the pass event: {err}") from err
            self._ledgers.pop(wall_id, None)
            self._rewrite_ledger(wall_id)
            fsync_dir(self._walls_dir)
            entry = SpoolEntry("pass", seq, wall_id, len(data), path)
            self._passes[seq] = entry
            self._bytes += len(data)
        log.info(
            "spool: pass over wall %d complete with %d frames (event %d)", wall_id, len(frames), seq
        )
        return entry

    # ------------------------------------------------------------------ sending

    def pending(self) -> list[SpoolEntry]:
        """Everything not yet acknowledged, in sequence order (captures and passes)."""
        with self._lock:
            entries = [*self._frames.values(), *self._passes.values()]
        return sorted(entries, key=lambda e: e.seq)

    def read(self, entry: SpoolEntry) -> bytes | None:
        """The bytes to send for ``entry``; None if it was acknowledged meanwhile."""
        try:
            return entry.path.read_bytes()
        except FileNotFoundError:
            return None

    def ack(self, seqs: Iterable[int]) -> int:
        """The worker stored these: delete them (unknown seqs are ignored). Returns how many
        were removed."""
        removed = 0
        with self._lock:
            wanted = set(seqs)
            frames = [self._frames.pop(s) for s in wanted if s in self._frames]
            passes = [self._passes.pop(s) for s in wanted if s in self._passes]
            if frames:
                # A frame leaves only after its ledger line is durable (module docstring).
                try:
                    for wall in sorted(self._stale_ledgers):
                        self._rewrite_ledger(wall)
                        self._stale_ledgers.discard(wall)
                except OSError as err:
                    for entry in frames:
                        self._frames[entry.seq] = entry
                    for entry in passes:
                        self._passes[entry.seq] = entry
                    raise RetryLaterError(
                        f"spool {self.dir}: cannot rewrite a ledger: {err}"
                    ) from err
                for wall in sorted(self._dirty_ledgers):
                    path = self._walls_dir / f"{wall}.seqs"
                    with contextlib.suppress(FileNotFoundError), open(path, "rb+") as f:
                        os.fsync(f.fileno())
                self._dirty_ledgers.clear()
            for entry in frames:
                with contextlib.suppress(FileNotFoundError):
                    entry.path.unlink()
                self._bytes -= entry.nbytes
                removed += 1
            for entry in passes:
                try:
                    event = PassComplete.from_json(entry.path.read_bytes())
                    still = set(event.frames) & set(self._frames)
                except (OSError, MessageError):
                    still = set()
                acked = entry.path.with_suffix(".acked")
                with contextlib.suppress(FileNotFoundError):
                    os.replace(entry.path, acked)
                self._acked_passes[entry.seq] = still
                self._bytes -= entry.nbytes
                removed += 1
            if frames:
                for remaining in self._acked_passes.values():
                    remaining.difference_update(e.seq for e in frames)
            self._drop_finished_passes()
            if self._full is not None and self._room_for(self._refused_size):
                self._full = None
        return removed

    def _drop_finished_passes(self) -> None:
        for seq in [s for s, left in self._acked_passes.items() if not left]:
            with contextlib.suppress(FileNotFoundError):
                (self._passes_dir / f"{seq:020d}.acked").unlink()
            del self._acked_passes[seq]

    def _room_for(self, nbytes: int) -> bool:
        st = os.statvfs(self.dir)
        free = st.f_bavail * st.f_frsize
        return self._bytes + nbytes <= self.max_bytes and free - nbytes >= self.min_free_bytes

    def stats(self) -> SpoolStats:
        """Counts for the health: frames and passes held, bytes, free space, fullness."""
        st = os.statvfs(self.dir)
        with self._lock:
            return SpoolStats(
                frames=len(self._frames),
                passes=len(self._passes),
                bytes=self._bytes,
                free_bytes=st.f_bavail * st.f_frsize,
                full=self._full,
                max_bytes=self.max_bytes,
            )
