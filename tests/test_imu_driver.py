"""The MAVLink IMU/compass driver against a mock sensor board on loopback UDP."""

from __future__ import annotations

import asyncio
import math
import re
import socket

import pytest

from facadebot.drivers.base import Health
from facadebot.drivers.imu import STREAMS, ImuDriver, MavlinkUrl, parse_url
from facadebot.drivers.mock.mavlink_board import MockMavlinkBoard
from facadebot.errors import InputError
from facadebot.messages import Attitude, YawRate

from .polling import until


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


def test_a_board_that_stops_heartbeating_is_lost_while_it_still_streams() -> None:
    """mavlink.io: a peer is gone after 5 missed heartbeats, whatever else it sends. Nobody
    calls a check: the running driver's timer sees it (injected clock)."""
    clock = FakeClock()

    async def body(driver: ImuDriver, board: MockMavlinkBoard) -> None:
        await next_of(driver, Attitude)
        assert driver.health == Health.OK
        board.heartbeat = False
        for _ in range(5):  # a heartbeat already on its way is decoded before these
            await next_of(driver, Attitude)
        for _ in range(5):  # a second at a time (the silence timeout is 2 s): five missed
            clock.ns += 10**9
            for _ in range(3):
                await next_of(driver, Attitude)
            assert driver.health == Health.OK
        clock.ns += 10**9  # six
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert driver.health_reason == "no heartbeat for 6.0 s (5 missed)"
        changes = len(driver.health_changes)
        for _ in range(20):  # attitude keeps coming; the board stays lost
            await next_of(driver, Attitude)
        assert driver.health == Health.LOST
        assert len(driver.health_changes) == changes
        board.heartbeat = True
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)

    run(body, clock)


def test_datagrams_dropped_before_decoding_are_counted() -> None:
    """The driver's datagram buffer is bounded: when it is full the oldest is dropped and
    counted (stats.input_dropped), as the output queue counts its drops."""

    class Held(ImuDriver):
        """Reads nothing until ``go`` is set: a decoder that fell behind."""

        go = asyncio.Event()

        async def read_some(self) -> object:
            await self.go.wait()
            return await super().read_some()

    async def main() -> None:
        from pymavlink.dialects.v20 import common as mavlink

        driver = Held("udpin:127.0.0.1:0", input_queue_size=8)
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            async with asyncio.timeout(5.0):
                await started.wait()
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
                for k in range(20):
                    msg = mavlink.MAVLink_attitude_message(k, 0.0, 0.0, 0.1 * k, 0.0, 0.0, 0.0)
                    sock.sendto(msg.pack(mav), ("127.0.0.1", driver.local_port))
            assert driver._udp is not None
            queue = driver._udp.queue
            await until(lambda: driver.stats.input_dropped + queue.qsize() == 20)
            assert driver.stats.input_dropped == 12
            driver.go.set()
            att = await next_of(driver, Attitude)
            assert att.yaw_rad == pytest.approx(math.pi / 2 - 1.2)  # the oldest kept: the 13th
            task.cancel()

    asyncio.run(main())


@pytest.mark.parametrize(
    ("url", "expected"),
    [
        ("udpin:0.0.0.0:14552", MavlinkUrl("udpin", "0.0.0.0", 14552)),
        ("udp:127.0.0.1:0", MavlinkUrl("udpin", "127.0.0.1", 0)),
        ("udpout:192.0.2.1:14550", MavlinkUrl("udpout", "192.0.2.1", 14550)),
        ("/dev/ttyACM1", MavlinkUrl("serial", device="/dev/ttyACM1")),
        ("/dev/ttyACM1,57600", MavlinkUrl("serial", device="/dev/ttyACM1", baud=57600)),
    ],
)
def test_connection_strings(url: str, expected: MavlinkUrl) -> None:
    assert parse_url(url) == expected


@pytest.mark.parametrize(
    ("url", "problem"),
    [
        ("bogus", "not a MAVLink connection"),
        ("ttyUSB0", "not a MAVLink connection"),
        ("udpin:14552", "expected udpin:HOST:PORT"),
        ("udpin:0.0.0.0:port", "expected udpin:HOST:PORT"),
        ("udpout:127.0.0.1:70000", "a port 0 … 65535"),
        ("udpin:::1:14552", "IPv6"),
        ("tcp:127.0.0.1:5760", "tcp: links are not supported"),
        ("/dev/ttyACM1,fast", "serial speed"),
    ],
)
def test_bad_connection_strings_are_refused_when_the_driver_is_made(url: str, problem: str) -> None:
    with pytest.raises(InputError, match=re.escape(problem)):
        ImuDriver(url)


def test_garbage_datagrams_are_rejected_not_fatal() -> None:
    async def body(driver: ImuDriver, board: MockMavlinkBoard) -> None:
        driver.decode(b"\xfd\x09\x00\x00\x00garbage-not-mavlink" * 3)
        att = await next_of(driver, Attitude)  # still decoding the real stream
        assert isinstance(att, Attitude)

    run(body)
