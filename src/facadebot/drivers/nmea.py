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
import functools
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
    """XOR of the bytes between ``$`` and ``*`` (bodies up to 256 bytes)."""
    # XOR is associative: read the body as one integer and fold it onto itself. Each fold
    # leaves the low half right; what stays above only ever shifts into bits later discarded.
    x = int.from_bytes(body, "little")
    x ^= x >> 1024
    x ^= x >> 512
    x ^= x >> 256
    x ^= x >> 128
    x ^= x >> 64
    x ^= x >> 32
    x ^= x >> 16
    x ^= x >> 8
    return x & 0xFF


_PRINTABLE = bytes(range(0x20, 0x7F))


@dataclass
class NmeaFramer:
    """Cuts a byte stream into checksummed sentence bodies; keeps counts of what it threw away.

    A sentence runs from ``$`` to the end of its line. A ``$`` inside a line means the
    sentence before it was cut short (or two collided): the piece before it is rejected and
    the new one still read. Bytes before the first ``$`` of a line (binary packets of other
    protocols, line noise) are skipped without being counted as sentences.
    """

    require_checksum: bool = True
    buffer: bytes = b""
    sentences: int = 0
    rejected: int = 0
    bad_checksum: int = 0

    def feed(self, data: bytes) -> list[bytes]:
        """The complete sentence bodies (without ``$`` and ``*hh``) in ``data`` plus leftovers."""
        lines = (self.buffer + data).split(b"\n")
        rest = lines.pop()
        if (
            len(rest) > MAX_SENTENCE
        ):  # no line end in sight: keep only a sentence that may still end
            start = rest.rfind(b"$")
            if start < 0 or len(rest) - start > MAX_SENTENCE:
                if start >= 0:
                    self.rejected += 1
                rest = b""
            else:
                if rest.count(b"$") > 1:
                    self.rejected += rest.count(b"$", 0, start)
                rest = rest[start:]
        self.buffer = rest
        out: list[bytes] = []
        append = out.append
        for line in lines:
            start = line.find(b"$")
            if start < 0:
                continue
            if line.find(b"$", start + 1) >= 0:  # truncated or colliding sentences
                pieces = line[start + 1 :].split(b"$")
                self.rejected += len(pieces) - 1
                line = b"$" + pieces[-1]
                start = 0
            body = self._check(line[start + 1 :].rstrip(b"\r "))
            if body is None:
                self.rejected += 1
            else:
                append(body)
        self.sentences += len(out)
        return out

    def _check(self, text: bytes) -> bytes | None:
        """The body of one ``$``-less sentence when it is well-formed and its checksum right."""
        n = len(text)
        if n < 6 or n >= MAX_SENTENCE or text.translate(None, _PRINTABLE):
            return None  # too short or long, or a control / non-ASCII byte inside
        if n > 3 and text[n - 3] == 0x2A:  # '*hh'
            body = text[: n - 3]
            try:
                given = int(text[n - 2 :], 16)
            except ValueError:
                return None
            if checksum(body) != given:
                self.bad_checksum += 1
                return None
            return body
        if b"*" in text or self.require_checksum:
            return None
        return text


@dataclass(slots=True)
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
    """RMC/GLL status A (and a mode indicator other than N)."""
    fix_type: int | None = None
    """GSA: 1 no fix, 2 2-D, 3 3-D."""


def split(body: bytes) -> tuple[str, str, list[str]]:
    """(talker, sentence type, fields) of a body; talker ``P`` for proprietary sentences."""
    parts = body.decode("ascii").split(",")
    address = parts[0]
    if len(address) < 5 or not address.isalnum():
        raise NmeaError(f"bad address field {address!r}")
    if address[0] == "P":  # proprietary: P + manufacturer
        return "P", address[1:], parts[1:]
    return address[:2], address[2:], parts[1:]


def parse_sentence(body: bytes) -> Position | None:
    """Decode one checksummed sentence body; ``None`` for sentences a fix does not need."""
    talker, kind, fields = split(body)
    return _decode(talker, kind, fields)


def _decode(talker: str, kind: str, fields: list[str]) -> Position | None:
    decoder = _DECODERS.get(kind) if talker != "P" else None
    if decoder is None:
        return None
    try:
        return decoder(fields)
    except (IndexError, ValueError) as err:
        raise NmeaError(f"{talker}{kind}: malformed field ({err})") from err


def _f(v: str) -> float | None:
    return float(v) if v else None


