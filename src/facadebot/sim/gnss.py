"""The GPS receiver: fixes from the truth, with the errors a receiver next to buildings has,
written as the NMEA 0183 sentences a u-blox receiver sends.

The error model, per epoch (``[sim]`` keys in brackets):

- **Sky view**: a fixed constellation of GPS and Galileo satellites (seeded azimuths and
  elevations above the mask; they do not move over a run). A satellite is blocked when a building stands between the antenna and it: the
  horizontal ray toward its azimuth crosses a footprint at distance d whose height exceeds
  d·tan(elevation). Fewer than four in view: no fix.
- **DOP** from the geometry of the satellites in view, (GᵀG)⁻¹ with G's rows the line-of-sight
  unit vectors (east, north, up) and a clock column; HDOP, VDOP and PDOP go into the sentences.
- **Noise**: white, per axis σ = ``gps_noise_m`` × HDOP / (the open-sky HDOP of the same
  constellation), so the receiver is as good as configured in the open and worse in a street
  canyon; the vertical error likewise with VDOP.
- **Bias**: a first-order Gauss–Markov process per axis (a random walk pulled back to zero),
  stationary σ ``gps_bias_sigma_m``, correlation time ``gps_bias_time_s``.
- **Multipath** within ``gps_multipath_range_m`` of a building: reflected signals pull the fix
  away from the wall, by up to ``gps_multipath_max_m`` at the wall, falling linearly to 0 at
  the range; the noise grows by the same factor.
- **Dropouts**: at random (``gps_dropout_per_min``, each ``gps_dropout_s`` long) or injected
  (the ``gps_dropout`` fault): the receiver goes on talking but reports no fix.
- **Pull** (the ``gps_pull`` fault): a reflection off something across the street pulls the fix
  *toward* the nearest building: it jumps by the distance that puts it :data:`PULL_TO_M` from
  the wall it was pulled toward where the pull began, with the σ the receiver reported before
  (it does not know: the dangerous kind). The pull keeps that length (less where the truck
  comes closer: the fix stays outside, ``PULL_TO_M`` from the wall), pointing at whichever
  wall is nearest, until the fault clears. What makes a geofence breach with the truck clear
  of the wall, and one it can drive out of (backing away, the fix leaves the wall too).

Speed and course over ground come from the true velocity with 5 cm/s noise; course is left
empty below 0.2 m/s (as receivers do). :func:`nmea_epoch` writes one epoch: RMC, VTG, GGA, GSA,
GSV (every satellite, the blocked ones without a signal level) and GST, as a GPS + Galileo
receiver sends them (talker ``GN`` for the combined solution), checksums per NMEA 0183.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import shapely
from shapely.geometry import LineString, Point
from shapely.ops import nearest_points

from facadebot.drivers.nmea import checksum
from facadebot.world import LocalFrame, World

FloatArray = npt.NDArray[np.float64]

ELEVATION_MASK_DEG = 5.0
ANTENNA_HEIGHT_M = 0.3
GEOID_SEPARATION_M = 47.0
KNOT_MPS = 1852.0 / 3600.0
PULL_TO_M = 0.2
"""Where the ``gps_pull`` fault puts the fix: this far from the wall it pulls toward."""


@dataclass(frozen=True)
class Satellite:
    talker: str
    """``GP`` (GPS) or ``GA`` (Galileo)."""
    prn: int
    azimuth_deg: float
    """Compass azimuth: 0 north, clockwise."""
    elevation_deg: float


SYSTEMS = (("GP", 32, 1), ("GA", 36, 3))
"""(talker, highest PRN, NMEA 4.1 system id) of the constellations the receiver tracks."""


def constellation(rng: np.random.Generator, per_system: int = 10) -> tuple[Satellite, ...]:
    """GPS and Galileo satellites in view (seeded): ``per_system`` each, spread in azimuth,
    above the elevation mask — what a multi-GNSS receiver tracks under open sky."""
    sats: list[Satellite] = []
    for talker, highest, _ in SYSTEMS:
        prns = rng.choice(np.arange(1, highest + 1), size=per_system, replace=False)
        az = (np.arange(per_system) * 360.0 / per_system + rng.uniform(0, 36, per_system)) % 360.0
        el = np.degrees(np.arcsin(rng.uniform(math.sin(math.radians(8.0)), 0.98, per_system)))
        sats.extend(
            Satellite(talker, int(p), round(float(a), 1), round(float(e), 1))
            for p, a, e in sorted(zip(prns, az, el, strict=True))
        )
    return tuple(sats)


def dops(sats: list[Satellite]) -> tuple[float, float, float] | None:
    """(PDOP, HDOP, VDOP) of the satellites' geometry; ``None`` with fewer than four."""
    if len(sats) < 4:
        return None
    az = np.radians([s.azimuth_deg for s in sats])
    el = np.radians([s.elevation_deg for s in sats])
    g = np.column_stack(
        [np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el), np.ones(len(sats))]
    )
    try:
        q = np.linalg.inv(g.T @ g)
    except np.linalg.LinAlgError:
        return None
    h = math.sqrt(max(0.0, q[0, 0] + q[1, 1]))
    v = math.sqrt(max(0.0, q[2, 2]))
    return math.sqrt(h * h + v * v), h, v


