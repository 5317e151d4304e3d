"""The simulated sensors, in process, against the production drivers on real transports: NMEA
on a pty into GpsDriver, MAVLink on loopback UDP into ImuDriver; and the control protocol."""

from __future__ import annotations

import asyncio
import functools
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from facadebot.drivers.base import Health
from facadebot.drivers.gps import GpsDriver
from facadebot.drivers.imu import ImuDriver
from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.messages import Attitude, FixQuality, GpsFix, YawRate
from facadebot.sim.control import FAULTS, ControlServer, parse_request
from facadebot.sim.gnss import GnssParams, GnssReceiver, Satellite, dops, nmea_epoch
from facadebot.sim.imu_board import BodyTruth, ImuNoise, SimImuBoard

from .sim_worlds import box_world


def xor(body: bytes) -> int:
    return functools.reduce(lambda a, b: a ^ b, body, 0)


def receiver(world: Any, **params: float) -> GnssReceiver:
    return GnssReceiver(world, GnssParams(**params), np.random.default_rng(1))


def test_every_sentence_of_an_epoch_is_well_formed_nmea_with_its_checksum(tmp_path: Path) -> None:
    g = receiver(box_world(tmp_path))
    for e in (
        g.epoch(0.0, 1.8e9 + 0.2, -30.0, -30.0, 0.7, 0.7),
        g.epoch(0.2, 1.8e9 + 0.4, 5.0, 6.0, 0, 0),
    ):
        lines = nmea_epoch(e).split(b"\r\n")
        assert lines[-1] == b""
        kinds = []
        for line in lines[:-1]:
            assert line.startswith(b"$")
            assert len(line) <= 82
            body, star, cs = line[1:].partition(b"*")
            assert star
            assert int(cs, 16) == xor(body)
            kinds.append(body.split(b",")[0].decode())
        assert kinds[:3] == ["GNRMC", "GNVTG", "GNGGA"]
        assert "GPGSV" in kinds
        assert "GAGSV" in kinds
    assert b"GNGGA" in nmea_epoch(e)
    assert b",0,00,99.99," in nmea_epoch(e)


def test_the_production_gps_driver_reads_the_epochs_off_a_pty(tmp_path: Path) -> None:
    world = box_world(tmp_path)
    g = receiver(world, noise_m=0.5)
    epochs = [g.epoch(0.2 * i, 1.8e9 + 0.2 * i, -25.0 + 0.2 * i, -25.0, 1.0, 0.0) for i in range(6)]

    async def main() -> list[GpsFix]:
        device = PtyDevice(tmp_path / "gps")
        driver = GpsDriver(str(device.path))
        fixes: list[GpsFix] = []
        try:
            async with asyncio.TaskGroup() as tg:
                started = asyncio.Event()
                task = tg.create_task(driver.run(started))
                async with asyncio.timeout(5):
                    await started.wait()
                    for e in epochs:
                        device.write(nmea_epoch(e))
                        fixes.append(await driver.queue.get())
                task.cancel()
        finally:
            device.close()
        return fixes

    fixes = asyncio.run(main())
    for e, fix in zip(epochs, fixes, strict=True):
        assert fix.quality == FixQuality.AUTONOMOUS
        assert fix.mode == 3
        assert fix.lat_deg == pytest.approx(e.lat_deg, abs=1e-8)
        assert fix.lon_deg == pytest.approx(e.lon_deg, abs=1e-8)
        assert fix.utc_s == pytest.approx(e.utc_s, abs=0.006)
        assert fix.hdop == pytest.approx(e.hdop, abs=0.005)
        assert fix.satellites == len(e.used)
        assert fix.sigma_east_m == pytest.approx(e.sigma_m, abs=0.05)
        assert fix.speed_mps == pytest.approx(e.speed_mps, abs=0.01)


def test_a_tall_wall_hides_the_satellites_behind_it_and_worsens_the_fix(tmp_path: Path) -> None:
    world = box_world(tmp_path, height_m=40.0)  # box x 0…20, y 0…12
    g = receiver(world)
    open_sky, by_wall = g.visible(10.0, -200.0), g.visible(10.0, -2.0)
    assert len(open_sky) == len(g.sats)
    hidden = set(open_sky) - set(by_wall)
    assert hidden
    for s in hidden:  # north of the antenna (toward the building), below its top
        assert math.cos(math.radians(s.azimuth_deg)) > 0
        assert math.tan(math.radians(s.elevation_deg)) < (40.0 - 0.3) / 2.0
    full, part = dops(open_sky), dops(by_wall)
    assert full is not None
    assert part is not None
    assert part[1] > full[1]


