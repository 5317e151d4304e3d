"""The ground-station link against a pymavlink ground station on loopback UDP.

Each test runs a real :class:`GcsLink` (udpin on 127.0.0.1, an ephemeral port) with a
:class:`tests.gcs_support.RecordingVehicle`, and a :class:`tests.gcs_support.GcsClient`
speaking MAVLink 2. Timeouts use an injected clock where the test is about time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import random
import stat
import subprocess
import sys
import textwrap
from collections.abc import AsyncIterator, Awaitable, Callable
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import all as mavlink

from facadebot.config.schema import GcsSection
from facadebot.errors import InputError
from facadebot.runtime.gcs import (
    CommandKind,
    GcsLink,
    ManualInput,
    Mode,
    SensorState,
    Severity,
    VehicleCommand,
)
from facadebot.runtime.gcs_params import PARAMS
from facadebot.runtime.gcs_signing import make_key_file, passphrase_key, read_key_file

from .gcs_support import HOME, GcsClient, RecordingVehicle, expected_items


class FakeClock:
    def __init__(self) -> None:
        self.ns = 10**12

    def __call__(self) -> int:
        return self.ns

    def advance(self, seconds: float) -> None:
        self.ns += round(seconds * 1e9)


@contextlib.asynccontextmanager
async def serve(
    vehicle: RecordingVehicle, clock: FakeClock | None = None, **gcs: Any
) -> AsyncIterator[GcsLink]:
    config = GcsSection(url="udpin:127.0.0.1:0", **gcs)
    link = GcsLink(config, vehicle, **({"clock": clock} if clock else {}))
    started = asyncio.Event()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(link.run(started))
        async with asyncio.timeout(5.0):
            await started.wait()
        try:
            yield link
        finally:
            task.cancel()


@contextlib.asynccontextmanager
async def client_of(
    link: GcsLink, key: bytes | None = None, *, handshake: bool = True
) -> AsyncIterator[GcsClient]:
    client = GcsClient(key)
    assert link.local_address is not None
    await client.open(link.local_address)
    client.heartbeat()  # a udpin link answers whoever sent a valid message
    if handshake:
        # handshake: an answer proves the link has this client as a peer
        client.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 0))
        await client.recv("PARAM_VALUE")
    try:
        yield client
    finally:
        client.close()


def run(body: Callable[[], Awaitable[None]]) -> None:
    asyncio.run(body())


def statustexts(client: GcsClient) -> list[str]:
    return [m.text for m in client.seen if m.get_type() == "STATUSTEXT"]


# --------------------------------------------------------------------------- telemetry


def test_heartbeat_identifies_a_rover_in_its_mode() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            hb = await gcs.recv("HEARTBEAT")
            assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
            assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
            assert hb.type == mavlink.MAV_TYPE_GROUND_ROVER
            assert hb.autopilot == mavlink.MAV_AUTOPILOT_GENERIC
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            assert not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert hb.custom_mode == 4  # HOLD, as ArduPilot Rover numbers it
            assert hb.system_status == mavlink.MAV_STATE_STANDBY
            for kind in ("SYS_STATUS", "GPS_RAW_INT", "GLOBAL_POSITION_INT", "ATTITUDE"):
                await gcs.recv(kind)
            gps = await gcs.recv("GPS_RAW_INT")
            assert gps.fix_type == 3
            assert gps.satellites_visible == 9
            assert gps.eph == 90
            pos = await gcs.recv("GLOBAL_POSITION_INT")
            assert pos.lat == round(HOME.lat_deg * 1e7)
            assert pos.hdg == 9000
            att = await gcs.recv("ATTITUDE")
            assert att.yaw == pytest.approx(math.pi / 2)
            vehicle.update(armed=True, mode=Mode.AUTO)
            hb = await gcs.recv("HEARTBEAT", lambda m: m.custom_mode == 10)
            assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            assert link.state().gcs_seen

    run(body)


def test_no_heartbeat_while_the_supervisor_is_unhealthy() -> None:
    async def body() -> None:
        clock = FakeClock()
        vehicle = RecordingVehicle()
        vehicle.update(healthy=False)
        async with serve(vehicle, clock) as link, client_of(link) as gcs:
            for _ in range(3):  # three heartbeat periods: telemetry flows, no heartbeat
                clock.advance(1.0)
                await gcs.recv("SYS_STATUS")
            assert not [m for m in gcs.seen if m.get_type() == "HEARTBEAT"]
            vehicle.update(healthy=True)
            clock.advance(1.0)
            await gcs.recv("HEARTBEAT")

    run(body)


def test_sys_status_bits_follow_sensor_health() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        sensors = vehicle.status_value.sensors
        vehicle.update(
            sensors=type(sensors)(
                gps=SensorState.UNHEALTHY,
                imu=SensorState.HEALTHY,
                compass=SensorState.DISABLED,
                ekf=SensorState.HEALTHY,
                esc=SensorState.ABSENT,
                servo=SensorState.HEALTHY,
            )
        )
        async with serve(vehicle) as link, client_of(link) as gcs:
            s = await gcs.recv("SYS_STATUS")
            gps, mag = mavlink.MAV_SYS_STATUS_SENSOR_GPS, mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
            gyro, esc = (
                mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO,
                mavlink.MAV_SYS_STATUS_SENSOR_PROPULSION,
            )
            present, enabled = s.onboard_control_sensors_present, s.onboard_control_sensors_enabled
            health = s.onboard_control_sensors_health
            assert present & gps
            assert enabled & gps
            assert not health & gps
            assert present & mag
            assert not enabled & mag
            assert health & mag
            assert present & gyro
            assert enabled & gyro
            assert health & gyro
            assert not present & esc
            assert health & mavlink.MAV_SYS_STATUS_GEOFENCE  # else MAVProxy: "fence breach"

    run(body)


def test_requests_for_home_version_messages_intervals_and_ftp() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            ack = await gcs.command(mavlink.MAV_CMD_GET_HOME_POSITION, component=0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            home = await gcs.recv("HOME_POSITION")
            assert (home.latitude, home.altitude) == (round(HOME.lat_deg * 1e7), 12_000)
            ack = await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 148)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            version = await gcs.recv("AUTOPILOT_VERSION")
            assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            await gcs.command(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
            await gcs.recv("AUTOPILOT_VERSION")
            ack = await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 435, 0)
            modes = [await gcs.recv("AVAILABLE_MODES") for _ in Mode]
            assert [m.mode_name for m in modes] == [m.name for m in Mode]
            ack = await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 77)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            # VFR_HUD at 10 Hz, then off; faster than max_rate_hz is refused
            ack = await gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 74, 100_000)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            await gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 74)
            interval = await gcs.recv("MESSAGE_INTERVAL", lambda m: m.message_id == 74)
            assert interval.interval_us == 100_000
            ack = await gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 74, 1000)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            await gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 74, -1)
            await gcs.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, 74)
            interval = await gcs.recv("MESSAGE_INTERVAL", lambda m: m.message_id == 74)
            assert interval.interval_us == -1
            # MAVFTP open of the parameter file → NAK FileNotFound, seq + 1, same session
            request = bytes([7, 0, 3, 4, 0, 0, 0, 0]) + bytes(4) + b"@PARAM/param.pck"
            gcs.send(
                mavlink.MAVLink_file_transfer_protocol_message(
                    0, 1, 1, list(request + bytes(251 - len(request)))
                )
            )
            nak = await gcs.recv("FILE_TRANSFER_PROTOCOL")
            payload = bytes(nak.payload)
            assert payload[0:2] == bytes([8, 0])
            assert payload[2] == 3
            assert (payload[3], payload[5], payload[12]) == (129, 4, 10)
            assert (nak.target_system, nak.target_component) == (255, 190)

    run(body)


# --------------------------------------------------------------------------- mission


async def download(gcs: GcsClient, use_int: bool = True) -> list[Any]:
    gcs.send(mavlink.MAVLink_mission_request_list_message(1, 1, 0))
    count = (await gcs.recv("MISSION_COUNT")).count
    items = []
    for seq in range(count):
        if use_int:
            gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, seq, 0))
            items.append(await gcs.recv("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s))
        else:
            gcs.send(mavlink.MAVLink_mission_request_message(1, 1, seq, 0))
            items.append(await gcs.recv("MISSION_ITEM", lambda m, s=seq: m.seq == s))
    return items


def test_mission_download_is_the_route_and_follows_its_generation() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            items = await download(gcs)
            assert [(i.command, i.x, i.y) for i in items] == expected_items(vehicle)
            assert items[0].frame == mavlink.MAV_FRAME_GLOBAL  # item 0: home
            guard = vehicle.mission_value.waypoints[1]
            nav = items[2]
            assert nav.param1 == guard.hold_s
            assert nav.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
            gimbal = items[3]
            assert (gimbal.param1, gimbal.param2) == (15.0, -90.0)  # tilt up, pan left
            camera = items[4]
            assert (camera.param2, camera.param3) == (1.0, 3.0)
            floats = await download(gcs, use_int=False)
            # float32 degrees: within ~1 m (why ground stations use the _INT forms)
            assert floats[2].x == pytest.approx(guard.lat_deg, abs=1e-5)
            # the online planner adds a guard: the link says so and serves the new route
            vehicle.add_guard()
            await gcs.recv("STATUSTEXT", lambda m: m.text.startswith("Mission changed"))
            current = await gcs.recv("MISSION_CURRENT")
            assert current.total == len(expected_items(vehicle)) - 1
            items = await download(gcs)
            assert [(i.command, i.x, i.y) for i in items] == expected_items(vehicle)
            # progress: MISSION_CURRENT follows the waypoint, MISSION_ITEM_REACHED on arrival
            vehicle.update(mission_index=1, mode=Mode.AUTO, armed=True)
            current = await gcs.recv("MISSION_CURRENT", lambda m: m.seq == 2)
            assert current.mission_state == mavlink.MISSION_STATE_ACTIVE
            link.item_reached(1)
            reached = await gcs.recv("MISSION_ITEM_REACHED")
            assert reached.seq == 2
            # out of range → MISSION_ACK invalid sequence; uploads are refused
            gcs.send(mavlink.MAVLink_mission_request_int_message(1, 1, 99, 0))
            ack = await gcs.recv("MISSION_ACK")
            assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
            gcs.send(mavlink.MAVLink_mission_count_message(1, 1, 3, 0))
            ack = await gcs.recv("MISSION_ACK")
            assert ack.type == mavlink.MAV_MISSION_DENIED
            assert (ack.target_system, ack.target_component) == (255, 190)

    run(body)


# --------------------------------------------------------------------------- commands


def test_arm_auto_hold_reach_the_vehicle_with_the_right_acks() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        set_mode = mavlink.MAV_CMD_DO_SET_MODE
        async with serve(vehicle) as link, client_of(link) as gcs:
            ack = await gcs.command(set_mode, 1, 10)
            assert ack.result == mavlink.MAV_RESULT_DENIED
            await gcs.recv("STATUSTEXT", lambda m: m.text == "AUTO: arm first")
            assert (await gcs.command(arm, 1, 0)).result == mavlink.MAV_RESULT_ACCEPTED
            hb = await gcs.recv("HEARTBEAT", lambda m: m.base_mode & 128)
            assert hb.custom_mode == 4
            assert (await gcs.command(set_mode, 1, 10)).result == mavlink.MAV_RESULT_ACCEPTED
            await gcs.recv("HEARTBEAT", lambda m: m.custom_mode == 10)
            ack = await gcs.command(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            assert vehicle.status_value.paused
            # the SET_MODE message (QGroundControl's fallback), acknowledged as command 11
            gcs.send(mavlink.MAVLink_set_mode_message(1, 1, 4))
            ack = await gcs.recv("COMMAND_ACK", lambda m: m.command == 11)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            await gcs.recv("HEARTBEAT", lambda m: m.custom_mode == 4)
            ack = await gcs.command(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1)
            assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            assert (await gcs.command(set_mode, 1, 1)).result == mavlink.MAV_RESULT_UNSUPPORTED
            assert (await gcs.command(set_mode, 1, 16)).result == mavlink.MAV_RESULT_DENIED
            assert (await gcs.command(31337)).result == mavlink.MAV_RESULT_UNSUPPORTED
            ack = await gcs.command(mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            ack = await gcs.command(arm, 0, 21196, component=0)  # MAVProxy's "disarm force"
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
        src = (255, 190)
        commands = [c for c in vehicle.calls if isinstance(c, VehicleCommand)]
        assert commands == [
            VehicleCommand(CommandKind.SET_MODE, Mode.AUTO, source=src),
            VehicleCommand(CommandKind.ARM, source=src),
            VehicleCommand(CommandKind.SET_MODE, Mode.AUTO, source=src),
            VehicleCommand(CommandKind.PAUSE, source=src),
            VehicleCommand(CommandKind.SET_MODE, Mode.HOLD, source=src),
            VehicleCommand(CommandKind.CONTINUE, source=src),
            VehicleCommand(CommandKind.SET_MODE, Mode.RTL, source=src),
            VehicleCommand(CommandKind.DISARM, force=True, source=src),
        ]

    run(body)


def test_manual_control_times_out_to_neutral() -> None:
    async def body() -> None:
        clock = FakeClock()
        vehicle = RecordingVehicle()
        async with serve(vehicle, clock) as link, client_of(link) as gcs:
            gcs.send(mavlink.MAVLink_manual_control_message(1, 0, 300, 800, 0, 0))
            gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", 0))
            await gcs.recv("PARAM_VALUE")  # processed in order: the HOLD input was dropped
            assert not [c for c in vehicle.calls if isinstance(c, ManualInput)]
            vehicle.update(mode=Mode.MANUAL)
            clock.advance(1.0)
            await gcs.recv("SYS_STATUS")  # a tick has seen MANUAL
            gcs.send(mavlink.MAVLink_manual_control_message(1, 0, -250, 500, 0, 1))
            assert await vehicle.next_call(ManualInput) == ManualInput(0.5, -0.25, buttons=1)
            clock.advance(1.0)
            await gcs.recv("SYS_STATUS")  # a tick 1.0 s after the input: still driving
            assert not [c for c in vehicle.calls if isinstance(c, ManualInput)]
            clock.advance(0.6)
            neutral = await vehicle.next_call(ManualInput)
            assert neutral == ManualInput(0.0, 0.0, timeout=True)
            text = await gcs.recv("STATUSTEXT", lambda m: m.text.startswith("MANUAL"))
            assert "1.5 s" in text.text
            assert text.severity == Severity.WARNING
            assert link.state().counters.manual_timeouts == 1

    run(body)


def test_lost_ground_station_is_reported_for_the_failsafe() -> None:
    async def body() -> None:
        clock = FakeClock()
        vehicle = RecordingVehicle()
        async with serve(vehicle, clock, link_timeout_s=5.0) as link:
            assert not link.state().gcs_seen
            assert not link.state().lost
            async with client_of(link) as gcs:
                await gcs.recv("HEARTBEAT")
            clock.advance(4.0)
            state = link.state()
            assert state.gcs_seen
            assert not state.lost
            assert state.heartbeat_age_s == pytest.approx(4.0)
            clock.advance(1.5)
            state = link.state()
            assert state.lost
            assert state.failsafe
            assert state.failsafe_action == "hold"

    run(body)


def test_statustext_is_chunked_for_long_reasons() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            await gcs.recv("HEARTBEAT")
            text = "EKF: position sigma 27.3 m over the 25 m limit; holding until the GPS recovers"
            link.statustext(Severity.CRITICAL, text)
            first = await gcs.recv("STATUSTEXT")
            second = await gcs.recv("STATUSTEXT")
            assert first.id == second.id != 0
            assert (first.chunk_seq, second.chunk_seq) == (0, 1)
            assert first.text + second.text == text
            assert first.severity == Severity.CRITICAL
            link.statustext(Severity.INFO, "x" * 50 + "y" * 50)  # a multiple of 50
            chunks = [await gcs.recv("STATUSTEXT") for _ in range(3)]
            assert [c.text for c in chunks] == ["x" * 50, "y" * 50, ""]

    run(body)


# --------------------------------------------------------------------------- parameters


def test_parameters_are_served_and_a_bad_value_is_refused_with_its_reason() -> None:
    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            gcs.send(mavlink.MAVLink_param_request_list_message(1, 1))
            values = [await gcs.recv("PARAM_VALUE") for _ in PARAMS]
            assert {v.param_count for v in values} == {len(PARAMS)}
            assert sorted(v.param_index for v in values) == list(range(len(PARAMS)))
            by_name = {v.param_id: v for v in values}
            assert by_name["CRUISE_SPEED"].param_value == 1.0
            assert by_name["FS_GCS_TIMEOUT"].param_value == 5.0
            assert by_name["FS_GCS_ACTION"].param_value == 2.0  # hold
            assert all(len(name) <= 16 for name in by_name)

            def param_set(name: str, value: float) -> None:
                gcs.send(mavlink.MAVLink_param_set_message(1, 1, name.encode(), value, 9))

            # 3 m/s is over the 2 m/s speed limit: the schema's rule, the old value echoed
            param_set("CRUISE_SPEED", 3.0)
            reason = await gcs.recv_text()
            echo = await gcs.recv("PARAM_VALUE")
            assert "must not exceed vehicle.max_speed_mps" in reason.text
            assert (echo.param_id, echo.param_value) == ("CRUISE_SPEED", 1.0)
            param_set("FB_MIN_SATS", 4.5)
            assert "whole number" in (await gcs.recv_text()).text
            param_set("FS_GCS_ACTION", 3)
            assert "1 RTL, 2 HOLD" in (await gcs.recv_text()).text
            param_set("FB_CLEARANCE", -1.0)
            assert "at least 0" in (await gcs.recv_text()).text
            assert not [c for c in vehicle.calls if not isinstance(c, VehicleCommand)]
            # a good value: validated, applied through the vehicle, echoed as stored
            param_set("CRUISE_SPEED", 1.2)
            echo = await gcs.recv("PARAM_VALUE", lambda m: m.param_id == "CRUISE_SPEED")
            assert echo.param_value == pytest.approx(1.2)
            assert vehicle.config.vehicle.cruise_speed_mps == 1.2  # not 1.2000000476837158
            param_set("FS_GCS_TIMEOUT", 8.0)
            await gcs.recv("PARAM_VALUE", lambda m: m.param_value == 8.0)
            assert link.config.link_timeout_s == 8.0
            vehicle.refuse_settings = "not while driving"
            param_set("FB_SPEED_MAX", 1.5)
            assert (await gcs.recv_text()).text == "FB_SPEED_MAX: not while driving"
            echo = await gcs.recv("PARAM_VALUE")
            assert echo.param_value == 2.0
            gcs.send(mavlink.MAVLink_param_request_read_message(1, 1, b"FB_MIN_SATS", -1))
            assert (await gcs.recv("PARAM_VALUE")).param_value == 5.0

    run(body)


# --------------------------------------------------------------------------- signing


def key_file(tmp_path: Path, name: str = "gcs.key") -> Path:
    path = tmp_path / name
    make_key_file(path)
    return path


def test_signing_ignores_and_counts_unsigned_wrong_and_replayed_commands(tmp_path: Path) -> None:
    path = key_file(tmp_path)
    key = read_key_file(path)
    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM

    async def body() -> None:
        vehicle = RecordingVehicle()
        async with serve(vehicle, signing_key=path) as link:
            async with client_of(link, key) as gcs:
                hb = await gcs.recv("HEARTBEAT")
                assert hb._signed  # the robot signs what it sends
                assert link.state().signing
            for bad_key in (None, passphrase_key("not the robot's passphrase")):
                async with client_of(link, bad_key, handshake=False) as intruder:
                    intruder.send(mavlink.MAVLink_command_long_message(1, 1, arm, 0, 1, *[0] * 6))
                    intruder.send(mavlink.MAVLink_param_set_message(1, 1, b"FB_SPEED_MAX", 9, 9))
                    intruder.send(mavlink.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
                    with pytest.raises(TimeoutError):
                        await intruder.recv("COMMAND_ACK", within_s=0.5)
            async with client_of(link, key) as gcs:
                ack = await gcs.command(arm, 1)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
                msg = mavlink.MAVLink_command_long_message(1, 1, arm, 0, 0, *[0] * 6)
                signed = msg.pack(gcs.mav)  # signed with the right key, kept for a replay
                gcs.send_raw(signed)
                ack = await gcs.recv("COMMAND_ACK", lambda m: m.command == arm)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED
                gcs.send_raw(signed)  # the same signed frame again: a replay
                with pytest.raises(TimeoutError):
                    await gcs.recv("COMMAND_ACK", within_s=0.5)
            counters = link.state().counters
        commands = [c for c in vehicle.calls if isinstance(c, VehicleCommand)]
        assert [c.kind for c in commands] == [CommandKind.ARM, CommandKind.DISARM]
        assert vehicle.config.vehicle.max_speed_mps == 2.0
        assert counters.unsigned_ignored >= 4  # heartbeat, command, param, setup-signing
        assert counters.bad_signature >= 5  # the same four wrongly signed, and the replay
        assert counters.signing_setup_ignored == 0  # never even parsed

    run(body)


def test_key_file_wider_than_0600_is_refused(tmp_path: Path) -> None:
    path = key_file(tmp_path)
    path.chmod(0o644)

    async def body() -> None:
        link = GcsLink(GcsSection(url="udpin:127.0.0.1:0", signing_key=path), RecordingVehicle())
        with pytest.raises(InputError, match=r"0644 are wider than 0600"):
            await link.run()

    run(body)
    path.write_text("short\n")
    path.chmod(0o600)
    with pytest.raises(InputError, match="16–256 characters"):
        read_key_file(path)
    path.write_bytes(os.urandom(32).replace(b"\n", b"x"))
    with pytest.raises(InputError, match="printable ASCII"):
        read_key_file(path)


def test_keygen_writes_a_0600_passphrase_and_never_overwrites_by_accident(
    tmp_path: Path, cli: Any
) -> None:
    path = tmp_path / "robot.key"
    result = cli("gcs", "keygen", "-o", path)
    assert result.code == 0, result.err
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    text = path.read_text()
    assert len(text) == 65
    assert int(text, 16) >= 0
    assert read_key_file(path) == passphrase_key(text.strip())
    again = cli("gcs", "keygen", "-o", path)
    assert again.code == 2
    assert "--force" in again.err
    assert path.read_text() == text
    assert cli("gcs", "keygen", "-o", path, "--force").code == 0
    assert path.read_text() != text


def test_the_link_speaks_mavlink2_whatever_the_import_order(tmp_path: Path) -> None:
    """mavutil imported first with MAVLINK20 unset (it picks MAVLink 1 for the process):
    the link still frames MAVLink 2 and refuses an unsigned command."""
    path = key_file(tmp_path)
    script = textwrap.dedent(
        f"""
        import asyncio, os, sys
        os.environ.pop("MAVLINK20", None)
        from pymavlink import mavutil
        assert mavutil.mavlink.WIRE_PROTOCOL_VERSION == "1.0"
        sys.path.insert(0, {str(Path(__file__).parents[1])!r})
        from tests.test_gcs import serve, client_of
        from tests.gcs_support import RecordingVehicle
        from facadebot.runtime.gcs_signing import read_key_file
        from pathlib import Path

        async def main():
            vehicle = RecordingVehicle()
            async with serve(vehicle, signing_key=Path({str(path)!r})) as link:
                async with client_of(link, handshake=False) as intruder:
                    intruder.send(intruder.mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
                    await asyncio.sleep(0.3)
                async with client_of(link, read_key_file(Path({str(path)!r}))) as gcs:
                    hb = await gcs.recv("HEARTBEAT")
                    assert hb.get_msgbuf()[0] == 0xFD and hb._signed
                assert not vehicle.calls, vehicle.calls
                assert link.state().counters.unsigned_ignored >= 2
            print("ok")

        asyncio.run(main())
        """
    )
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    done = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60, env=env
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "ok"


# --------------------------------------------------------------------------- robustness


def test_any_bytes_from_any_peer_leave_the_link_working() -> None:
    async def body() -> None:
        rng = random.Random(14)
        vehicle = RecordingVehicle()
        async with serve(vehicle) as link, client_of(link) as gcs:
            good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(gcs.mav)
            for k in range(2000):
                choice = k % 4
                if choice == 0:
                    data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
                elif choice == 1:  # a valid frame with bytes flipped
                    data = bytearray(good)
                    data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)
                    data = bytes(data)
                elif choice == 2:  # a frame start and a huge length, nothing after
                    data = bytes([0xFD, 0xFF, 0, 0])
                else:
                    data = good[: rng.randrange(1, len(good))]
                gcs.send_raw(data)
                if k % 20 == 0:  # let the link drain: a full socket buffer drops datagrams
                    await asyncio.sleep(0.001)
            ack = await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            counters = link.state().counters
            assert counters.bad_data > 100
            assert counters.messages_in > 0
            assert not [c for c in vehicle.calls if isinstance(c, VehicleCommand)]

    run(body)
