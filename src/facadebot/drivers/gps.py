"""The GPS receiver driver: a serial port; NMEA 0183, u-blox UBX and SiRF binary decoding; GpsFix out."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self

from .base import Driver
from .gps_decoder import ReceiverDecoder
from .serial_link import SerialLink

if TYPE_CHECKING:
    from facadebot.config.schema import GpsDevice


class GpsDriver(Driver):
    """Reads a receiver on ``port``; publishes :class:`~facadebot.messages.GpsFix` (device UTC kept).

    An NMEA fix is published when its epoch closes (the receiver's cycle ender, or the next
    epoch's first sentence); when the port stays quiet for ``epoch_gap_s`` the epoch in
    progress is published too, so the last fix of a burst never waits for the next one.
    """

    name = "gps"

    def __init__(
        self,
        port: str,
        baud: int = 9600,
        *,
        link: Callable[[str, int], Any] = SerialLink,
        epoch_gap_s: float = 0.25,
        week_reference_utc_s: float | None = None,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.port = port
        self.link = link(port, baud)
        self.epoch_gap_s = epoch_gap_s
        self.week_reference_utc_s = week_reference_utc_s
        self.decoder = ReceiverDecoder(week_reference_utc_s=week_reference_utc_s)

    @classmethod
    def from_config(cls, section: GpsDevice, **kw: Any) -> Self:
        """The driver for ``[devices.gps]``; ``kw`` adds or overrides constructor arguments."""
        return cls(section.port, section.baud, **{"timeout_s": section.timeout_s, **kw})

    async def open(self) -> None:
        self.link.open()
        # A reconnect starts with empty buffers.
        self.decoder = ReceiverDecoder(week_reference_utc_s=self.week_reference_utc_s)

    async def read_some(self) -> bytes:
        try:
            async with asyncio.timeout(self.epoch_gap_s):
                data: bytes = await self.link.read()
        except TimeoutError:
            for fix in self.decoder.flush():
                self.publish(fix)
            data = await self.link.read()
        return data

    def close(self) -> None:
        self.link.close()

    def decode(self, data: bytes) -> None:
        for fix in self.decoder.feed(data, self.clock()):
            self.publish(fix)
        good, bad = self.decoder.take_counts()
        if good > 0:
            self.accepted(good)
        if bad > 0:
            self.rejected(bad, "bad checksum, malformed sentence or broken binary frame")
