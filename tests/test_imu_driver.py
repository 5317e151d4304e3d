"""The MAVLink IMU/compass driver against a mock sensor board on loopback UDP."""

from __future__ import annotations

import asyncio
import math

import pytest

from facadebot.drivers.base import Health
from facadebot.drivers.imu import STREAMS, ImuDriver
from facadebot.drivers.mock.mavlink_board import MockMavlinkBoard
from facadebot.messages import Attitude, YawRate


class FakeClock:
    def __init__(self) -> None:
        self.ns = 10**12

    def __call__(self) -> int:
        return self.ns


def run(body, clock=None) -> None:
    async def main() -> None:
        driver = ImuDriver("udpin:127.0.0.1:0", **({"clock": clock} if clock else {}))
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            drv = tg.create_task(driver.run(started))
            async with asyncio.timeout(5.0):
                await started.wait()
            assert driver.local_port
            board = MockMavlinkBoard(("127.0.0.1", driver.local_port))
            brd = tg.create_task(board.run())
            try:
                await body(driver, board)
            finally:
                drv.cancel()
                brd.cancel()

    asyncio.run(main())


async def next_of(driver: ImuDriver, kind: type, source: str | None = None):
    async with asyncio.timeout(5.0):
        while True:
            msg = await driver.queue.get()
            if isinstance(msg, kind) and (source is None or getattr(msg, "source", None) == source):
                return msg


def test_streams_are_requested_and_converted_to_enu() -> None:
    async def body(driver: ImuDriver, board: MockMavlinkBoard) -> None:
        att = await next_of(driver, Attitude, "imu")
        assert att.yaw_rad == pytest.approx(0.0, abs=1e-6)  # NED yaw 90° (east) is ENU yaw 0
        assert att.pitch_rad == pytest.approx(0.02, abs=1e-6)
        rate = await next_of(driver, YawRate)
        assert rate.rate_radps == pytest.approx(-math.radians(10.0), abs=1e-3)
        compass = await next_of(driver, Attitude, "compass")
        assert compass.yaw_rad == pytest.approx(0.0, abs=1e-6)
        assert board.intervals_us == STREAMS  # MAV_CMD_SET_MESSAGE_INTERVAL for each stream
        assert driver.board == (1, 1)
        assert driver.health == Health.OK

    run(body)


def test_missed_heartbeats_mark_the_board_lost() -> None:
    clock = FakeClock()

    async def body(driver: ImuDriver, board: MockMavlinkBoard) -> None:
        await next_of(driver, Attitude)
        assert driver.last_heartbeat_ns is not None
        clock.ns += 6 * 10**9
        driver.check_heartbeat()
        assert driver.health == Health.LOST
        assert "5 missed" in driver.health_reason

    run(body, clock)


def test_garbage_datagrams_are_rejected_not_fatal() -> None:
    async def body(driver: ImuDriver, board: MockMavlinkBoard) -> None:
        driver.decode(b"\xfd\x09\x00\x00\x00garbage-not-mavlink" * 3)
        att = await next_of(driver, Attitude)  # still decoding the real stream
        assert isinstance(att, Attitude)

    run(body)
