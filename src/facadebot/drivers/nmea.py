"""NMEA 0183 codec: framing, checksums, and the sentences a GPS position needs.

Pure: bytes in, typed sentences and :class:`~facadebot.messages.GpsFix` out; no port, no
clock. :class:`NmeaFramer` cuts a byte stream into sentences (``$`` … ``*hh\\r\\n``) and
survives anything: a sentence with a bad checksum, no checksum, binary bytes, a truncated or
glued sentence is rejected and counted, and the next good one is still found.
:func:`parse_sentence` decodes GGA, RMC, VTG, GSA, GNS and GST from any talker (GP, GN, GL,
GA, GB, …). :class:`FixAssembler` merges the sentences of one epoch (same UTC time) into one
fix: position and quality from GGA or GNS, speed and course from RMC or VTG, sigmas from GST,
the date from RMC (UTC midnight rollover handled for epochs without a date).
"""

from __future__ import annotations

import calendar
import math
import time
from dataclasses import dataclass, field

from facadebot.errors import InputError
from facadebot.messages import FixQuality, GpsFix

KNOT_MPS = 1852.0 / 3600.0
KMH_MPS = 1000.0 / 3600.0
MAX_SENTENCE = 82 * 2
"""The standard allows 82 characters; some receivers send longer ones. Longer than this is garbage."""


class NmeaError(InputError):
    """A sentence that cannot be decoded (bad checksum, malformed field)."""


def checksum(body: bytes) -> int:
    """XOR of the bytes between ``$`` and ``*``."""
    # XOR is associative: fold 8 bytes at a time as one integer, then its 8 bytes.
    pad = body + bytes(-len(body) % 8)
    acc = 0
    for k in range(0, len(pad), 8):
        acc ^= int.from_bytes(pad[k : k + 8], "little")
    acc ^= acc >> 32
    acc ^= acc >> 16
    acc ^= acc >> 8
    return acc & 0xFF


_PRINTABLE = bytes(range(0x20, 0x7F))