@dataclass(frozen=True)
class GnssParams:
    noise_m: float = 1.5
    bias_sigma_m: float = 1.0
    bias_time_s: float = 60.0
    multipath_range_m: float = 10.0
    multipath_max_m: float = 3.0
    dropout_per_min: float = 0.0
    dropout_s: float = 3.0
    altitude_m: float = 400.0


@dataclass(frozen=True)
class GnssEpoch:
    """What the receiver reports for one epoch."""

    utc_s: float
    fix: bool
    lat_deg: float
    lon_deg: float
    alt_m: float
    east_error_m: float
    north_error_m: float
    speed_mps: float
    course_deg: float | None
    in_view: tuple[Satellite, ...]
    used: tuple[Satellite, ...]
    pdop: float
    hdop: float
    vdop: float
    sigma_m: float
    """1-σ horizontal error per axis the receiver estimates (GST)."""


@dataclass
class GnssReceiver:
    """The error model of the module docstring over one world; :meth:`epoch` per fix."""

    world: World
    params: GnssParams
    rng: np.random.Generator
    sats: tuple[Satellite, ...] = ()
    bias: FloatArray = field(default_factory=lambda: np.zeros(2))
    dropout_until_s: float = -math.inf
    forced_dropout: bool = False
    """Set by the ``gps_dropout`` fault."""
    forced_pull: bool = False
    """Set by the ``gps_pull`` fault."""
    pull_m: float | None = None
    """The ``gps_pull`` fault's length, fixed where it began; None: no pull."""
    _last_t_s: float | None = None

    def __post_init__(self) -> None:
        if not self.sats:
            self.sats = constellation(self.rng)
        self._footprints = [b.footprint for b in self.world.buildings]
        self._heights = np.array([b.height_m for b in self.world.buildings])
        self._tree = shapely.STRtree(self._footprints)
        self._blocks = shapely.unary_union(self._footprints)
        self._tallest = float(self._heights.max()) if len(self._heights) else 0.0
        open_dops = dops(list(self.sats))
        self.open_hdop = open_dops[1] if open_dops else 1.0
        self.bias = self.rng.normal(0.0, self.params.bias_sigma_m, 2)

    @property
    def frame(self) -> LocalFrame:
        return self.world.frame

    def visible(self, x: float, y: float) -> list[Satellite]:
        """The satellites no building hides from an antenna at (x, y)."""
        out = []
        for sat in self.sats:
            tan_el = math.tan(math.radians(sat.elevation_deg))
            reach = (self._tallest - ANTENNA_HEIGHT_M) / tan_el
            if reach <= 0:
                out.append(sat)
                continue
            az = math.radians(sat.azimuth_deg)
            ray = LineString([(x, y), (x + reach * math.sin(az), y + reach * math.cos(az))])
            blocked = False
            for i in self._tree.query(ray, predicate="intersects"):
                d = Point(x, y).distance(self._footprints[int(i)].intersection(ray))
                if self._heights[int(i)] - ANTENNA_HEIGHT_M > d * tan_el:
                    blocked = True
                    break
            if not blocked:
                out.append(sat)
        return out

    def _pulled(self, here: Point) -> FloatArray:
        """This epoch's ``gps_pull`` offset (east, north), in metres (module docstring)."""
        if not self.forced_pull or self._blocks.is_empty:
            self.pull_m = None
            return np.zeros(2)
        wall_pt = nearest_points(self._blocks, here)[0]
        toward = np.array([wall_pt.x - here.x, wall_pt.y - here.y])
        gap = float(np.hypot(*toward))
        if self.pull_m is None:
            self.pull_m = max(0.0, gap - PULL_TO_M)
        length = min(self.pull_m, max(0.0, gap - PULL_TO_M))
        return toward / gap * length if gap > 1e-6 else np.zeros(2)

    def epoch(
        self, t_s: float, utc_s: float, x: float, y: float, vx: float, vy: float
    ) -> GnssEpoch:
        """One fix for an antenna at (x, y) moving at (vx, vy) m/s, at sim time ``t_s``."""
        p = self.params
        dt = 0.0 if self._last_t_s is None else max(0.0, t_s - self._last_t_s)
        self._last_t_s = t_s
        if dt > 0 and p.bias_time_s > 0:
            a = math.exp(-dt / p.bias_time_s)
            self.bias = self.bias * a + self.rng.normal(
                0.0, p.bias_sigma_m * math.sqrt(1 - a * a), 2
            )
        if (
            p.dropout_per_min > 0
            and t_s >= self.dropout_until_s
            and self.rng.random() < 1.0 - math.exp(-p.dropout_per_min / 60.0 * dt)
        ):
            self.dropout_until_s = t_s + p.dropout_s
        used = self.visible(x, y)
        geometry = dops(used)
        dropped = self.forced_dropout or t_s < self.dropout_until_s or geometry is None
        pdop, hdop, vdop = geometry if geometry is not None else (99.99, 99.99, 99.99)
        # Multipath: pulled away from the nearest building, more the closer it is.
        here = Point(x, y)
        gap = float(self._blocks.distance(here)) if not self._blocks.is_empty else math.inf
        push = np.zeros(2)
        near = 0.0
        if gap < p.multipath_range_m and p.multipath_range_m > 0:
            near = 1.0 - gap / p.multipath_range_m
            wall_pt = nearest_points(self._blocks, here)[0]
            away = np.array([x - wall_pt.x, y - wall_pt.y])
            norm = float(np.hypot(*away))
            if norm > 1e-6:
                push = away / norm * p.multipath_max_m * near
        sigma = p.noise_m * (hdop / self.open_hdop if geometry is not None else 1.0) * (1.0 + near)
        error = self.bias + push + self._pulled(here) + self.rng.normal(0.0, sigma, 2)
        lon, lat = self.frame.to_wgs84(x + error[0], y + error[1])
        alt = p.altitude_m + float(self.rng.normal(0.0, sigma * vdop / max(hdop, 1e-3)))
        v = np.array([vx, vy]) + self.rng.normal(0.0, 0.05, 2)
        speed = float(np.hypot(*v))
        course = math.degrees(math.atan2(v[0], v[1])) % 360.0 if speed >= 0.2 else None
        return GnssEpoch(
            utc_s,
            not dropped,
            float(lat),
            float(lon),
            alt,
            float(error[0]),
            float(error[1]),
            speed,
            course,
            self.sats,
            tuple(used) if not dropped else (),
            pdop,
            hdop,
            vdop,
            sigma,
        )


