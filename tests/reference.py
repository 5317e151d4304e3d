"""Slow, obvious reference implementations that the fast library code is checked against.

:func:`reference_cast` casts each ray as a shapely LineString and intersects it with every
wall, one ray at a time. It shares nothing with :mod:`facadebot.planning.raycast` but the
rules: first hit with t > ε, ties to the lower wall index, a wall lying along the ray does not
count. The benchmark imports it too, to measure the fast caster against it.

:func:`pynmea2_epochs` decodes a receiver's NMEA stream with pynmea2, sentence by sentence,
and merges each epoch's sentences the obvious way: the GPS tests compare our codec and driver
with it where gpsd published no reference output.
"""

from __future__ import annotations

import calendar
from typing import Any

import numpy as np
import shapely
from shapely.geometry import LineString, Point

T_EPS_M = 1e-6


def reference_cast(
    positions: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_rays: int, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(wall index or -1, distance or inf) for every (position, ray), shapely per ray."""
    walls = [LineString([a, b]) for a, b in zip(starts, ends, strict=True)]
    tree = shapely.STRtree(walls)
    n = len(positions)
    out_wall = np.full((n, n_rays), -1, dtype=np.int64)
    out_t = np.full((n, n_rays), np.inf)
    for i, q in enumerate(positions):
        origin = Point(q)
        for k in range(n_rays):
            phi = 2.0 * np.pi * k / n_rays
            ray = LineString([q, q + max_range_m * np.array([np.cos(phi), np.sin(phi)])])
            best_t, best_e = np.inf, -1
            for e in sorted(int(x) for x in tree.query(ray)):
                hit = ray.intersection(walls[e])
                if hit.is_empty or hit.geom_type != "Point":
                    continue  # no hit, or the wall lies along the ray
                t = origin.distance(hit)
                if t > T_EPS_M and t < best_t:
                    best_t, best_e = t, e
            out_wall[i, k] = best_e
            out_t[i, k] = best_t
    return out_wall, out_t


def bruteforce_cast(
    positions: np.ndarray, starts: np.ndarray, ends: np.ndarray, n_rays: int, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The obvious vectorised method: every ray against every wall (n × rays × walls)."""
    phi = 2.0 * np.pi * np.arange(n_rays) / n_rays
    r = np.column_stack([np.cos(phi), np.sin(phi)])
    s = ends - starts
    out_wall = np.full((len(positions), n_rays), -1, dtype=np.int64)
    out_t = np.full((len(positions), n_rays), np.inf)
    denom = r[:, None, 0] * s[None, :, 1] - r[:, None, 1] * s[None, :, 0]  # (rays, walls)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, q in enumerate(positions):
            aq = starts - q
            t = (aq[None, :, 0] * s[None, :, 1] - aq[None, :, 1] * s[None, :, 0]) / denom
            u = (aq[None, :, 0] * r[:, None, 1] - aq[None, :, 1] * r[:, None, 0]) / denom
            t = np.where((t > T_EPS_M) & (t <= max_range_m) & (u >= 0) & (u <= 1), t, np.inf)
            best = np.argmin(t, axis=1)
            out_t[i] = t[np.arange(n_rays), best]
            out_wall[i] = np.where(np.isfinite(out_t[i]), best, -1)
    return out_wall, out_t


def naive_criminisi(
    image: np.ndarray, target: np.ndarray, patch: int = 11, max_steps: int | None = None
) -> tuple[np.ndarray, int]:
    """Criminisi et al. written the straightforward NumPy way, as a speed baseline.

    Every step recomputes the front and all priorities over the whole image and scores every
    source patch of the image by a sliding-window SSD; same rules as the fast version.
    """
    from numpy.lib.stride_tricks import sliding_window_view

    img = image.astype(np.float32).copy()
    target = target.copy()
    h = patch // 2
    rows, cols = target.shape
    source = ~target
    conf = source.astype(np.float32)
    windows_src = sliding_window_view(source, (patch, patch))
    valid_source = windows_src.all(axis=(2, 3))
    steps = 0
    while target.any() and (max_steps is None or steps < max_steps):
        known = ~target
        front = []
        for y, x in zip(*np.nonzero(target), strict=True):
            if known[max(0, y - 1) : y + 2, max(0, x - 1) : x + 2].any():
                front.append((y, x))
        best_p, best_pri = None, -1.0
        gray = img.mean(axis=2)
        gy, gx = np.gradient(np.where(known, gray, 0.0))
        ny, nx = np.gradient(known.astype(np.float32))
        for y, x in front:
            y0, y1, x0, x1 = (
                max(0, y - h),
                min(rows, y + h + 1),
                max(0, x - h),
                min(cols, x + h + 1),
            )
            c = conf[y0:y1, x0:x1].sum() / patch**2
            n = np.hypot(nx[y, x], ny[y, x]) or 1.0
            d = abs(-gy[y, x] * nx[y, x] / n + gx[y, x] * ny[y, x] / n) / 255.0
            if c * (d + 1e-3) > best_pri:
                best_pri, best_p = c * (d + 1e-3), (y, x)
        assert best_p is not None
        py, px = min(max(best_p[0], h), rows - h - 1), min(max(best_p[1], h), cols - h - 1)
        tpl = img[py - h : py + h + 1, px - h : px + h + 1]
        msk = known[py - h : py + h + 1, px - h : px + h + 1]
        windows = sliding_window_view(img, (patch, patch, img.shape[2]))[:, :, 0]
        ssd = (((windows - tpl) ** 2) * msk[None, None, :, :, None]).sum(axis=(2, 3, 4))
        ssd[~valid_source] = np.inf
        qy, qx = np.unravel_index(int(np.argmin(ssd)), ssd.shape)
        holes = ~msk
        img[py - h : py + h + 1, px - h : px + h + 1][holes] = img[
            qy : qy + patch, qx : qx + patch
        ][holes]
        conf[py - h : py + h + 1, px - h : px + h + 1][holes] = best_pri
        target[py - h : py + h + 1, px - h : px + h + 1] &= msk
        steps += 1
    return img, steps


# --------------------------------------------------------------------------- NMEA, by pynmea2

KNOT_MPS = 1852.0 / 3600.0
POSITION_SENTENCES = ("GGA", "GNS", "RMC", "GLL")


def nmea_sentence(body: str) -> bytes:
    """``$BODY*CS\\r\\n`` with the NMEA checksum (XOR of the body's bytes), written out here
    rather than taken from the codec under test."""
    cs = 0
    for byte in body.encode("ascii"):
        cs ^= byte
    return f"${body}*{cs:02X}\r\n".encode("ascii")


def pynmea2_sentences(data: bytes) -> list[Any]:
    """Every talker sentence of ``data`` that pynmea2 parses with a good checksum, in order
    (proprietary ``$P…`` sentences carry no position or time we compare)."""
    import pynmea2

    out = []
    for raw in data.splitlines():
        line = raw.decode("ascii", "replace").strip()
        start = line.find("$")
        if start < 0:
            continue
        try:
            sentence = pynmea2.parse(line[start:], check=True)
        except (pynmea2.ParseError, AttributeError, ValueError):
            continue
        if isinstance(sentence, pynmea2.TalkerSentence):
            out.append(sentence)
    return out


def seconds_of_day(sentence: Any) -> float | None:
    ts = getattr(sentence, "timestamp", None)
    if ts is None or not hasattr(ts, "hour"):
        return None
    return ts.hour * 3600 + ts.minute * 60 + ts.second + ts.microsecond / 1e6


def has_position(sentence: Any) -> bool:
    """pynmea2's reading of "this sentence holds a valid position"."""
    kind = sentence.sentence_type
    if kind not in POSITION_SENTENCES or not getattr(sentence, "lat", ""):
        return False
    if kind == "GGA":
        return bool(sentence.gps_qual) and int(sentence.gps_qual) > 0
    if kind == "GNS":
        return any(c not in "N" for c in (sentence.mode_indicator or "N"))
    return bool(sentence.status == "A")


def pynmea2_epochs(data: bytes) -> list[dict[str, Any]]:
    """The fixes a receiver's NMEA stream says, decoded by pynmea2 and merged the obvious way:
    an epoch is a run of sentences with one UTC time (untimed sentences join the epoch they
    arrive in); each epoch with a position sentence is one fix, its position from the first of
    GGA, GNS, RMC, GLL that holds a valid one, altitude, satellites and HDOP from GGA (or
    GNS; HDOP from the epoch's first GSA where they give none), speed and course from RMC (from
    VTG where the RMC has no speed), the date from the epoch's RMC or ZDA, else the last one."""
    epochs: list[list[Any]] = []
    current: list[Any] = []
    tod: float | None = None
    for s in pynmea2_sentences(data):
        t = seconds_of_day(s)
        if t is not None and tod is not None and t != tod:
            epochs.append(current)
            current = []
        if t is not None:
            tod = t
        current.append(s)
    epochs.append(current)
    out = []
    date: tuple[int, int, int] | None = None
    for sentences in epochs:
        parts: dict[str, Any] = {}
        for s in sentences:
            parts.setdefault(s.sentence_type, s)
        if not any(k in parts for k in POSITION_SENTENCES):
            continue
        rmc, zda = parts.get("RMC"), parts.get("ZDA")
        if rmc is not None and rmc.datestamp is not None:
            date = (rmc.datestamp.year, rmc.datestamp.month, rmc.datestamp.day)
        elif zda is not None and zda.year:
            date = (int(zda.year), int(zda.month), int(zda.day))
        best = next(
            (parts[k] for k in POSITION_SENTENCES if k in parts and has_position(parts[k])), None
        )
        fix_data = parts.get("GGA") or parts.get("GNS")
        t = next(seconds_of_day(s) for s in sentences if seconds_of_day(s) is not None)
        altitude = getattr(best, "altitude", None) if best is not None else None
        hdop = _float_or_none(getattr(fix_data, "horizontal_dil", getattr(fix_data, "hdop", None)))
        if hdop is None and "GSA" in parts:
            hdop = _float_or_none(parts["GSA"].hdop)
        speed_mps, course_deg = None, None
        if rmc is not None and rmc.spd_over_grnd not in (None, ""):
            speed_mps = float(rmc.spd_over_grnd) * KNOT_MPS
            course_deg = _float_or_none(rmc.true_course)
        elif "VTG" in parts:
            vtg = parts["VTG"]
            knots, kmh = (
                _float_or_none(vtg.spd_over_grnd_kts),
                _float_or_none(vtg.spd_over_grnd_kmph),
            )
            speed_mps = (
                knots * KNOT_MPS if knots is not None else (kmh / 3.6 if kmh is not None else None)
            )
            course_deg = _float_or_none(vtg.true_track)
        out.append(
            {
                "utc_s": None if date is None else calendar.timegm((*date, 0, 0, 0)) + t,
                "lat": best.latitude if best is not None else None,
                "lon": best.longitude if best is not None else None,
                "alt_m": None if altitude in (None, "") else float(altitude),
                "satellites": _int_or_none(getattr(fix_data, "num_sats", None)),
                "hdop": hdop,
                "speed_mps": speed_mps,
                "course_deg": course_deg,
            }
        )
    return out


def _int_or_none(value: Any) -> int | None:
    return None if value in (None, "") else int(value)


def _float_or_none(value: Any) -> float | None:
    return None if value in (None, "") else float(value)
