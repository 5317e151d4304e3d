"""Readers for recorded robot logs; each yields the typed messages the live drivers produce.

| format | files | library | messages used |
| --- | --- | --- | --- |
| ROS 1 / ROS 2 bag | ``.bag``, a ROS 2 bag folder, ``.db3``, ``.mcap`` | rosbags | ``sensor_msgs/NavSatFix``, ``sensor_msgs/Imu``, ``nav_msgs/Odometry`` |
| ArduPilot DataFlash | ``.bin`` | pymavlink | GPS, ATT, IMU (gyro, accelerations), EKF1/NKF1/XKF1 (reference), SIM (truth) |
| MAVLink telemetry | ``.tlog`` | pymavlink | GPS_RAW_INT, ATTITUDE, SCALED_IMU/RAW_IMU/HIGHRES_IMU (accelerations), GLOBAL_POSITION_INT (reference), SIMSTATE (truth) |
| PX4 ULog | ``.ulg`` | pyulog | vehicle_gps_position / sensor_gps, vehicle_attitude, sensor_combined, vehicle_local_position (reference) |
| NMEA 0183 / u-blox UBX | ``.nmea``, ``.log``, ``.txt``, ``.ubx`` | our codec | GGA/GNS/RMC/GLL + VTG + GST + ZDA; UBX-NAV-PVT |

Conventions are converted here, at the edge: NED yaw (compass) to ENU yaw
(ψ = π/2 − yaw_ned), FRD gyro z to an ENU yaw rate (−gz), FRD accelerations to FLU
(x, −y, −z), and an IMU mounted rotated in the
vehicle (``imu_mount_ypr_deg``: yaw, pitch, roll of the IMU frame in the body frame, as ROS's
static_transform_publisher) back to the body: R_world_body = R_world_imu · R_body_imuᵀ.
Timestamps are the log's own clock in nanoseconds.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from facadebot.drivers.gps_decoder import ReceiverDecoder
from facadebot.errors import InputError
from facadebot.messages import (
    Acceleration,
    Attitude,
    FixQuality,
    GpsFix,
    ReferencePose,
    SensorMessage,
    WheelSpeed,
    YawRate,
)

log = logging.getLogger(__name__)
ROS_SUFFIXES = {".bag", ".db3", ".mcap"}


@dataclass
class LogData:
    path: Path
    format: str
    messages: list[SensorMessage]
    counts: Counter[str] = field(default_factory=Counter)
    reference_name: str | None = None
    """What the log's ReferencePose messages are (e.g. ``ArduPilot EKF1``)."""
    repeated_fixes: int = 0
    """GPS messages that repeated the previous fix (same fix time) and were left out."""

    def of_type(self, kind: type) -> list[Any]:
        return [m for m in self.messages if isinstance(m, kind)]


