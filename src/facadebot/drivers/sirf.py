"""SiRF binary codec: the frames of SiRFstar receivers in binary mode.

Pure: bytes in, frames and :class:`~facadebot.messages.GpsFix` out. A frame is
``A0 A2 length(u15 BE) payload checksum(u15 BE) B0 B3``, the checksum the sum of the payload
bytes modulo 2¹⁵ (SiRF Binary Protocol Reference Manual).

Decoded: MID 2, *Measure Navigation Data Out* — the fix as gpsd takes it (gpsd ignores the
geodetic MID 41 because older firmware leaves its time empty):

- position: ECEF metres → WGS 84 latitude, longitude (pyproj, EPSG 4978 → 4979); the height
  is ellipsoidal, so ``alt_m`` (above mean sea level elsewhere) stays empty;
- velocity: ECEF m/s × 8 → east/north → ground speed and course;
- mode: navigation type 4 (≥ 4 satellites, Kalman) or 6 (3-D least squares) → 3-D;
  1, 2, 3, 5 → 2-D; 7 dead reckoning; 0 no fix; the DGPS bit → DGPS quality;
- time: GPS week (10 bits, so ambiguous every 19.6 years: resolved to the rollover period
  nearest ``reference_utc_s`` — the system clock on the robot, the capture date in a
  replay) and time of week (s × 100), minus :data:`LEAP_SECONDS` (the message carries no
  UTC offset; 18 s is correct since 2017-01-01, and it is what gpsd applies as well).
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass
from typing import ClassVar

from facadebot.messages import FixQuality, GpsFix

from .framing import FrameSplitter

SYNC = b"\xa0\xa2"
END = b"\xb0\xb3"
MAX_PAYLOAD = 1023
"""The protocol allows up to 2¹¹ − 1; a larger length field is a false sync."""
LEAP_SECONDS = 18
GPS_EPOCH_UNIX_S = 315964800  # 1980-01-06T00:00:00Z
WEEK_S = 7 * 86400
ROLLOVER_WEEKS = 1024
MEASURE_NAVIGATION = 2
_MID2 = struct.Struct(">BiiihhhBBBHIB")


def checksum(payload: bytes) -> int:
    return sum(payload) & 0x7FFF


def frame(payload: bytes) -> bytes:
    """One SiRF binary frame (for mocks and tests)."""
    n = len(payload)
    return SYNC + n.to_bytes(2, "big") + payload + checksum(payload).to_bytes(2, "big") + END


@dataclass
class SirfSplitter(FrameSplitter):
    """SiRF binary frames out of a byte stream; each message is the payload (``MID, …``)."""

    SYNC: ClassVar[bytes] = SYNC
    HEADER: ClassVar[int] = 4

    def frame_length(self, header: bytes) -> int | None:
        length = int.from_bytes(header[2:4], "big")
        return None if length == 0 or length > MAX_PAYLOAD else 8 + length

    def check(self, data: bytes) -> bytes | None:
        payload = data[4:-4]
        if data[-2:] != END or int.from_bytes(data[-4:-2], "big") != checksum(payload):
            return None
        return payload


class SirfError(ValueError):
    """A SiRF payload too short for its message."""


_TO_GEODETIC = None


def _geodetic(x: float, y: float, z: float) -> tuple[float, float]:
    global _TO_GEODETIC
    if _TO_GEODETIC is None:
        from pyproj import Transformer

        _TO_GEODETIC = Transformer.from_crs(4978, 4979, always_xy=True)
    lon, lat, _h = _TO_GEODETIC.transform(x, y, z)
    return float(lat), float(lon)


def measure_navigation(payload: bytes, t_ns: int, reference_utc_s: float | None = None) -> GpsFix:
    """Decode MID 2 (41 bytes; later firmware sends 47, the rest is ignored)."""
    if len(payload) < 41 or payload[0] != MEASURE_NAVIGATION:
        raise SirfError(f"MID 2 payload of {len(payload)} bytes (needs 41)")
    _mid, x, y, z, vx8, vy8, vz8, navtype, dop5, _mode2, week10, tow100, _nsv = _MID2.unpack_from(
        payload
    )
    pmode = navtype & 0x07
    if pmode == 0:
        quality = FixQuality.NONE
    elif pmode == 7:
        quality = FixQuality.DEAD_RECKONING
    elif navtype & 0x80:
        quality = FixQuality.DGPS
    else:
        quality = FixQuality.AUTONOMOUS
    mode = 1 if quality == FixQuality.NONE else (3 if pmode in (4, 6) else 2)
    reference = time.time() if reference_utc_s is None else reference_utc_s
    week_now = (reference - GPS_EPOCH_UNIX_S) / WEEK_S
    week = week10 + ROLLOVER_WEEKS * round((week_now - week10) / ROLLOVER_WEEKS)
    utc = GPS_EPOCH_UNIX_S + week * WEEK_S + tow100 / 100.0 - LEAP_SECONDS
    lat = lon = math.nan
    speed = course = None
    if quality != FixQuality.NONE:
        lat, lon = _geodetic(float(x), float(y), float(z))
        vx, vy, vz = vx8 / 8.0, vy8 / 8.0, vz8 / 8.0
        sl, cl = math.sin(math.radians(lat)), math.cos(math.radians(lat))
        so, co = math.sin(math.radians(lon)), math.cos(math.radians(lon))
        east = -so * vx + co * vy
        north = -sl * co * vx - sl * so * vy + cl * vz
        speed = math.hypot(east, north)
        course = math.degrees(math.atan2(east, north)) % 360.0
    return GpsFix(
        t_ns,
        lat,
        lon,
        quality,
        None,
        dop5 / 5.0 if mode == 2 else None,  # byte 20 is the HDOP in 2-D, the PDOP in 3-D
        None,
        None,
        None,
        speed,
        course,
        round(utc, 3),
        mode,
    )