@dataclass
class NmeaFramer:
    """Cuts a byte stream into checksummed sentence bodies; keeps counts of what it threw away."""

    require_checksum: bool = True
    buffer: bytearray = field(default_factory=bytearray)
    sentences: int = 0
    rejected: int = 0
    bad_checksum: int = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The complete sentence bodies (without ``$`` and ``*hh``) in ``data`` plus leftovers."""
        self.buffer += data
        out: list[bytes] = []
        while True:
            start = self.buffer.find(b"$")
            if start < 0:
                if len(self.buffer) > MAX_SENTENCE:
                    self.buffer.clear()
                return out
            if start > 0:
                del self.buffer[:start]
            end = self.buffer.find(b"\n")
            nxt = self.buffer.find(b"$", 1)
            if nxt >= 0 and (end < 0 or nxt < end):
                # A '$' before the line ends: the sentence was truncated (or two collided).
                candidate = bytes(self.buffer[:nxt])
                del self.buffer[:nxt]
                if not self._accept(candidate, out):
                    self.rejected += 1
                continue
            if end < 0:
                if len(self.buffer) > MAX_SENTENCE:
                    del self.buffer[:1]
                    self.rejected += 1
                    continue
                return out
            line = bytes(self.buffer[:end])
            del self.buffer[: end + 1]
            if not self._accept(line, out):
                self.rejected += 1

    def _accept(self, line: bytes, out: list[bytes]) -> bool:
        line = line.rstrip(b"\r\n ")
        if len(line) < 7 or len(line) > MAX_SENTENCE or not line.startswith(b"$"):
            return False
        if line.translate(None, _PRINTABLE):  # anything left is a control or non-ASCII byte
            return False
        star = line.rfind(b"*")
        if star < 0:
            if self.require_checksum:
                return False
            out.append(line[1:])
            self.sentences += 1
            return True
        body, given = line[1:star], line[star + 1 :]
        try:
            value = int(given, 16)
        except ValueError:
            return False
        if len(given) != 2 or checksum(body) != value:
            self.bad_checksum += 1
            return False
        out.append(body)
        self.sentences += 1
        return True


@dataclass(frozen=True)
class Sentence:
    talker: str
    kind: str
    fields: tuple[str, ...]


@dataclass(frozen=True)
class Position:
    """What one sentence says about the fix (None where it says nothing)."""

    kind: str
    utc_seconds_of_day: float | None = None
    date: tuple[int, int, int] | None = None
    lat_deg: float | None = None
    lon_deg: float | None = None
    quality: FixQuality | None = None
    satellites: int | None = None
    hdop: float | None = None
    alt_m: float | None = None
    speed_mps: float | None = None
    course_deg: float | None = None
    sigma_lat_m: float | None = None
    sigma_lon_m: float | None = None
    valid: bool = True


def split(body: bytes) -> Sentence:
    text = body.decode("ascii")
    parts = text.split(",")
    address = parts[0]
    if len(address) < 5 or not address.isalnum():
        raise NmeaError(f"bad address field {address!r}")
    if address.startswith("P"):  # proprietary: P + manufacturer
        return Sentence("P", address[1:], tuple(parts[1:]))
    return Sentence(address[:2], address[2:], tuple(parts[1:]))


def parse_sentence(body: bytes) -> Position | None:
    """Decode one checksummed sentence body; ``None`` for sentences a fix does not need."""
    s = split(body)
    decoder = _DECODERS.get(s.kind)
    if decoder is None:
        return None
    try:
        return decoder(s.fields)
    except (IndexError, ValueError) as err:
        raise NmeaError(f"{s.talker}{s.kind}: malformed field ({err})") from err


def _f(v: str) -> float | None:
    return float(v) if v.strip() else None


def _utc(v: str) -> float | None:
    if not v.strip():
        return None
    if len(v) < 6:
        raise ValueError(f"time {v!r}")
    h, m, sec = int(v[0:2]), int(v[2:4]), float(v[4:])
    if h > 23 or m > 59 or sec >= 61:
        raise ValueError(f"time {v!r}")
    return h * 3600 + m * 60 + sec


def _latlon(value: str, hemi: str, degrees_digits: int) -> float | None:
    if not value.strip():
        return None
    deg = int(value[:degrees_digits])
    minutes = float(value[degrees_digits:])
    if minutes >= 60:
        raise ValueError(f"minutes {value!r}")
    out = deg + minutes / 60.0
    if hemi in ("S", "W"):
        out = -out
    elif hemi not in ("N", "E"):
        raise ValueError(f"hemisphere {hemi!r}")
    return out


GGA_QUALITY = {
    0: FixQuality.NONE,
    1: FixQuality.AUTONOMOUS,
    2: FixQuality.DGPS,
    3: FixQuality.AUTONOMOUS,
    4: FixQuality.RTK_FIXED,
    5: FixQuality.RTK_FLOAT,
    6: FixQuality.DEAD_RECKONING,
    7: FixQuality.AUTONOMOUS,
    8: FixQuality.NONE,
    9: FixQuality.DGPS,
}
GNS_MODE = {
    "N": FixQuality.NONE,
    "A": FixQuality.AUTONOMOUS,
    "D": FixQuality.DGPS,
    "P": FixQuality.DGPS,
    "R": FixQuality.RTK_FIXED,
    "F": FixQuality.RTK_FLOAT,
    "E": FixQuality.DEAD_RECKONING,
    "M": FixQuality.NONE,
    "S": FixQuality.NONE,
}


def _gga(f: tuple[str, ...]) -> Position:
    q = int(f[5]) if f[5].strip() else 0
    return Position(
        "GGA",
        _utc(f[0]),
        None,
        _latlon(f[1], f[2], 2),
        _latlon(f[3], f[4], 3),
        GGA_QUALITY.get(q, FixQuality.NONE),
        int(f[6]) if f[6].strip() else None,
        _f(f[7]),
        _f(f[8]),
    )


def _gns(f: tuple[str, ...]) -> Position:
    modes = f[5].strip()
    best = max((GNS_MODE.get(c, FixQuality.NONE) for c in modes), default=FixQuality.NONE)
    return Position(
        "GNS",
        _utc(f[0]),
        None,
        _latlon(f[1], f[2], 2),
        _latlon(f[3], f[4], 3),
        best,
        int(f[6]) if f[6].strip() else None,
        _f(f[7]),
        _f(f[8]),
    )


def _rmc(f: tuple[str, ...]) -> Position:
    date = None
    if f[8].strip():
        d = f[8]
        day, month, yy = int(d[0:2]), int(d[2:4]), int(d[4:6])
        if not (1 <= day <= 31 and 1 <= month <= 12):
            raise ValueError(f"date {d!r}")
        date = (2000 + yy if yy < 80 else 1900 + yy, month, day)
    speed = _f(f[6])
    return Position(
        "RMC",
        _utc(f[0]),
        date,
        _latlon(f[2], f[3], 2),
        _latlon(f[4], f[5], 3),
        None,
        None,
        None,
        None,
        speed * KNOT_MPS if speed is not None else None,
        _f(f[7]),
        valid=f[1] == "A",
    )


def _vtg(f: tuple[str, ...]) -> Position:
    course = _f(f[0])
    knots = _f(f[4]) if len(f) > 4 else None
    kmh = _f(f[6]) if len(f) > 6 else None
    speed = knots * KNOT_MPS if knots is not None else (kmh * KMH_MPS if kmh is not None else None)
    return Position("VTG", course_deg=course, speed_mps=speed)


def _gst(f: tuple[str, ...]) -> Position:
    return Position("GST", _utc(f[0]), sigma_lat_m=_f(f[5]), sigma_lon_m=_f(f[6]))


def _gsa(f: tuple[str, ...]) -> Position:
    return Position("GSA", hdop=_f(f[15]) if len(f) > 15 else None)


_DECODERS = {"GGA": _gga, "GNS": _gns, "RMC": _rmc, "VTG": _vtg, "GST": _gst, "GSA": _gsa}


@dataclass
class FixAssembler:
    """Merges the sentences of each epoch into :class:`GpsFix` messages (see the module docstring)."""

    fixes_out: int = 0
    decode_errors: int = 0
    _date: tuple[int, int, int] | None = None
    _last_tod: float | None = None
    _epoch: dict[str, Position] = field(default_factory=dict)
    _speed: tuple[float | None, float | None] = (None, None)
    _sigma: tuple[float | None, float | None] = (None, None)

    def push(self, body: bytes, t_ns: int) -> GpsFix | None:
        """Decode one sentence; returns a fix when a GGA/GNS (or date-bearing RMC) completes one."""
        try:
            pos = parse_sentence(body)
        except NmeaError:
            self.decode_errors += 1
            return None
        if pos is None:
            return None
        if pos.kind == "RMC" and pos.date is not None:
            self._date = pos.date
        if pos.kind in ("RMC", "VTG") and pos.speed_mps is not None:
            self._speed = (pos.speed_mps, pos.course_deg)
        if pos.kind == "GST":
            self._sigma = (pos.sigma_lat_m, pos.sigma_lon_m)
        if pos.kind not in ("GGA", "GNS"):
            return None
        tod = pos.utc_seconds_of_day
        if (
            self._date is not None
            and tod is not None
            and self._last_tod is not None
            and tod + 43200 < self._last_tod
        ):
            y, m, d = self._date  # past midnight before the next RMC brought the new date
            tomorrow = time.gmtime(calendar.timegm((y, m, d, 0, 0, 0)) + 86400)
            self._date = (tomorrow.tm_year, tomorrow.tm_mon, tomorrow.tm_mday)
        self._last_tod = tod
        utc = None
        if self._date is not None and tod is not None:
            utc = calendar.timegm((*self._date, 0, 0, 0)) + tod
        quality = pos.quality or FixQuality.NONE
        if pos.lat_deg is None or pos.lon_deg is None:
            quality = FixQuality.NONE
        self.fixes_out += 1
        speed, course = self._speed
        return GpsFix(
            t_ns=t_ns,
            lat_deg=pos.lat_deg if pos.lat_deg is not None else math.nan,
            lon_deg=pos.lon_deg if pos.lon_deg is not None else math.nan,
            quality=quality,
            alt_m=pos.alt_m,
            hdop=pos.hdop,
            satellites=pos.satellites,
            sigma_east_m=self._sigma[1],
            sigma_north_m=self._sigma[0],
            speed_mps=speed,
            course_deg=course,
            utc_s=utc,
        )