def read_log(path: str | Path, *, imu_mount_ypr_deg: Sequence[float] = (0.0, 0.0, 0.0)) -> LogData:
    """Read any supported log (see the module table); messages come sorted by time."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    try:
        head = path.read_bytes()[:16] if path.is_file() else b""
    except OSError as err:
        raise InputError(f"{path}: cannot read: {err.strerror or err}") from err
    suffix = path.suffix.lower()
    try:
        if path.is_dir() or suffix in ROS_SUFFIXES or head.startswith(b"#ROSBAG"):
            data = _read_ros(path, imu_mount_ypr_deg)
        elif head.startswith(b"ULog"):
            data = _read_ulog(path)
        elif suffix == ".tlog":
            data = _read_mavlink(path, tlog=True)
        elif head[:2] == b"\xa3\x95" or suffix == ".bin":
            data = _read_mavlink(path, tlog=False)
        elif b"$" in path.read_bytes()[:4096] or b"\xb5\x62" in path.read_bytes()[:4096]:
            data = _read_nmea(path)
        else:
            raise InputError(
                f"{path}: not a log facadebot can read (ROS bag, DataFlash .bin, .tlog, "
                f".ulg or NMEA text; it starts with {head!r})"
            )
    except InputError:
        raise
    except Exception as err:  # a library's parse error: the file is damaged or not what it says
        raise InputError(
            f"{path}: cannot parse as a {suffix or 'log'} file: {type(err).__name__}: {err}"
        ) from err
    data.messages.sort(key=lambda m: m.t_ns)
    data.counts = Counter(type(m).__name__ for m in data.messages)
    return data


# --------------------------------------------------------------------------- ROS bags


def _read_ros(path: Path, mount_ypr_deg: Sequence[float]) -> LogData:
    from rosbags.highlevel import AnyReader

    out: list[SensorMessage] = []
    imu_t: list[int] = []
    imu_q: list[tuple[float, float, float, float]] = []
    imu_w: list[tuple[float, float, float]] = []
    imu_has_q: list[bool] = []
    imu_has_w: list[bool] = []
    with AnyReader([path]) as reader:
        wanted = [
            c
            for c in reader.connections
            if c.msgtype
            in ("sensor_msgs/msg/NavSatFix", "sensor_msgs/msg/Imu", "nav_msgs/msg/Odometry")
        ]
        for con, _t, raw in reader.messages(connections=wanted):
            msg: Any = reader.deserialize(raw, con.msgtype)
            t_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
            if con.msgtype == "sensor_msgs/msg/NavSatFix":
                out.append(_navsatfix(msg, t_ns))
            elif con.msgtype == "sensor_msgs/msg/Imu":
                q, w = msg.orientation, msg.angular_velocity
                imu_t.append(t_ns)
                imu_q.append((q.x, q.y, q.z, q.w))
                imu_w.append((w.x, w.y, w.z))
                imu_has_q.append(
                    float(msg.orientation_covariance[0]) != -1.0 and any((q.x, q.y, q.z, q.w))
                )
                imu_has_w.append(float(msg.angular_velocity_covariance[0]) != -1.0)
            else:
                out.append(WheelSpeed(t_ns, float(msg.twist.twist.linear.x)))
    if imu_t:
        out.extend(
            _imu_messages(
                np.array(imu_t),
                np.array(imu_q, float),
                np.array(imu_w, float),
                np.array(imu_has_q),
                np.array(imu_has_w),
                mount_ypr_deg,
            )
        )
    return LogData(path, "ros", out)


def _navsatfix(msg: Any, t_ns: int) -> GpsFix:
    status = int(msg.status.status)
    quality = {
        -1: FixQuality.NONE,
        0: FixQuality.AUTONOMOUS,
        1: FixQuality.DGPS,
        2: FixQuality.DGPS,
    }.get(status, FixQuality.NONE)
    cov = np.asarray(msg.position_covariance, dtype=float)
    sig_e = sig_n = None
    if int(msg.position_covariance_type) > 0 and cov[0] > 0 and cov[4] > 0:
        sig_e, sig_n = math.sqrt(cov[0]), math.sqrt(cov[4])  # ENU: east, north
    return GpsFix(
        t_ns,
        float(msg.latitude),
        float(msg.longitude),
        quality,
        alt_m=float(msg.altitude),
        sigma_east_m=sig_e,
        sigma_north_m=sig_n,
    )


def _imu_messages(
    t: np.ndarray,
    quat: np.ndarray,
    omega: np.ndarray,
    has_q: np.ndarray,
    has_w: np.ndarray,
    mount_ypr_deg: Sequence[float],
) -> list[SensorMessage]:
    """Body attitude and yaw rate from IMU samples, undoing the mounting rotation (vectorised)."""
    r_body_imu = Rotation.from_euler("ZYX", np.radians(list(mount_ypr_deg)))
    safe = np.where(has_q[:, None], quat, [0.0, 0.0, 0.0, 1.0])
    r_world_body = Rotation.from_quat(safe) * r_body_imu.inv()
    ypr = r_world_body.as_euler("ZYX")
    omega_body = r_body_imu.apply(omega)
    rate = np.where(has_q, r_world_body.apply(omega_body)[:, 2], omega_body[:, 2])
    out: list[SensorMessage] = []
    for k in range(len(t)):
        if has_q[k]:
            out.append(Attitude(int(t[k]), float(ypr[k, 0]), float(ypr[k, 1]), float(ypr[k, 2])))
        if has_w[k]:
            out.append(YawRate(int(t[k]), float(rate[k])))
    return out


# --------------------------------------------------------------------------- MAVLink / DataFlash

GPS_STATUS = {
    0: FixQuality.NONE,
    1: FixQuality.NONE,
    2: FixQuality.AUTONOMOUS,
    3: FixQuality.AUTONOMOUS,
    4: FixQuality.DGPS,
    5: FixQuality.RTK_FLOAT,
    6: FixQuality.RTK_FIXED,
}


def _read_mavlink(path: Path, *, tlog: bool) -> LogData:
    from pymavlink import mavutil

    out: list[SensorMessage] = []
    reference = None
    convert = _tlog_messages if tlog else _dataflash_messages
    last_gps_usec, repeats = -1, 0
    types = list(TLOG_TYPES if tlog else DATAFLASH_TYPES)
    # pymavlink's Python parser prints what it skips to stdout or stderr; those lines are caught
    # here and summed up in one log line or in the error. (Its C indexer writes "bad header"
    # lines to file descriptor 2 itself: the command line routes those, see facadebot.log.)
    chatter = io.StringIO()
    with contextlib.redirect_stdout(chatter), contextlib.redirect_stderr(chatter):
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
        while True:
            msg = conn.recv_match(type=types)
            if msg is None:
                break
            kind = msg.get_type()
            if tlog and kind == "GPS_RAW_INT":
                # An autopilot streams GPS_RAW_INT at its own rate, repeating the last fix
                # (same time_usec) when the receiver is slower: a repeat is an old fix.
                stamp = int(msg.time_usec)
                if stamp and stamp == last_gps_usec:
                    repeats += 1
                    continue
                last_gps_usec = stamp
            converted = convert(msg, kind)
            out.extend(converted)
            if converted and isinstance(converted[-1], ReferencePose) and not converted[-1].truth:
                reference = converted[-1].source
    complaints = [line for line in chatter.getvalue().splitlines() if line.strip()]
    if complaints and not out:
        raise InputError(
            f"{path}: no {', '.join(types)} message in it, and pymavlink reported damaged "
            f"data ({complaints[0]}): not a "
            f"{'MAVLink telemetry' if tlog else 'DataFlash'} log, or a damaged one"
        )
    if complaints:
        log.warning("%s: pymavlink reported damaged data, skipped: %s", path, complaints[0])
    data = LogData(path, "tlog" if tlog else "dataflash", out, reference_name=reference)
    data.repeated_fixes = repeats
    return data


TLOG_TYPES = (
    "GPS_RAW_INT",
    "ATTITUDE",
    "GLOBAL_POSITION_INT",
    "SCALED_IMU",
    "RAW_IMU",
    "HIGHRES_IMU",
    "SIMSTATE",
)
DATAFLASH_TYPES = ("GPS", "ATT", "IMU", "EKF1", "NKF1", "XKF1", "SIM")
MG_MPS2 = 9.80665e-3
"""One milli-g (SCALED_IMU and ArduPilot's RAW_IMU accelerations are in mG)."""


def _frd_accel(t_ns: int, ax: float, ay: float, az: float) -> Acceleration:
    """Body FRD specific force → our body FLU (REP-103)."""
    return Acceleration(t_ns, float(ax), -float(ay), -float(az))


def _tlog_messages(msg: Any, kind: str) -> list[SensorMessage]:
    """Our messages from one MAVLink telemetry message (NED → ENU, MAVLink units → SI)."""
    t_ns = round(float(msg._timestamp) * 1e9)
    if kind == "GPS_RAW_INT":
        return [
            GpsFix(
                t_ns,
                msg.lat * 1e-7,
                msg.lon * 1e-7,
                GPS_STATUS.get(int(msg.fix_type), FixQuality.NONE),
                alt_m=msg.alt * 1e-3,
                # UINT16_MAX (UINT8_MAX for the satellites) means "unknown" in MAVLink.
                hdop=msg.eph / 100.0 if msg.eph != 65535 else None,
                satellites=msg.satellites_visible if msg.satellites_visible != 255 else None,
                speed_mps=msg.vel / 100.0 if msg.vel != 65535 else None,
                course_deg=msg.cog / 100.0 if msg.cog != 65535 else None,
            )
        ]
    if kind == "ATTITUDE":
        return [
            Attitude(t_ns, math.pi / 2 - float(msg.yaw), -float(msg.pitch), float(msg.roll)),
            YawRate(t_ns, -float(msg.yawspeed)),
        ]
    if kind in ("SCALED_IMU", "RAW_IMU"):  # mG (ArduPilot fills RAW_IMU with mG too)
        return [_frd_accel(t_ns, msg.xacc * MG_MPS2, msg.yacc * MG_MPS2, msg.zacc * MG_MPS2)]
    if kind == "HIGHRES_IMU":  # m/s²
        return [_frd_accel(t_ns, msg.xacc, msg.yacc, msg.zacc)]
    if kind == "SIMSTATE":  # a simulator's truth (ArduPilot SITL)
        return [
            ReferencePose(
                t_ns, lat_deg=msg.lat * 1e-7, lon_deg=msg.lng * 1e-7, source="SIMSTATE", truth=True
            )
        ]
    return [
        ReferencePose(
            t_ns,
            lat_deg=msg.lat * 1e-7,
            lon_deg=msg.lon * 1e-7,
            source="autopilot GLOBAL_POSITION_INT",
        )
    ]


def _dataflash_messages(msg: Any, kind: str) -> list[SensorMessage]:
    """Our messages from one ArduPilot DataFlash message (compass degrees → ENU radians)."""
    t_ns = _dataflash_time_ns(msg, kind)
    if t_ns is None:
        return []
    if kind == "GPS":
        return [
            GpsFix(
                t_ns,
                float(msg.Lat),
                float(msg.Lng),
                GPS_STATUS.get(int(msg.Status), FixQuality.NONE),
                alt_m=float(msg.Alt),
                hdop=float(msg.HDop),
                satellites=int(msg.NSats),
                speed_mps=float(msg.Spd),
                course_deg=float(msg.GCrs),
            )
        ]
    if kind == "ATT":
        return [
            Attitude(
                t_ns,
                math.radians(90.0 - float(msg.Yaw)),
                -math.radians(float(msg.Pitch)),
                math.radians(float(msg.Roll)),
            )
        ]
    if kind == "IMU":
        out: list[SensorMessage] = [YawRate(t_ns, -float(msg.GyrZ))]
        if "AccX" in msg.get_fieldnames():
            out.append(_frd_accel(t_ns, msg.AccX, msg.AccY, msg.AccZ))
        return out
    if kind == "SIM":  # a simulator's truth (ArduPilot SITL)
        return [
            ReferencePose(
                t_ns, lat_deg=float(msg.Lat), lon_deg=float(msg.Lng), source="SIM", truth=True
            )
        ]
    return [
        ReferencePose(t_ns, north_m=float(msg.PN), east_m=float(msg.PE), source=f"ArduPilot {kind}")
    ]


def _dataflash_time_ns(msg: Any, kind: str) -> int | None:
    """Boot time of a DataFlash message: TimeUS, else (GPS) T in ms, else TimeMS in ms."""
    fields = msg.get_fieldnames()
    if "TimeUS" in fields:
        return int(msg.TimeUS) * 1000
    if kind == "GPS" and "T" in fields:  # old GPS messages: TimeMS is GPS time of week
        return int(msg.T) * 1_000_000
    if "TimeMS" in fields:
        return int(msg.TimeMS) * 1_000_000
    return None


# --------------------------------------------------------------------------- ULog


def _read_ulog(path: Path) -> LogData:
    from pyulog import ULog

    topics = [
        "vehicle_gps_position",
        "sensor_gps",
        "vehicle_attitude",
        "sensor_combined",
        "vehicle_local_position",
    ]
    log = ULog(str(path), message_name_filter_list=topics)
    out: list[SensorMessage] = []
    reference = None
    for d in log.data_list:
        if d.multi_id != 0:
            continue
        t = np.asarray(d.data["timestamp"], dtype=np.int64) * 1000
        f = d.data
        if d.name in ("vehicle_gps_position", "sensor_gps"):
            lat = f["latitude_deg"] if "latitude_deg" in f else f["lat"] * 1e-7
            lon = f["longitude_deg"] if "longitude_deg" in f else f["lon"] * 1e-7
            for k in range(len(t)):
                out.append(
                    GpsFix(
                        int(t[k]),
                        float(lat[k]),
                        float(lon[k]),
                        GPS_STATUS.get(int(f["fix_type"][k]), FixQuality.NONE),
                        hdop=float(f["hdop"][k]) if "hdop" in f else None,
                        satellites=int(f["satellites_used"][k]),
                        speed_mps=float(f["vel_m_s"][k]),
                        course_deg=math.degrees(float(f["cog_rad"][k])) % 360.0,
                    )
                )
        elif d.name == "vehicle_attitude":
            w, x, y, z = (np.asarray(f[f"q[{i}]"], float) for i in range(4))
            yaw_ned = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
            pitch_ned = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
            roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            out.extend(
                Attitude(
                    int(t[k]), float(math.pi / 2 - yaw_ned[k]), float(-pitch_ned[k]), float(roll[k])
                )
                for k in range(len(t))
            )
        elif d.name == "sensor_combined":
            gz = np.asarray(f["gyro_rad[2]"], float)
            out.extend(YawRate(int(t[k]), float(-gz[k])) for k in range(len(t)))
        elif d.name == "vehicle_local_position":
            reference = "PX4 vehicle_local_position"
            out.extend(
                ReferencePose(
                    int(t[k]), north_m=float(f["x"][k]), east_m=float(f["y"][k]), source=reference
                )
                for k in range(len(t))
            )
    return LogData(path, "ulog", out, reference_name=reference)


# --------------------------------------------------------------------------- NMEA


def _read_nmea(path: Path) -> LogData:
    raw = path.read_bytes()
    # gpsd test logs start with '#' comment lines; drop them before framing.
    lines = raw.splitlines(keepends=True)
    data = b"".join(line for line in lines if not line.startswith(b"#"))
    decoder = ReceiverDecoder()
    out: list[SensorMessage] = []
    for fix in [*decoder.feed(data, 0), *decoder.flush()]:
        if fix.utc_s is None:
            continue  # no date and time yet: the fix cannot be placed on the log's clock
        out.append(
            GpsFix(
                round(fix.utc_s * 1e9),
                fix.lat_deg,
                fix.lon_deg,
                fix.quality,
                fix.alt_m,
                fix.hdop,
                fix.satellites,
                fix.sigma_east_m,
                fix.sigma_north_m,
                fix.speed_mps,
                fix.course_deg,
                fix.utc_s,
                fix.mode,
            )
        )
    return LogData(path, "nmea", out)