def test_open_sky_noise_is_as_configured_and_multipath_pulls_the_fix_off_the_wall(
    tmp_path: Path,
) -> None:
    world = box_world(tmp_path)
    g = receiver(world, noise_m=1.0, bias_sigma_m=0.0, multipath_range_m=10.0, multipath_max_m=3.0)
    far = np.array([[g.epoch(0.2 * i, 0.0, 10.0, -300.0, 0, 0).east_error_m] for i in range(400)])
    assert far.mean() == pytest.approx(0.0, abs=0.15)
    assert far.std() == pytest.approx(1.0, rel=0.12)
    near = [g.epoch(100 + 0.2 * i, 0.0, 10.0, -2.0, 0, 0) for i in range(200)]  # 2 m south of it
    north = np.array([e.north_error_m for e in near if e.fix])
    assert north.mean() == pytest.approx(-3.0 * (1 - 2.0 / 10.0), abs=0.5)  # pushed south, away


def test_a_forced_dropout_reports_no_fix_while_it_lasts(tmp_path: Path) -> None:
    g = receiver(box_world(tmp_path))
    g.forced_dropout = True
    e = g.epoch(0.0, 1.8e9, -30.0, -30.0, 0.0, 0.0)
    assert not e.fix
    text = nmea_epoch(e)
    assert b"GNRMC,000000.00,V" not in text
    assert b",V,,,,,,," in text
    assert b"GNGST" not in text
    g.forced_dropout = False
    assert g.epoch(0.2, 1.8e9, -30.0, -30.0, 0.0, 0.0).fix


def test_a_forced_pull_puts_the_fix_by_the_wall_and_keeps_its_length_until_cleared(
    tmp_path: Path,
) -> None:
    """``gps_pull`` from 4 m south of the box (y 0…12): the fix jumps 3.8 m north, 0.2 m from
    the wall (inside any geofence); backing off 1 m south, the fix backs off with it; past the
    box's corner the pull points at the corner; closer to the wall than the pull is long, the
    fix stays 0.2 m outside; cleared, the fix is the truth again."""
    g = receiver(box_world(tmp_path), noise_m=0.0, bias_sigma_m=0.0, multipath_max_m=0.0)
    g.forced_pull = True
    first = g.epoch(0.0, 0.0, 10.0, -4.0, 0, 0)
    assert (first.east_error_m, first.north_error_m) == pytest.approx((0.0, 3.8))
    assert g.epoch(0.2, 0.0, 10.0, -5.0, 0, 0).north_error_m == pytest.approx(3.8)
    corner = g.epoch(0.4, 0.0, -6.0, -8.0, 0, 0)  # the box's corner (0, 0) is 10 m away
    assert (corner.east_error_m, corner.north_error_m) == pytest.approx((0.6 * 3.8, 0.8 * 3.8))
    closer = g.epoch(0.5, 0.0, 10.0, -1.0, 0, 0)  # 1 m from the wall: the fix stays outside
    assert closer.north_error_m == pytest.approx(0.8)
    g.forced_pull = False
    cleared = g.epoch(0.6, 0.0, 10.0, -4.0, 0, 0)
    assert (cleared.east_error_m, cleared.north_error_m) == (0.0, 0.0)
    g.forced_pull = True  # a new pull takes its length from where the antenna is then
    assert g.epoch(0.8, 0.0, 10.0, -2.0, 0, 0).north_error_m == pytest.approx(1.8)


def test_the_dops_of_a_known_geometry() -> None:
    # Zenith and three on the horizon 120° apart, against (GᵀG)⁻¹ written out here.
    sats = [
        Satellite("GP", 1, 0, 90),
        Satellite("GP", 2, 0, 0),
        Satellite("GP", 3, 120, 0),
        Satellite("GP", 4, 240, 0),
    ]
    _pdop, hdop, vdop = dops(sats) or (0, 0, 0)
    g = np.array(
        [
            [0, 0, 1, 1],
            [0, 1, 0, 1],
            [math.sin(2.0944), math.cos(2.0944), 0, 1],
            [math.sin(4.1888), math.cos(4.1888), 0, 1],
        ]
    )
    q = np.linalg.inv(g.T @ g)
    assert hdop == pytest.approx(math.sqrt(q[0, 0] + q[1, 1]), rel=1e-4)
    assert vdop == pytest.approx(math.sqrt(q[2, 2]), rel=1e-4)
    assert dops(sats[:3]) is None


class FakeClock:
    def __init__(self) -> None:
        self.ns = 10**12

    def __call__(self) -> int:
        return self.ns


