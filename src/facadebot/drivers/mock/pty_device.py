"""A device on the far end of a pseudo-terminal, at a stable path that survives replugging.

The driver opens ``path`` (a symlink to the pty's slave); :meth:`unplug` closes the master
(the driver's reads fail with EIO or end of file, as with a pulled USB adapter) and
:meth:`replug` creates a new pty and points the symlink at it.
"""

from __future__ import annotations

import os
import tty
from pathlib import Path


class PtyDevice:
    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.master: int | None = None
        self.replug()

    def replug(self) -> None:
        self.unplug()
        master, slave = os.openpty()
        tty.setraw(slave)
        name = os.ttyname(slave)
        os.close(slave)  # the driver opens it by name
        tmp = self.path.with_suffix(".new")
        if tmp.exists() or tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(name)
        os.replace(tmp, self.path)
        self.master = master
        os.set_blocking(master, False)

    def unplug(self) -> None:
        if self.master is not None:
            os.close(self.master)
            self.master = None

    def write(self, data: bytes) -> None:
        if self.master is None:
            raise OSError("unplugged")
        os.write(self.master, data)

    def read(self) -> bytes:
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""

    def close(self) -> None:
        self.unplug()
        if self.path.is_symlink():
            self.path.unlink()
