"""The NMEA 0183 GPS driver: a serial port, the NMEA codec, GpsFix messages out."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from .base import Driver
from .nmea import FixAssembler, NmeaFramer
from .serial_link import SerialLink


class GpsDriver(Driver):
    """Reads NMEA from ``port``; publishes :class:`~facadebot.messages.GpsFix` (device UTC kept)."""

    name = "gps"

    def __init__(
        self,
        port: str,
        baud: int = 9600,
        *,
        link: Callable[[str, int], Any] = SerialLink,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.port = port
        self.link = link(port, baud)
        self.framer = NmeaFramer()
        self.assembler = FixAssembler()

    async def open(self) -> None:
        self.link.open()
        self.framer = NmeaFramer()  # a reconnect starts with an empty buffer

    async def read_some(self) -> bytes:
        data: bytes = await self.link.read()
        return data

    def close(self) -> None:
        self.link.close()

    def decode(self, data: bytes) -> None:
        before_rejects = self.framer.rejected + self.framer.bad_checksum
        before_errors = self.assembler.decode_errors
        bodies = self.framer.feed(data)
        for body in bodies:
            fix = self.assembler.push(body, self.clock())
            if fix is not None:
                self.publish(fix)
        bad = (
            self.framer.rejected
            + self.framer.bad_checksum
            - before_rejects
            + self.assembler.decode_errors
            - before_errors
        )
        good = len(bodies) - (self.assembler.decode_errors - before_errors)
        if good > 0:
            self.accepted(good)
        if bad > 0:
            self.rejected(bad, "bad checksum or malformed sentence")
