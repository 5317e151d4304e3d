"""Binary frames interleaved with other bytes on one stream (u-blox UBX, SiRF binary).

A :class:`FrameSplitter` takes its protocol's frames out of a byte stream and hands every other
byte on (for the NMEA framer), so one port can carry both. A frame that fails its checksum or
claims an absurd length is not a frame: its sync bytes are passed on as garbage and counted.
A frame cut by the end of a read waits for the next read.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar


@dataclass
class FrameSplitter(ABC):
    pending: bytes = b""
    frames: int = 0
    rejected: int = 0

    SYNC: ClassVar[bytes] = b""
    HEADER: ClassVar[int] = 0
    """Bytes from the first sync byte to the first payload byte."""

    @abstractmethod
    def frame_length(self, header: bytes) -> int | None:
        """The whole frame's length from its header, None when the header is implausible."""

    @abstractmethod
    def check(self, frame: bytes) -> bytes | None:
        """The frame's message (what :meth:`split` returns) when it is whole and right."""

    def split(self, data: bytes) -> tuple[bytes, list[bytes]]:
        """(the bytes that are not this protocol's, the complete frames' messages)."""
        buf = self.pending + data
        if self.SYNC[0] not in buf:
            self.pending = b""
            return buf, []
        text: list[bytes] = []
        out: list[bytes] = []
        pos = 0
        while True:
            i = buf.find(self.SYNC, pos)
            if i < 0:
                tail = buf[pos:]
                keep = 1 if tail.endswith(self.SYNC[:1]) else 0  # a sync split across reads
                self.pending = tail[len(tail) - keep :]
                text.append(tail[: len(tail) - keep])
                return b"".join(text), out
            text.append(buf[pos:i])
            if len(buf) - i < self.HEADER:
                self.pending = buf[i:]
                return b"".join(text), out
            length = self.frame_length(buf[i : i + self.HEADER])
            if length is None:
                self.rejected += 1
                text.append(buf[i : i + len(self.SYNC)])
                pos = i + len(self.SYNC)
                continue
            end = i + length
            if len(buf) < end:
                self.pending = buf[i:]
                return b"".join(text), out
            message = self.check(buf[i:end])
            if message is None:
                self.rejected += 1
                text.append(buf[i : i + len(self.SYNC)])
                pos = i + len(self.SYNC)
                continue
            out.append(message)
            self.frames += 1
            pos = end
