"""Recorded-looking logs with truth from a small kinematic vehicle, for testing the pose EKF.

A vehicle drives a path with turns at a chosen cruise speed (0.1–40 m/s): it accelerates from
rest, drives straights of 8 s between alternating left and right turns of 60–120°, slowing
to 60 % of the cruise speed for each turn (at ``accel_mps2``) with a radius that keeps the
lateral acceleration at or below ``lateral_accel_max_mps2`` (and the yaw rate at or below
``yaw_rate_max_radps``), and brakes to a stop at the end. Its sensors, each seeded:

- **GPS** at ``gps_rate_hz`` with the error model of :mod:`facadebot.sim.gnss` in the open
  (white noise plus a Gauss–Markov bias; the same :class:`~facadebot.sim.gnss.GnssReceiver`),
  reported ``gps_latency_s`` after the instant it describes (a MAVLink log stamps messages when
  they arrive; an NMEA stream carries the fix's own UTC, so it has no latency to show);
- **attitude** (yaw with ``heading_offset_deg`` added — a mis-mounted sensor — and noise) and
  its yaw rate;
- **IMU** accelerations in the body frame (FRD, specific force: −1 g on z at rest) with noise;
- the **autopilot's estimate**: the truth plus a Gauss–Markov error of ``autopilot_error_m``
  (a stand-in for an autopilot's EKF, labelled as such: it is not one);
- the **truth**, as ArduPilot's SITL sends it (SIMSTATE).

:meth:`SimulatedDrive.write_tlog` writes MAVLink 2 telemetry (pymavlink's encoder, the tlog
framing of an 8-byte big-endian µs timestamp before each packet): GPS_RAW_INT, ATTITUDE,
SCALED_IMU, GLOBAL_POSITION_INT, SIMSTATE, HEARTBEAT. :meth:`SimulatedDrive.write_nmea` writes
the receiver's NMEA sentences (:func:`facadebot.sim.gnss.nmea_epoch`).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from facadebot.world.buildings import World
from facadebot.world.local_frame import LocalFrame

from .gnss import GnssEpoch, GnssParams, GnssReceiver, nmea_epoch

FloatArray = npt.NDArray[np.float64]
G_MPS2 = 9.80665
TRUTH_RATE_HZ = 100.0
UTC0_S = 1_780_000_000.0
"""The UTC of the drive's start (June 2026)."""


@dataclass(frozen=True)
class DriveParams:
    speed_mps: float = 15.0
    duration_s: float = 160.0
    accel_mps2: float = 2.0
    lateral_accel_max_mps2: float = 4.0
    yaw_rate_max_radps: float = 0.5
    gps_rate_hz: float = 5.0
    gps_latency_s: float = 0.2
    gps_stream_hz: float | None = None
    """A tlog's GPS_RAW_INT rate, when the autopilot streams it faster than the receiver's
    fixes come: each message repeats the latest fix (its ``time_usec`` the fix's own)."""
    gps_noise_m: float = 1.5
    gps_bias_sigma_m: float = 1.0
    gps_bias_time_s: float = 60.0
    attitude_rate_hz: float = 10.0
    heading_noise_deg: float = 1.0
    heading_offset_deg: float = 0.0
    yaw_rate_noise_radps: float = 0.01
    imu_rate_hz: float = 20.0
    accel_noise_mps2: float = 0.2
    link_jitter_s: float = 0.0
    """A tlog's messages arrive up to this much later than sent (a telemetry radio's queue)."""
    autopilot_rate_hz: float = 10.0
    autopilot_error_m: float = 1.0
    lat0_deg: float = 47.3977
    lon0_deg: float = 8.5456
    seed: int = 1


