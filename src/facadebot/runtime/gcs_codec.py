"""MAVLink messages of the ground-station link, built from the vehicle's snapshots (pure).

Every function turns the link's inputs (:mod:`facadebot.runtime.gcs_vehicle` dataclasses, the
link's clock) into pymavlink message objects of the MAVLink 2 ``all`` dialect, converting the
project's conventions at this edge: ENU yaw ψ (0 east, counter-clockwise) becomes NED
ψ_ned = π/2 − ψ and the compass heading 90° − ψ in degrees; ENU velocity (v cos ψ, v sin ψ)
becomes NED (north, east) = (v sin ψ, v cos ψ); FLU pitch becomes NED pitch = −pitch.

The mission: item 0 is home (ArduPilot's convention), then for each waypoint a
MAV_CMD_NAV_WAYPOINT (param1 = hold time) followed, for a guard, by its capture actions —
MAV_CMD_DO_SET_ROI_LOCATION (a point to look at) or MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW
(pan/tilt), then MAV_CMD_IMAGE_START_CAPTURE. The robot carries them out on arrival.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from facadebot import __version__

from .gcs_vehicle import (
    SELECTABLE_MODES,
    GeoPoint,
    MissionSnapshot,
    Mode,
    SensorHealth,
    SensorState,
    VehicleStatus,
)

UINT16_MAX = 0xFFFF
STATUSTEXT_CHUNK = 50

# Sensor → SYS_STATUS bits. MAVLink has no bit for a payload camera or its pan-tilt head:
# ptz and camera health reach the ground station as STATUSTEXT when they change.
SENSOR_BITS: dict[str, int] = {
    "gps": mavlink.MAV_SYS_STATUS_SENSOR_GPS,
    "imu": mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL,
    "compass": mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG,
    "ekf": mavlink.MAV_SYS_STATUS_AHRS,
    "esc": mavlink.MAV_SYS_STATUS_SENSOR_PROPULSION,
    "servo": mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS,
}

TELEMETRY: dict[int, str] = {
    mavlink.MAVLINK_MSG_ID_SYS_STATUS: "SYS_STATUS",
    mavlink.MAVLINK_MSG_ID_GPS_RAW_INT: "GPS_RAW_INT",
    mavlink.MAVLINK_MSG_ID_ATTITUDE: "ATTITUDE",
    mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED: "LOCAL_POSITION_NED",
    mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: "GLOBAL_POSITION_INT",
    mavlink.MAVLINK_MSG_ID_MISSION_CURRENT: "MISSION_CURRENT",
    mavlink.MAVLINK_MSG_ID_VFR_HUD: "VFR_HUD",
}
"""The streamed messages (id → name). ArduPilot Rover streams each at 1 Hz by default
(``SRn_*`` defaults "to 1Hz"), which is :data:`DEFAULT_RATE_HZ`."""
DEFAULT_RATE_HZ = 1.0

DATA_STREAMS: dict[int, tuple[int, ...]] = {
    mavlink.MAV_DATA_STREAM_EXTENDED_STATUS: (
        mavlink.MAVLINK_MSG_ID_SYS_STATUS,
        mavlink.MAVLINK_MSG_ID_GPS_RAW_INT,
        mavlink.MAVLINK_MSG_ID_MISSION_CURRENT,
    ),
    mavlink.MAV_DATA_STREAM_POSITION: (
        mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    ),
    mavlink.MAV_DATA_STREAM_EXTRA1: (mavlink.MAVLINK_MSG_ID_ATTITUDE,),
    mavlink.MAV_DATA_STREAM_EXTRA2: (mavlink.MAVLINK_MSG_ID_VFR_HUD,),
}
"""REQUEST_DATA_STREAM's legacy groups, as ArduPilot maps them to messages;
MAV_DATA_STREAM_ALL (0) is all of them."""

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)

_STANDARD_MODES = {
    Mode.AUTO: mavlink.MAV_STANDARD_MODE_MISSION,
    Mode.RTL: mavlink.MAV_STANDARD_MODE_SAFE_RECOVERY,
}
_ASCII = str.maketrans({"°": " deg", "→": "->", "×": "x", "≤": "<=", "≥": ">=", "–": "-"})


def wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def heading_deg(yaw_rad: float) -> float:
    """Compass heading (0 north, clockwise, [0, 360)) of an ENU yaw."""
    return (90.0 - math.degrees(yaw_rad)) % 360.0


def _e7(deg: float) -> int:
    return round(deg * 1e7)


# --------------------------------------------------------------------------- telemetry


def heartbeat(status: VehicleStatus, autopilot: str) -> Any:
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if status.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if status.mode == Mode.MANUAL:
        base |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if status.mode in (Mode.AUTO, Mode.RTL):
        base |= mavlink.MAV_MODE_FLAG_GUIDED_ENABLED  # ArduPilot: an autopilot mode
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_GROUND_ROVER,
        mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA if autopilot == "ardupilot" else 0,
        base,
        int(status.mode),
        int(status.system_state),
        3,
    )


def sensor_bits(sensors: SensorHealth) -> tuple[int, int, int]:
    """(present, enabled, health) of SYS_STATUS; the geofence is reported healthy (there is
    none, and MAVProxy reads a clear bit as "fence breach")."""
    present = enabled = 0
    health = mavlink.MAV_SYS_STATUS_GEOFENCE
    for name, bits in SENSOR_BITS.items():
        state = getattr(sensors, name)
        if state == SensorState.ABSENT:
            continue
        present |= bits
        if state != SensorState.DISABLED:
            enabled |= bits
        if state != SensorState.UNHEALTHY:
            health |= bits
    return present, enabled, health


def sys_status(status: VehicleStatus, bad_frames: int, good_frames: int) -> Any:
    present, enabled, health = sensor_bits(status.sensors)
    total = bad_frames + good_frames
    drop_cpct = round(10_000 * bad_frames / total) if total else 0
    return mavlink.MAVLink_sys_status_message(
        present,
        enabled,
        health,
        0,
        UINT16_MAX,  # battery voltage: not measured
        -1,
        -1,
        min(drop_cpct, 10_000),
        min(bad_frames, UINT16_MAX),
        0,
        0,
        0,
        0,
    )


def gps_raw_int(status: VehicleStatus, boot_us: int) -> Any:
    gps = status.gps
    if gps is None:
        return mavlink.MAVLink_gps_raw_int_message(
            boot_us, 0, 0, 0, 0, UINT16_MAX, UINT16_MAX, UINT16_MAX, UINT16_MAX, 255
        )

    def u16(value: float | None, scale: float) -> int:
        return UINT16_MAX if value is None else max(0, min(UINT16_MAX - 1, round(value * scale)))

    return mavlink.MAVLink_gps_raw_int_message(
        gps.time_usec or boot_us,
        int(gps.fix_type),
        _e7(gps.lat_deg),
        _e7(gps.lon_deg),
        round(gps.alt_m * 1000),
        u16(gps.hdop, 100),
        UINT16_MAX,
        u16(gps.ground_speed_mps, 100),
        UINT16_MAX if gps.course_deg is None else round(gps.course_deg % 360.0 * 100) % 36000,
        255 if gps.satellites is None else max(0, min(254, gps.satellites)),
    )


def global_position_int(status: VehicleStatus, boot_ms: int, home: GeoPoint | None) -> Any:
    pos = status.position
    if pos is None:
        return None
    north = pos.speed_mps * math.sin(pos.yaw_rad)
    east = pos.speed_mps * math.cos(pos.yaw_rad)
    return mavlink.MAVLink_global_position_int_message(
        boot_ms & 0xFFFFFFFF,
        _e7(pos.lat_deg),
        _e7(pos.lon_deg),
        round(pos.alt_m * 1000),
        round((pos.alt_m - home.alt_m) * 1000) if home is not None else 0,
        round(north * 100),
        round(east * 100),
        0,
        round(heading_deg(pos.yaw_rad) * 100) % 36000,
    )


def local_position_ned(status: VehicleStatus, boot_ms: int) -> Any:
    pos = status.position
    if pos is None:
        return None
    return mavlink.MAVLink_local_position_ned_message(
        boot_ms & 0xFFFFFFFF,
        pos.y_m,
        pos.x_m,
        0.0,
        pos.speed_mps * math.sin(pos.yaw_rad),
        pos.speed_mps * math.cos(pos.yaw_rad),
        0.0,
    )


def attitude(status: VehicleStatus, boot_ms: int) -> Any:
    pos = status.position
    if pos is None:
        return None
    att = status.attitude
    roll = att.roll_rad if att else 0.0
    pitch = -att.pitch_rad if att else 0.0
    return mavlink.MAVLink_attitude_message(
        boot_ms & 0xFFFFFFFF,
        roll,
        pitch,
        wrap_pi(math.pi / 2 - pos.yaw_rad),
        att.roll_rate_radps if att else 0.0,
        -att.pitch_rate_radps if att else 0.0,
        -pos.yaw_rate_radps,
    )


def vfr_hud(status: VehicleStatus) -> Any:
    pos = status.position
    if pos is None:
        return None
    speed = abs(pos.speed_mps)
    return mavlink.MAVLink_vfr_hud_message(
        speed,
        speed,
        round(heading_deg(pos.yaw_rad)) % 360,
        min(100, round(abs(status.throttle) * 100)),
        pos.alt_m,
        0.0,
    )


def mission_current(status: VehicleStatus, seqs: list[int], total_items: int) -> Any:
    """MISSION_CURRENT: ``seqs`` maps waypoint index → its NAV item's seq; ``total_items``
    counts the items including home (MISSION_CURRENT's total excludes it)."""
    n = len(seqs)
    index = status.mission_index
    if n == 0:
        seq, state = 0, mavlink.MISSION_STATE_NO_MISSION
    elif index is None:
        seq, state = 0, mavlink.MISSION_STATE_NOT_STARTED
    elif index >= n:
        seq, state = total_items - 1, mavlink.MISSION_STATE_COMPLETE
    else:
        seq = seqs[max(0, index)]
        if status.paused:
            state = mavlink.MISSION_STATE_PAUSED
        elif status.mode == Mode.AUTO:
            state = mavlink.MISSION_STATE_ACTIVE
        else:
            state = mavlink.MISSION_STATE_PAUSED
    mode = 1 if status.mode == Mode.AUTO else 2
    return mavlink.MAVLink_mission_current_message(seq, max(0, total_items - 1), state, mode)


def home_position(home: GeoPoint) -> Any:
    return mavlink.MAVLink_home_position_message(
        _e7(home.lat_deg),
        _e7(home.lon_deg),
        round(home.alt_m * 1000),
        0.0,
        0.0,
        0.0,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        0,
    )


def _version_word() -> int:
    parts = [int(p) if p.isdigit() else 0 for p in __version__.split(".")[:3]]
    major, minor, patch = [*parts, 0, 0, 0][:3]
    return (major & 0xFF) << 24 | (minor & 0xFF) << 16 | (patch & 0xFF) << 8 | 0xFF


def autopilot_version(system_id: int) -> Any:
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES,
        _version_word(),
        0,
        0,
        0,
        [0] * 8,
        [0] * 8,
        [0] * 8,
        0,
        0,
        system_id,
        [0] * 18,
    )