# The sentences of one epoch repeat its time and position fields verbatim: small caches make
# the second and later sentences of an epoch cheap (bounded; errors are never cached).
@functools.lru_cache(maxsize=16)
def _utc(v: str) -> float | None:
    if not v:
        return None
    if len(v) < 6:
        raise ValueError(f"time {v!r}")
    h, m, sec = int(v[0:2]), int(v[2:4]), float(v[4:])
    if h > 23 or m > 59 or sec >= 61:
        raise ValueError(f"time {v!r}")
    return h * 3600 + m * 60 + sec


@functools.lru_cache(maxsize=16)
def _latlon(value: str, hemi: str, degrees_digits: int) -> float | None:
    if not value:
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
"""GNS mode characters, also the NMEA 2.3 mode indicator that ends RMC and GLL."""


def _gga(f: list[str]) -> Position:
    q = int(f[5]) if f[5] else 0
    return Position(
        "GGA",
        _utc(f[0]),
        None,
        _latlon(f[1], f[2], 2),
        _latlon(f[3], f[4], 3),
        GGA_QUALITY.get(q, FixQuality.NONE),
        int(f[6]) if f[6] else None,
        _f(f[7]),
        _f(f[8]),
    )


def _gns(f: list[str]) -> Position:
    modes = f[5].strip()
    best = max((GNS_MODE.get(c, FixQuality.NONE) for c in modes), default=FixQuality.NONE)
    return Position(
        "GNS",
        _utc(f[0]),
        None,
        _latlon(f[1], f[2], 2),
        _latlon(f[3], f[4], 3),
        best,
        int(f[6]) if f[6] else None,
        _f(f[7]),
        _f(f[8]),
    )


def _mode_indicator(f: list[str], index: int, valid: bool) -> FixQuality:
    """The quality an RMC/GLL implies: its mode indicator (NMEA 2.3) or just its status."""
    mode = f[index].strip()[:1] if len(f) > index else ""
    if not valid:
        return FixQuality.NONE
    return GNS_MODE.get(mode, FixQuality.AUTONOMOUS) if mode else FixQuality.AUTONOMOUS


@functools.lru_cache(maxsize=4)
def _ddmmyy(d: str) -> tuple[int, int, int] | None:
    if not d:
        return None
    day, month, yy = int(d[0:2]), int(d[2:4]), int(d[4:6])
    if not (1 <= day <= 31 and 1 <= month <= 12):
        raise ValueError(f"date {d!r}")
    return (2000 + yy if yy < 80 else 1900 + yy, month, day)


def _rmc(f: list[str]) -> Position:
    speed = _f(f[6])
    if f[1] != "A":
        quality = FixQuality.NONE
    elif len(f) > 11 and f[11]:
        quality = GNS_MODE.get(f[11][:1], FixQuality.AUTONOMOUS)
    else:
        quality = FixQuality.AUTONOMOUS
    return Position(
        "RMC",
        _utc(f[0]),
        _ddmmyy(f[8]),
        _latlon(f[2], f[3], 2),
        _latlon(f[4], f[5], 3),
        quality,
        speed_mps=speed * KNOT_MPS if speed is not None else None,
        course_deg=_f(f[7]),
        valid=quality != FixQuality.NONE,
    )


def _gll(f: list[str]) -> Position:
    quality = _mode_indicator(f, 6, len(f) > 5 and f[5] == "A")
    return Position(
        "GLL",
        _utc(f[4]) if len(f) > 4 else None,
        None,
        _latlon(f[0], f[1], 2),
        _latlon(f[2], f[3], 3),
        quality,
        valid=quality != FixQuality.NONE,
    )


def _zda(f: list[str]) -> Position:
    date = None
    if f[1].strip() and f[2].strip() and f[3].strip():
        day, month, year = int(f[1]), int(f[2]), int(f[3])
        if not (1 <= day <= 31 and 1 <= month <= 12 and 1980 <= year <= 2999):
            raise ValueError(f"date {f[1]}.{f[2]}.{f[3]}")
        date = (year, month, day)
    return Position("ZDA", _utc(f[0]), date)


def _vtg(f: list[str]) -> Position:
    course = _f(f[0])
    knots = _f(f[4]) if len(f) > 4 else None
    kmh = _f(f[6]) if len(f) > 6 else None
    speed = knots * KNOT_MPS if knots is not None else (kmh * KMH_MPS if kmh is not None else None)
    return Position("VTG", course_deg=course, speed_mps=speed)


def _gst(f: list[str]) -> Position:
    return Position("GST", _utc(f[0]), sigma_lat_m=_f(f[5]), sigma_lon_m=_f(f[6]))


def _gsa(f: list[str]) -> Position:
    fix_type = int(f[1]) if f[1].strip() else None
    if fix_type is not None and fix_type not in (1, 2, 3):
        raise ValueError(f"fix type {f[1]!r}")
    return Position("GSA", hdop=_f(f[15]) if len(f) > 15 else None, fix_type=fix_type)