def test_the_imu_driver_reads_the_trucks_yaw_and_rate_and_loses_the_board_without_heartbeat() -> (
    None
):
    truth = BodyTruth(
        yaw_rad=math.radians(130.0), yaw_rate_radps=0.3, speed_mps=1.2, accel_mps2=0.0
    )
    clock = FakeClock()

    async def main() -> None:
        driver = ImuDriver("udpin:127.0.0.1:0", clock=clock)
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            drv = tg.create_task(driver.run(started))
            async with asyncio.timeout(5):
                await started.wait()
            assert driver.local_port
            noise = ImuNoise(
                attitude_deg=0.3,
                gyro_dps=0.1,
                gyro_bias_dps=0.0,
                compass_deg=1.0,
                compass_bias_deg=0.0,
                declination_deg=3.0,
            )
            board = SimImuBoard(
                ("127.0.0.1", driver.local_port), lambda: truth, np.random.default_rng(0), noise
            )
            brd = tg.create_task(board.run())
            yaws, rates, compass = [], [], []
            async with asyncio.timeout(5):
                while len(yaws) < 20 or len(compass) < 3 or len(rates) < 20:
                    msg = await driver.queue.get()
                    if isinstance(msg, Attitude) and msg.source == "imu":
                        yaws.append(msg.yaw_rad)
                    elif isinstance(msg, Attitude):
                        compass.append(msg.yaw_rad)
                    elif isinstance(msg, YawRate):
                        rates.append(msg.rate_radps)
            assert driver.streams_requested == 3
            assert board.intervals_s[30] == pytest.approx(0.02)
            assert math.degrees(np.median(yaws)) == pytest.approx(130.0, abs=0.5)
            assert np.median(rates) == pytest.approx(0.3, abs=0.01)
            # The compass reads magnetic: true heading − declination, which the EKF adds back.
            heading = (90.0 - math.degrees(np.median(compass))) % 360
            assert heading == pytest.approx((90.0 - 130.0 - 3.0) % 360, abs=1.5)
            assert driver.health == Health.OK
            board.heartbeat = False
            await asyncio.sleep(1.3)  # the board's heartbeats stop; its streams go on
            clock.ns += 6 * 10**9
            driver.check_heartbeat()
            assert driver.health == Health.LOST
            assert "heartbeat" in driver.health_reason
            drv.cancel()
            brd.cancel()

    asyncio.run(main())


class Target:
    def __init__(self) -> None:
        self.faults: dict[str, float | None] = {}

    def inject(self, name: str, duration_s: float | None) -> None:
        self.faults[name] = duration_s

    def clear(self, name: str) -> None:
        self.faults.clear() if name == "all" else self.faults.pop(name, None)

    def active_faults(self) -> list[str]:
        return sorted(self.faults)

    def state(self) -> dict[str, Any]:
        return {"x_m": 1.0}


@pytest.mark.parametrize(
    ("line", "error"),
    [
        (b"\xff\xfe{", "not UTF-8"),
        (b"{nope", "not JSON"),
        (b"[1, 2]", "a JSON object"),
        (b'{"fault": "gps_explodes"}', "unknown fault"),
        (b'{"fault": "gps_unplug", "duration_s": -1}', "positive"),
        (b'{"fault": "gps_unplug", "duration_s": true}', "positive"),
        (b'{"fault": "gps_unplug", "when": 3}', "unknown key"),
        (b'{"clear": 3}', "cannot clear"),
        (b'{"state": 1}', "unknown request"),
        (b"{}", "unknown request"),
    ],
)
def test_bad_control_requests_get_an_error_naming_the_problem(line: bytes, error: str) -> None:
    server = ControlServer(Target(), Path("unused"))
    reply, watching = server.handle(line)
    assert reply["ok"] is False
    assert error in reply["error"]
    assert not watching


def test_control_requests_drive_the_target() -> None:
    target = Target()
    server = ControlServer(target, Path("unused"))
    assert server.handle(b'{"fault": "gps_dropout", "duration_s": 20}')[0] == {
        "ok": True,
        "fault": "gps_dropout",
        "active": ["gps_dropout"],
    }
    assert target.faults == {"gps_dropout": 20.0}
    assert server.handle(b'{"clear": "all"}')[0]["active"] == []
    assert server.handle(b'{"state": true}')[0] == {"ok": True, "state": {"x_m": 1.0}}
    assert server.handle(b'{"watch": true}')[0] == ({"ok": True, "watching": True})
    assert parse_request(b'{"fault": "camera_stop"}').name == "camera_stop"
    assert set(FAULTS) >= {
        "gps_unplug",
        "gps_silent",
        "gps_dropout",
        "esc_silent",
        "servo_silent",
        "imu_heartbeat_off",
        "camera_stop",
    }


def test_the_control_socket_survives_garbage_and_answers_each_line(tmp_path: Path) -> None:
    async def main() -> list[bytes]:
        server = ControlServer(Target(), tmp_path / "c.sock")
        await server.start()
        try:
            reader, writer = await asyncio.open_unix_connection(str(tmp_path / "c.sock"))
            writer.write(b"\x00\x01garbage\n" + b'{"state": true}\n' + b'{"watch": true}\n')
            await writer.drain()
            replies = [await reader.readline() for _ in range(3)]
            server.announce({"event": "collision"})
            replies.append(await reader.readline())
            writer.write(b"x" * 70000 + b"\n")  # over the line limit: an error, then closed
            await writer.drain()
            replies.append(await reader.readline())
            replies.append(await reader.read())
            writer.close()
            return replies
        finally:
            await server.close()

    replies = asyncio.run(asyncio.wait_for(main(), 10))
    assert b'"ok": false' in replies[0]
    assert b"JSON" in replies[0]
    assert b'"state"' in replies[1]
    assert b'"watching": true' in replies[2]
    assert replies[3] == b'{"event": "collision"}\n'
    assert b"longer than" in replies[4]
    assert replies[5] == b""
    assert not (tmp_path / "c.sock").exists()