@dataclass(frozen=True)
class SimulatedDrive:
    """The truth at :data:`TRUTH_RATE_HZ` and the sensor readings, local ENU metres."""

    params: DriveParams
    frame: LocalFrame
    truth: FloatArray
    """Rows: t_s, x_m, y_m, yaw_rad, speed_mps, accel_forward_mps2, yaw_rate_radps."""
    gps: list[tuple[float, GnssEpoch]]
    """(log time, epoch): the log time is the epoch's instant plus the latency."""

    def truth_at(self, t_s: FloatArray) -> FloatArray:
        """(x, y) of the truth at the times ``t_s`` (interpolated), shape (n, 2)."""
        tr = self.truth
        return np.column_stack(
            [np.interp(t_s, tr[:, 0], tr[:, 1]), np.interp(t_s, tr[:, 0], tr[:, 2])]
        )

    def truth_lonlat(self) -> FloatArray:
        """Rows: t_s on the logs' clock (UTC seconds), lon_deg, lat_deg of the truth."""
        lon, lat = self.frame.to_wgs84(self.truth[:, 1], self.truth[:, 2])
        return np.column_stack([self.truth[:, 0] + UTC0_S, lon, lat])

    def write(self, path: Path) -> Path:
        """The log named by ``path``'s suffix: ``.tlog`` or ``.nmea``."""
        if path.suffix == ".tlog":
            return self.write_tlog(path)
        if path.suffix == ".nmea":
            return self.write_nmea(path)
        raise ValueError(f"{path}: a simulated drive is written as .tlog or .nmea")

    # ------------------------------------------------------------------- writers

    def write_tlog(self, path: Path) -> Path:
        """MAVLink 2 telemetry log (see the module docstring)."""
        from pymavlink.dialects.v20 import ardupilotmega as mavlink

        p = self.params
        rng = np.random.default_rng(p.seed + 1000)
        sink = _Sink()
        mav = mavlink.MAVLink(sink, srcSystem=1, srcComponent=1)
        tr = self.truth
        events: list[tuple[float, int, object]] = []
        stream: list[tuple[float, GnssEpoch, float]] = []
        """(log time, epoch, log time of the fix it repeats)"""
        if p.gps_stream_hz is not None:
            times = [t for t, _e in self.gps]
            for t in _ticks(p.gps_stream_hz, p.duration_s):
                k = int(np.searchsorted(times, t, side="right")) - 1
                if k >= 0:
                    stream.append((float(t), self.gps[k][1], times[k]))
        else:
            stream = [(t, e, t) for t, e in self.gps]
        for t_log, e, t_fix in stream:
            fix_type = 3 if e.fix else 1
            events.append(
                (
                    t_log,
                    0,
                    mav.gps_raw_int_encode(
                        int((UTC0_S + t_fix - p.gps_latency_s) * 1e6),
                        fix_type,
                        round(e.lat_deg * 1e7),
                        round(e.lon_deg * 1e7),
                        round(e.alt_m * 1000),
                        round(e.hdop * 100),
                        round(e.vdop * 100),
                        round(e.speed_mps * 100),
                        round(e.course_deg * 100) if e.course_deg is not None else 65535,
                        len(e.used),
                    ),
                )
            )
        offset = math.radians(p.heading_offset_deg)
        for t in _ticks(p.attitude_rate_hz, p.duration_s):
            k = _row(tr, t)
            yaw_enu = tr[k, 3] + offset + math.radians(rng.normal(0.0, p.heading_noise_deg))
            yaw_ned = math.remainder(math.pi / 2 - yaw_enu, 2 * math.pi)
            rate = -(tr[k, 6] + rng.normal(0.0, p.yaw_rate_noise_radps))
            events.append(
                (t, 1, mav.attitude_encode(int(t * 1000), 0.0, 0.0, yaw_ned, 0.0, 0.0, rate))
            )
        for t in _ticks(p.imu_rate_hz, p.duration_s):
            k = _row(tr, t)
            a_fwd = tr[k, 5] + rng.normal(0.0, p.accel_noise_mps2)
            a_left = tr[k, 4] * tr[k, 6] + rng.normal(0.0, p.accel_noise_mps2)
            mg = 1000.0 / G_MPS2
            events.append(
                (
                    t,
                    2,
                    mav.scaled_imu_encode(
                        int(t * 1000),
                        round(a_fwd * mg),
                        round(-a_left * mg),
                        -1000,
                        0,
                        0,
                        round(-tr[k, 6] * 1000),
                        0,
                        0,
                        0,
                    ),
                )
            )
        err = rng.normal(0.0, p.autopilot_error_m, 2)
        a = math.exp(-1.0 / (p.autopilot_rate_hz * 10.0))  # correlation time 10 s
        for t in _ticks(p.autopilot_rate_hz, p.duration_s):
            err = err * a + rng.normal(0.0, p.autopilot_error_m * math.sqrt(1 - a * a), 2)
            x, y = self.truth_at(np.array([t]))[0]
            lon, lat = self.frame.to_wgs84(x + err[0], y + err[1])
            lon_t, lat_t = self.frame.to_wgs84(x, y)
            k = _row(tr, t)
            vx, vy = tr[k, 4] * math.cos(tr[k, 3]), tr[k, 4] * math.sin(tr[k, 3])
            hdg = round(math.degrees(math.atan2(vx, vy)) % 360.0 * 100)
            events.append(
                (
                    t,
                    3,
                    mav.global_position_int_encode(
                        int(t * 1000),
                        round(float(lat) * 1e7),
                        round(float(lon) * 1e7),
                        400_000,
                        0,
                        round(vy * 100),
                        round(vx * 100),
                        0,
                        hdg,
                    ),
                )
            )
            yaw_ned = math.remainder(math.pi / 2 - tr[k, 3], 2 * math.pi)
            events.append(
                (
                    t,
                    4,
                    mav.simstate_encode(
                        0.0,
                        0.0,
                        yaw_ned,
                        tr[k, 5],
                        tr[k, 4] * tr[k, 6],
                        -G_MPS2,
                        0.0,
                        0.0,
                        -tr[k, 6],
                        round(float(lat_t) * 1e7),
                        round(float(lon_t) * 1e7),
                    ),
                )
            )
        for t in _ticks(1.0, p.duration_s):
            events.append((t, 5, mav.heartbeat_encode(10, 3, 0, 0, 4)))  # a rover, ArduPilot
        if p.link_jitter_s > 0:
            delays = rng.uniform(0.0, p.link_jitter_s, len(events))
            events = [(t + d, o, m) for (t, o, m), d in zip(events, delays, strict=True)]
        events.sort(key=lambda ev: (ev[0], ev[1]))
        with path.open("wb") as fh:
            for t, _order, msg in events:
                packed = msg.pack(mav)  # type: ignore[attr-defined]
                fh.write(struct.pack(">Q", round((UTC0_S + t) * 1e6)) + packed)
        return path

    def write_nmea(self, path: Path) -> Path:
        """The receiver's NMEA sentences, one epoch per fix, stamped with the fix's own UTC."""
        with path.open("wb") as fh:
            for _t, e in self.gps:
                fh.write(nmea_epoch(e))
        return path