def available_modes(index: int) -> Any:
    """AVAILABLE_MODES for mode ``index`` (1-based, in :class:`Mode` order)."""
    modes = list(Mode)
    mode = modes[index - 1]
    return mavlink.MAVLink_available_modes_message(
        len(modes),
        index,
        _STANDARD_MODES.get(mode, mavlink.MAV_STANDARD_MODE_NON_STANDARD),
        int(mode),
        0 if mode in SELECTABLE_MODES else mavlink.MAV_MODE_PROPERTY_NOT_USER_SELECTABLE,
        mode.name.encode("ascii"),
    )


def statustext(severity: int, text: str, text_id: int) -> list[Any]:
    """STATUSTEXT chunks of ``text`` (ASCII; a few symbols spelt out, others '?').

    One chunk (id 0) when it fits 50 characters; else chunks of 50 with ``text_id`` and
    chunk_seq 0, 1, …, and an empty last chunk when the text is a multiple of 50 long (a
    receiver such as MAVProxy takes a chunk shorter than 50 as the end).
    """
    data = text.translate(_ASCII).encode("ascii", "replace")
    if len(data) <= STATUSTEXT_CHUNK:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i : i + STATUSTEXT_CHUNK] for i in range(0, len(data), STATUSTEXT_CHUNK)]
    if len(chunks[-1]) == STATUSTEXT_CHUNK:
        chunks.append(b"")
    chunks = chunks[:256]
    return [
        mavlink.MAVLink_statustext_message(severity, chunk, text_id, seq)
        for seq, chunk in enumerate(chunks)
    ]