def _sentence(body: str) -> bytes:
    data = body.encode("ascii")
    return b"$" + data + b"*" + f"{checksum(data):02X}".encode() + b"\r\n"


def _latlon(lat: float, lon: float) -> str:
    def part(value: float, digits: int, pos: str, neg: str) -> str:
        a = abs(value)
        deg = int(a)
        minutes = (a - deg) * 60.0
        if round(minutes, 7) >= 60.0:  # 59.99999999 rounds up into the next degree
            deg, minutes = deg + 1, 0.0
        return f"{deg:0{digits}d}{minutes:010.7f},{pos if value >= 0 else neg}"

    return f"{part(lat, 2, 'N', 'S')},{part(lon, 3, 'E', 'W')}"


def nmea_epoch(e: GnssEpoch) -> bytes:
    """One epoch as a multi-GNSS u-blox receiver (NMEA 4.1) sends it: GNRMC, GNVTG, GNGGA,
    one GNGSA per system (its system id last), GPGSV… and GAGSV…, GNGST."""
    tm = time.gmtime(e.utc_s)
    cs = round((e.utc_s % 1.0) * 100) % 100
    hms = f"{tm.tm_hour:02d}{tm.tm_min:02d}{tm.tm_sec:02d}.{cs:02d}"
    date = f"{tm.tm_mday:02d}{tm.tm_mon:02d}{tm.tm_year % 100:02d}"
    knots = e.speed_mps / KNOT_MPS
    course = f"{e.course_deg:.2f}" if e.course_deg is not None else ""
    out = []
    if e.fix:
        pos = _latlon(e.lat_deg, e.lon_deg)
        out.append(_sentence(f"GNRMC,{hms},A,{pos},{knots:.3f},{course},{date},,,A,V"))
        out.append(_sentence(f"GNVTG,{course},T,,M,{knots:.3f},N,{e.speed_mps * 3.6:.3f},K,A"))
        out.append(
            _sentence(
                f"GNGGA,{hms},{pos},1,{len(e.used):02d},{e.hdop:.2f},{e.alt_m:.1f},M,"
                f"{GEOID_SEPARATION_M:.1f},M,,"
            )
        )
        for talker, _, system in SYSTEMS:
            prns = [f"{s.prn:02d}" for s in e.used if s.talker == talker][:12]
            prns += [""] * (12 - len(prns))
            dop = f"{e.pdop:.2f},{e.hdop:.2f},{e.vdop:.2f}"
            out.append(_sentence(f"GNGSA,A,3,{','.join(prns)},{dop},{system}"))
    else:
        out.append(_sentence(f"GNRMC,{hms},V,,,,,,,{date},,,N,V"))
        out.append(_sentence("GNVTG,,T,,M,,N,,K,N"))
        out.append(_sentence(f"GNGGA,{hms},,,,,0,00,99.99,,M,,M,,"))
        for _, _, system in SYSTEMS:
            out.append(_sentence(f"GNGSA,A,1,,,,,,,,,,,,,99.99,99.99,99.99,{system}"))
    used = {(s.talker, s.prn) for s in e.used}
    for talker, _, _ in SYSTEMS:
        sats = [s for s in e.in_view if s.talker == talker]
        groups = [sats[i : i + 4] for i in range(0, len(sats), 4)]
        for k, group in enumerate(groups, start=1):
            fields = []
            for s in group:
                snr = 44 - round(20 * (1 - s.elevation_deg / 90))
                cn0 = f"{snr:02d}" if (s.talker, s.prn) in used else ""
                fields.append(
                    f"{s.prn:02d},{round(s.elevation_deg):02d},{round(s.azimuth_deg):03d},{cn0}"
                )
            out.append(
                _sentence(f"{talker}GSV,{len(groups)},{k},{len(sats):02d},{','.join(fields)}")
            )
    if e.fix:
        sig = e.sigma_m
        out.append(
            _sentence(
                f"GNGST,{hms},{sig * 1.4:.1f},{sig * 1.1:.1f},{sig * 0.9:.1f},0.0,"
                f"{sig:.1f},{sig:.1f},{sig * e.vdop / max(e.hdop, 1e-3):.1f}"
            )
        )
    return b"".join(out)