class _Sink:
    """pymavlink's encoder wants a file to write to; the packets are taken from ``pack``."""

    def write(self, _data: bytes) -> None:
        return None


def _ticks(rate_hz: float, duration_s: float) -> FloatArray:
    return np.arange(0.0, duration_s, 1.0 / rate_hz)


def _row(truth: FloatArray, t: float) -> int:
    return min(round(t * TRUTH_RATE_HZ), len(truth) - 1)


def simulate_drive(params: DriveParams | None = None) -> SimulatedDrive:
    """Drive the vehicle (see the module docstring) and take its GPS fixes."""
    p = params or DriveParams()
    dt = 1.0 / TRUTH_RATE_HZ
    n = int(p.duration_s * TRUTH_RATE_HZ) + 1
    v_top = p.speed_mps
    v_turn = 0.6 * v_top  # it slows for the turns, and speeds up again after them
    # Turn schedule: straight for 8 s, then a turn of 60–120°, alternating sides.
    angles = [math.radians(a) for a in (90, -60, 120, -90, 75, -110, 90, -80)] * 4
    stop_at = p.duration_s - v_top / p.accel_mps2 - 2.0
    rows = np.zeros((n, 7))
    x = y = v = 0.0
    yaw = math.radians(30.0)
    seg, seg_t, turned = 0, 0.0, 0.0
    cruising = False
    for k in range(n):
        t = k * dt
        turning = seg % 2 == 1
        target = 0.0 if t >= stop_at else (v_turn if turning else v_top)
        a = max(-p.accel_mps2, min(p.accel_mps2, (target - v) / dt))
        cruising = cruising or v >= 0.5 * v_top
        w = 0.0
        if cruising and t < stop_at:  # turns only once under way
            ang = angles[(seg // 2) % len(angles)]
            if turning:
                w = math.copysign(
                    min(p.yaw_rate_max_radps, p.lateral_accel_max_mps2 / max(v, 1e-3)), ang
                )
                turned += abs(w) * dt
                if turned >= abs(ang):
                    seg, turned = seg + 1, 0.0
            else:
                seg_t += dt
                if seg_t >= 8.0:
                    seg, seg_t = seg + 1, 0.0
        rows[k] = (t, x, y, yaw, v, a, w)
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw = math.remainder(yaw + w * dt, 2 * math.pi)
        v = max(0.0, v + a * dt)
    frame = LocalFrame(p.lat0_deg, p.lon0_deg)
    world = World(Path("open field"), "simulated", frame, (), (), (), None, ())
    receiver = GnssReceiver(
        world,
        GnssParams(
            noise_m=p.gps_noise_m,
            bias_sigma_m=p.gps_bias_sigma_m,
            bias_time_s=p.gps_bias_time_s,
            multipath_range_m=0.0,
        ),
        np.random.default_rng(p.seed),
    )
    gps = []
    for t in _ticks(p.gps_rate_hz, p.duration_s - p.gps_latency_s):
        k = _row(rows, t)
        _t, px, py, yw, sp, _a, _w = rows[k]
        e = receiver.epoch(t, UTC0_S + t, px, py, sp * math.cos(yw), sp * math.sin(yw))
        gps.append((t + p.gps_latency_s, e))
    return SimulatedDrive(p, frame, rows, gps)