# MAVFTP (https://mavlink.io/en/services/ftp.html): header seq u16, session, opcode, size,
# req_opcode, burst_complete, padding, offset u32, then data.
FTP_HEADER = struct.Struct("<HBBBBBBI")
FTP_NAK = 129
FTP_ERR_UNKNOWN_COMMAND = 7
FTP_ERR_FILE_NOT_FOUND = 10
_FTP_FILE_OPS = {3, 4, 5, 6, 11, 12}  # list, open RO, read, create, open WO, burst read


def ftp_nak(request: Any) -> Any:
    """The NAK answering a MAVFTP request: seq + 1, same session, FileNotFound for file and
    directory operations (MAVProxy then falls back to PARAM_REQUEST_LIST at once), else
    UnknownCommand."""
    payload = bytes(request.payload)
    seq, session, opcode = 0, 0, 0
    if len(payload) >= FTP_HEADER.size:
        seq, session, opcode, *_ = FTP_HEADER.unpack_from(payload)
    error = FTP_ERR_FILE_NOT_FOUND if opcode in _FTP_FILE_OPS else FTP_ERR_UNKNOWN_COMMAND
    body = FTP_HEADER.pack((seq + 1) & 0xFFFF, session, FTP_NAK, 1, opcode, 0, 0, 0)
    body += bytes([error])
    return mavlink.MAVLink_file_transfer_protocol_message(
        0,
        request.get_srcSystem(),
        request.get_srcComponent(),
        list(body + bytes(251 - len(body))),
    )


