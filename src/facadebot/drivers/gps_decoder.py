"""Pure: one GPS receiver's byte stream → fixes. NMEA 0183, u-blox UBX and SiRF binary may
share the stream; the GPS driver and the NMEA log reader both use :class:`ReceiverDecoder`."""

from __future__ import annotations

from dataclasses import dataclass, field

from facadebot.messages import GpsFix

from .nmea import FixAssembler, NmeaFramer
from .sirf import MEASURE_NAVIGATION, SirfError, SirfSplitter, measure_navigation
from .ubx import NAV_PVT, UbxError, UbxSplitter, nav_pvt


@dataclass
class ReceiverDecoder:
    """Pure: the bytes of one receiver in, fixes out; NMEA, u-blox UBX and SiRF binary may
    share the stream.

    :meth:`take_counts` counts inputs since its last call (sentences and frames accepted; bad
    checksums, malformed sentences and broken frames rejected). ``week_reference_utc_s``
    resolves SiRF's 10-bit GPS week (None: the system clock).
    """

    ubx: UbxSplitter = field(default_factory=UbxSplitter)
    sirf: SirfSplitter = field(default_factory=SirfSplitter)
    framer: NmeaFramer = field(default_factory=NmeaFramer)
    assembler: FixAssembler = field(default_factory=FixAssembler)
    week_reference_utc_s: float | None = None
    binary_decode_errors: int = 0
    _counted: tuple[int, int] = (0, 0)

    def feed(self, data: bytes, t_ns: int) -> list[GpsFix]:
        text, ubx_frames = self.ubx.split(data)
        text, sirf_frames = self.sirf.split(text)
        fixes: list[GpsFix] = []
        for message in ubx_frames:
            if (message[0], message[1]) == NAV_PVT:
                try:
                    fixes.append(nav_pvt(message[2:], t_ns))
                except UbxError:
                    self.binary_decode_errors += 1
        for payload in sirf_frames:
            if payload[0] == MEASURE_NAVIGATION:
                try:
                    fixes.append(measure_navigation(payload, t_ns, self.week_reference_utc_s))
                except SirfError:
                    self.binary_decode_errors += 1
        for body in self.framer.feed(text):
            fixes.extend(self.assembler.push(body, t_ns))
        return fixes

    def flush(self) -> list[GpsFix]:
        """The fix of the NMEA epoch in progress (the stream went quiet or ended)."""
        return self.assembler.flush()

    def take_counts(self) -> tuple[int, int]:
        """(accepted, rejected) inputs since the previous call."""
        bad_total = (
            self.framer.rejected  # bad checksums included (framer.bad_checksum is a part)
            + self.assembler.decode_errors
            + self.ubx.rejected
            + self.sirf.rejected
            + self.binary_decode_errors
        )
        good_total = (
            self.framer.sentences
            - self.assembler.decode_errors
            + self.ubx.frames
            + self.sirf.frames
            - self.binary_decode_errors
        )
        good, bad = good_total - self._counted[0], bad_total - self._counted[1]
        self._counted = (good_total, bad_total)
        return good, bad
