"""A serial port (or pty) read by the event loop, without a thread."""

from __future__ import annotations

import asyncio
import contextlib
import os
from typing import Any

from .base import LinkError

EMPTY_READS_EOF = 50


class SerialLink:
    """Opens ``port`` with pyserial (non-blocking) and reads through ``loop.add_reader``."""

    def __init__(self, port: str, baud: int) -> None:
        self.port = port
        self.baud = baud
        self._serial: Any = None
        self._ready: asyncio.Event | None = None
        self._empty_reads = 0

    def open(self) -> None:
        import serial

        try:
            self._serial = serial.serial_for_url(
                self.port, baudrate=self.baud, timeout=0, exclusive=True
            )
        except (serial.SerialException, OSError, ValueError) as err:
            raise LinkError(f"{self.port}: {err}") from err
        loop = asyncio.get_running_loop()
        self._empty_reads = 0
        self._ready = asyncio.Event()
        loop.add_reader(self._serial.fileno(), self._ready.set)

    async def read(self) -> bytes:
        import serial

        if self._serial is None or self._ready is None:
            raise LinkError(f"{self.port}: not open")
        await self._ready.wait()
        self._ready.clear()
        try:
            data: bytes = os.read(self._serial.fileno(), 4096)
        except BlockingIOError:
            return b""
        except (OSError, serial.SerialException) as err:
            raise LinkError(f"{self.port}: {err}") from err
        if data == b"":
            # A tty in non-blocking raw mode (VMIN = 0) reads 0 bytes both when a wake-up found
            # nothing and at end of file; only a run of them means the device went away.
            self._empty_reads += 1
            if self._empty_reads >= EMPTY_READS_EOF:
                raise LinkError(f"{self.port}: the device went away (end of file)")
            return b""
        self._empty_reads = 0
        return data

    def write(self, data: bytes) -> None:
        import serial

        if self._serial is None:
            raise LinkError(f"{self.port}: not open")
        try:
            self._serial.write(data)
        except (OSError, serial.SerialException) as err:
            raise LinkError(f"{self.port}: {err}") from err

    def close(self) -> None:
        if self._serial is not None:
            with contextlib.suppress(
                RuntimeError, ValueError, OSError
            ):  # no loop, or the fd is gone
                asyncio.get_running_loop().remove_reader(self._serial.fileno())
            with contextlib.suppress(OSError):  # closing a port whose device vanished
                self._serial.close()
            self._serial = None