# --------------------------------------------------------------------------- mission


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item, before it is addressed and numbered."""

    command: int
    frame: int
    param1: float = 0.0
    param2: float = 0.0
    param3: float = 0.0
    param4: float = 0.0
    x: float = 0.0
    """Latitude (degrees) in a global frame, else param5."""
    y: float = 0.0
    z: float = 0.0

    @property
    def is_global(self) -> bool:
        return bool(self.frame != mavlink.MAV_FRAME_MISSION)


def mission_items(snapshot: MissionSnapshot) -> tuple[list[MissionItem], list[int]]:
    """The items of a route (item 0 home) and the seq of each waypoint's NAV item."""
    home = snapshot.home or GeoPoint(0.0, 0.0, 0.0)
    items = [
        MissionItem(
            mavlink.MAV_CMD_NAV_WAYPOINT,
            mavlink.MAV_FRAME_GLOBAL,
            x=home.lat_deg,
            y=home.lon_deg,
            z=home.alt_m,
        )
    ]
    seqs: list[int] = []
    nan = math.nan
    for wp in snapshot.waypoints:
        seqs.append(len(items))
        items.append(
            MissionItem(
                mavlink.MAV_CMD_NAV_WAYPOINT,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                wp.hold_s,
                0.0,
                0.0,
                nan,
                wp.lat_deg,
                wp.lon_deg,
                wp.alt_m,
            )
        )
        cap = wp.capture
        if cap is None:
            continue
        if cap.roi is not None:
            items.append(
                MissionItem(
                    mavlink.MAV_CMD_DO_SET_ROI_LOCATION,
                    mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                    x=cap.roi.lat_deg,
                    y=cap.roi.lon_deg,
                    z=cap.roi.alt_m,
                )
            )
        else:
            # MAVLink's gimbal yaw is clockwise positive, relative to the vehicle (flags 0).
            items.append(
                MissionItem(
                    mavlink.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                    mavlink.MAV_FRAME_MISSION,
                    cap.tilt_deg,
                    -cap.pan_deg,
                    nan,
                    nan,
                )
            )
        items.append(
            MissionItem(
                mavlink.MAV_CMD_IMAGE_START_CAPTURE,
                mavlink.MAV_FRAME_MISSION,
                0.0,
                cap.interval_s,
                float(cap.images),
                0.0,
            )
        )
    return items, seqs


def mission_item_int(
    item: MissionItem, seq: int, target: tuple[int, int], current: bool, mission_type: int
) -> Any:
    x = _e7(item.x) if item.is_global else round(item.x)
    y = _e7(item.y) if item.is_global else round(item.y)
    return mavlink.MAVLink_mission_item_int_message(
        target[0],
        target[1],
        seq,
        item.frame,
        item.command,
        int(current),
        1,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x,
        y,
        item.z,
        mission_type,
    )


def mission_item_float(
    item: MissionItem, seq: int, target: tuple[int, int], current: bool, mission_type: int
) -> Any:
    return mavlink.MAVLink_mission_item_message(
        target[0],
        target[1],
        seq,
        item.frame,
        item.command,
        int(current),
        1,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        item.x,
        item.y,
        item.z,
        mission_type,
    )
