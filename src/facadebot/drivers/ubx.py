"""u-blox UBX codec: the binary frames a u-blox receiver interleaves with (or sends instead of) NMEA.

Pure: bytes in, frames and :class:`~facadebot.messages.GpsFix` out. A frame is
``B5 62 class id length(u16 LE) payload ck_a ck_b`` with the 8-bit Fletcher checksum over
class … payload (u-blox 8 / M8 protocol description, "UBX frame structure").

Decoded: UBX-NAV-PVT (0x01 0x07), the navigation solution, into a fix — position (1e-7°),
height above mean sea level, UTC from its date/time fields (valid flags checked; ``nano``
applied and rounded to the millisecond, the solution's own epoch grid), fix type, carrier
solution (RTK float/fixed), differential flag, satellites, ground speed and heading of
motion, and ``hAcc`` as the 1-σ of each horizontal axis (u-blox calls it the horizontal
accuracy estimate and does not define it further; using it per axis is the conservative
reading). Other frames are counted and passed over.

:class:`UbxSplitter`'s messages are ``class, id, payload`` (the checksum checked).
"""

from __future__ import annotations

import calendar
import math
import struct
from dataclasses import dataclass
from typing import ClassVar

from facadebot.messages import FixQuality, GpsFix

from .framing import FrameSplitter

SYNC = b"\xb5\x62"
MAX_PAYLOAD = 4096
"""Longer than any navigation message; a larger length field is a false sync."""
NAV_PVT = (0x01, 0x07)
_PVT = struct.Struct("<IHBBBBBBIiBBBBiiiiIIiiiiiIIH")


def fletcher(data: bytes) -> tuple[int, int]:
    a = b = 0
    for byte in data:
        a = (a + byte) & 0xFF
        b = (b + a) & 0xFF
    return a, b


def frame(cls: int, msg_id: int, payload: bytes) -> bytes:
    """One UBX frame (for mocks and tests)."""
    body = bytes((cls, msg_id)) + len(payload).to_bytes(2, "little") + payload
    return SYNC + body + bytes(fletcher(body))


@dataclass
class UbxSplitter(FrameSplitter):
    """UBX frames out of a byte stream; each message is ``class, id, payload…``."""

    SYNC: ClassVar[bytes] = SYNC
    HEADER: ClassVar[int] = 6

    def frame_length(self, header: bytes) -> int | None:
        length = int.from_bytes(header[4:6], "little")
        return None if length > MAX_PAYLOAD else 8 + length

    def check(self, frame: bytes) -> bytes | None:
        body = frame[2:-2]
        if bytes(fletcher(body)) != frame[-2:]:
            return None
        return body[:2] + body[4:]


class UbxError(ValueError):
    """A UBX payload too short for its message."""


def nav_pvt(payload: bytes, t_ns: int) -> GpsFix:
    """Decode a UBX-NAV-PVT payload (92 bytes; longer ones from newer protocols are accepted)."""
    if len(payload) < 84:
        raise UbxError(f"NAV-PVT payload of {len(payload)} bytes (needs 92)")
    (
        _itow,
        year,
        month,
        day,
        hour,
        minute,
        sec,
        valid,
        _tacc,
        nano,
        fix_type,
        flags,
        _flags2,
        num_sv,
        lon,
        lat,
        _height,
        hmsl,
        hacc,
        _vacc,
        vel_n,
        vel_e,
        _vel_d,
        gspeed,
        head_mot,
        _sacc,
        _headacc,
        _pdop,
    ) = _PVT.unpack_from(payload)
    utc = None
    if valid & 0x03 == 0x03 and 1 <= month <= 12 and 1 <= day <= 31:
        utc = round(calendar.timegm((year, month, day, hour, minute, sec)) + nano * 1e-9, 3)
    fix_ok = bool(flags & 0x01)
    carrier = (flags >> 6) & 0x03
    if not fix_ok or fix_type in (0, 5):
        quality = FixQuality.NONE
    elif fix_type == 1:
        quality = FixQuality.DEAD_RECKONING
    elif carrier == 2:
        quality = FixQuality.RTK_FIXED
    elif carrier == 1:
        quality = FixQuality.RTK_FLOAT
    elif flags & 0x02:
        quality = FixQuality.DGPS
    else:
        quality = FixQuality.AUTONOMOUS
    positioned = quality != FixQuality.NONE
    mode = 1 if not positioned else (2 if fix_type in (1, 2) else 3)
    sigma = hacc * 1e-3 if positioned else None
    return GpsFix(
        t_ns=t_ns,
        lat_deg=lat * 1e-7 if positioned else math.nan,
        lon_deg=lon * 1e-7 if positioned else math.nan,
        quality=quality,
        alt_m=hmsl * 1e-3 if mode == 3 else None,
        hdop=None,
        satellites=num_sv,
        sigma_east_m=sigma,
        sigma_north_m=sigma,
        speed_mps=gspeed * 1e-3 if positioned else None,
        course_deg=(head_mot * 1e-5) % 360.0 if positioned and (vel_n or vel_e) else None,
        utc_s=utc,
        mode=mode,
    )