_DECODERS = {
    "GGA": _gga,
    "GNS": _gns,
    "RMC": _rmc,
    "GLL": _gll,
    "ZDA": _zda,
    "VTG": _vtg,
    "GST": _gst,
    "GSA": _gsa,
}
POSITION_KINDS = ("GGA", "GNS", "RMC", "GLL")
"""Sentences that carry a position, in the order an epoch's position is taken from them."""
GNSS_TALKERS = frozenset({"GP", "GL", "GA", "GB", "BD", "GN", "GQ", "QZ", "GI"})
"""NMEA 0183 talker IDs of GNSS receivers: GPS, GLONASS, Galileo, BeiDou (GB, BD), a combined
solution (GN), QZSS (GQ, QZ), NavIC (GI). Sentences from other talkers on the same port (a
chartplotter multiplexes its SDHDG, WIMWV, IIXDR, … into the GPS stream) are not the receiver's:
:class:`FixAssembler` ignores them."""


@dataclass(slots=True)
class _Epoch:
    tod: float | None = None
    t_ns: int | None = None
    parts: dict[str, Position] = field(default_factory=dict)
    last_kind: str = ""


@dataclass
class FixAssembler:
    """Merges the sentences of each epoch (navigation cycle) into one :class:`GpsFix`.

    An epoch is the run of sentences that share one UTC time of day; sentences without a time
    (GSA, VTG) belong to the epoch they arrive in. An epoch closes when a sentence with another
    time arrives, or — once learnt — when the receiver's last sentence of a cycle (the *cycle
    ender*: the sentence type that ended two cycles in a row, as gpsd does it) arrives, so a
    fix is out at the end of its cycle, not one cycle late. An epoch without any position
    sentence (GGA, GNS, RMC, GLL) gives no fix; :meth:`flush` closes the last one at the end
    of a log.

    Only the receiver's own sentences count: those of a GNSS talker (:data:`GNSS_TALKERS`) and
    proprietary ones (``$P…``, the receiver maker's, such as Garmin's PGRME). A sentence from
    another talker (SDHDG, WIMWV, IIXDR: instruments a chartplotter multiplexes into the GPS
    stream) neither starts, joins nor ends an epoch and is never learnt as the cycle ender; it
    is counted in ``other_talkers``. (Learnt from every talker, SDHDG — sent several times a
    cycle — became the ender and split each GPS epoch into two or three fixes of one time.)
    A learnt ender is forgotten when a new time arrives before it (it was lost, or a
    multiplexer's timing shifted), and learnt again from the closes that follow, so it does not
    go on cutting epochs in two. An epoch that repeats the one just out sentence for sentence
    (a chartplotter resending its last GPS data) gives no second fix (``repeated_epochs``).

    The fix takes its position, quality, altitude, satellites and HDOP from GGA (or GNS),
    falling back to a valid RMC, then GLL (receivers that send no GGA, or whose GGA was
    corrupt); the date from the epoch's RMC or ZDA (else the last date seen, rolled over at
    UTC midnight); speed and course from RMC or VTG; the 1-σ errors from GST; HDOP from GSA
    when GGA gave none. ``mode`` is gpsd's: 1 no position, 3 when the epoch has an altitude or
    the last GSA said 3-D, otherwise 2.
    """

    fixes_out: int = 0
    decode_errors: int = 0
    other_talkers: int = 0
    """Sentences ignored because a talker other than a GNSS receiver sent them."""
    repeated_epochs: int = 0
    """Epochs that repeated the one before them sentence for sentence (given no fix)."""
    ender: str | None = None
    """The learnt cycle ender (sentence type), None until two cycles agreed."""
    _ender_candidate: str | None = None
    _date: tuple[int, int, int] | None = None
    _last_tod: float | None = None
    _last_parts: dict[str, Position] = field(default_factory=dict)
    _gsa_fix_type: int | None = None
    _day_start: tuple[tuple[int, int, int] | None, int] = (None, 0)
    _epoch: _Epoch = field(default_factory=_Epoch)

    def push(self, body: bytes, t_ns: int) -> list[GpsFix]:
        """Add one sentence body received at ``t_ns``; returns the fixes of the epochs it closed."""
        try:
            talker, kind, fields = split(body)
            if talker not in GNSS_TALKERS and talker != "P":
                self.other_talkers += 1
                return []
            pos = _decode(talker, kind, fields)
        except (NmeaError, UnicodeDecodeError):
            self.decode_errors += 1
            return []
        out: list[GpsFix] = []
        epoch = self._epoch
        tod = pos.utc_seconds_of_day if pos is not None else None
        if tod is not None and epoch.tod is not None and tod != epoch.tod:
            # A new time before the learnt ender: it no longer ends the cycle (it was lost, or
            # a multiplexer's timing shifted); forget it, learn again from this close on.
            self.ender = None
            out.extend(self._close(learn=True))
            epoch = self._epoch
        if epoch.t_ns is None:
            epoch.t_ns = t_ns
        if pos is not None:
            if tod is not None and epoch.tod is None:
                epoch.tod = tod
            old = epoch.parts.get(pos.kind)
            if not (
                pos.kind == "GSA" and old is not None and (old.fix_type or 0) >= (pos.fix_type or 0)
            ):
                epoch.parts[pos.kind] = pos  # one GSA per constellation: keep the best
        epoch.last_kind = kind
        if kind == self.ender:
            out.extend(self._close(learn=False))
        return out

    def flush(self) -> list[GpsFix]:
        """Close the epoch in progress: the port went quiet, or the log ended. A quiet port
        after a sentence says that sentence ended the cycle, so it counts towards learning
        the cycle ender like an epoch closed by the next one."""
        return self._close(learn=True)

    def _close(self, *, learn: bool) -> list[GpsFix]:
        epoch, self._epoch = self._epoch, _Epoch()
        if learn and epoch.last_kind and epoch.last_kind != "GSV":
            # GSV comes in parts and often every few cycles only: never an ender.
            if epoch.last_kind == self._ender_candidate:
                self.ender = epoch.last_kind
            self._ender_candidate = epoch.last_kind
        fix = self._fix(epoch)
        return [] if fix is None else [fix]

    def _fix(self, epoch: _Epoch) -> GpsFix | None:
        parts = epoch.parts
        gsa = parts.get("GSA")
        if gsa is not None and gsa.fix_type is not None:
            self._gsa_fix_type = gsa.fix_type
        if "GGA" not in parts and "RMC" not in parts and "GNS" not in parts and "GLL" not in parts:
            return None
        if epoch.tod is not None and epoch.tod == self._last_tod and parts == self._last_parts:
            self.repeated_epochs += 1  # the epoch just out, sent again: no second fix
            return None
        self._last_parts = parts
        for kind in ("RMC", "ZDA"):
            dated = parts.get(kind)
            if dated is not None and dated.date is not None:
                self._date = dated.date
                break
        else:
            tod = epoch.tod
            if (
                self._date is not None
                and tod is not None
                and self._last_tod is not None
                and tod + 43200 < self._last_tod  # past midnight before a date came with it
            ):
                y, m, d = self._date
                tomorrow = time.gmtime(calendar.timegm((y, m, d, 0, 0, 0)) + 86400)
                self._date = (tomorrow.tm_year, tomorrow.tm_mon, tomorrow.tm_mday)
        if epoch.tod is not None:
            self._last_tod = epoch.tod
        utc = None
        if self._date is not None and epoch.tod is not None:
            if self._day_start[0] != self._date:
                self._day_start = (self._date, calendar.timegm((*self._date, 0, 0, 0)))
            utc = self._day_start[1] + epoch.tod
        best: Position | None = None
        for kind in POSITION_KINDS:
            p = parts.get(kind)
            if (
                p is not None
                and p.valid
                and p.lat_deg is not None
                and p.lon_deg is not None
                and p.quality not in (None, FixQuality.NONE)
            ):
                best = p
                break
        fix_data = parts.get("GGA") or parts.get("GNS")
        motion = parts.get("RMC")
        if motion is None or motion.speed_mps is None:
            motion = parts.get("VTG")
        gst = parts.get("GST")
        hdop = fix_data.hdop if fix_data is not None else None
        if hdop is None and gsa is not None:
            hdop = gsa.hdop
        if best is None:
            quality, lat, lon, alt, mode = FixQuality.NONE, math.nan, math.nan, None, 1
        else:
            quality = best.quality or FixQuality.AUTONOMOUS
            lat, lon = best.lat_deg or 0.0, best.lon_deg or 0.0
            alt = best.alt_m if best.kind in ("GGA", "GNS") else None
            mode = 3 if alt is not None or self._gsa_fix_type == 3 else 2
        self.fixes_out += 1
        return GpsFix(  # positional: this is the decoder's hot path
            epoch.t_ns if epoch.t_ns is not None else 0,
            lat,
            lon,
            quality,
            alt,
            hdop,
            fix_data.satellites if fix_data is not None else None,
            gst.sigma_lon_m if gst is not None else None,  # east
            gst.sigma_lat_m if gst is not None else None,  # north
            motion.speed_mps if motion is not None else None,
            motion.course_deg if motion is not None else None,
            utc,
            mode,
        )
