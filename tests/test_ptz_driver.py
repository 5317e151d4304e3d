"""The PTZ driver against a mock VISCA camera on the other end of a pty."""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from facadebot.drivers.base import Health
from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.drivers.mock.visca_camera import MockViscaCamera
from facadebot.drivers.ptz import PtzCommandError, PtzDriver

from .polling import until


def run(tmp_path: Path, body) -> None:
    device = PtyDevice(tmp_path / "ptz0")
    camera = MockViscaCamera(device)

    async def main() -> None:
        driver = PtzDriver(
            str(device.path),
            9600,
            pan_counts_per_deg=10.0,
            tilt_counts_per_deg=10.0,
            move_timeout_s=5.0,
        )
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(driver.run(started)), tg.create_task(camera.run())]
            async with asyncio.timeout(5.0):
                await started.wait()
            try:
                await body(driver, camera)
            finally:
                for t in tasks:
                    t.cancel()

    try:
        asyncio.run(main())
    finally:
        device.close()


def test_start_move_and_inquire(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        await driver.move_to(30.0, -5.0)
        assert (round(camera.pan), round(camera.tilt)) == (300, -50)
        assert await driver.position() == (30.0, -5.0)
        await driver.home()
        assert await driver.position() == (0.0, 0.0)
        assert camera.received[0] == bytes.fromhex("88 30 01 FF")  # AddressSet first
        assert camera.received[1] == bytes.fromhex("88 01 00 01 FF")  # then IF_Clear
        assert driver.health == Health.OK

    run(tmp_path, body)


def test_two_sockets_and_buffer_full_resends(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        async with asyncio.TaskGroup() as tg:  # three moves at once; the camera has two sockets
            for k in range(3):
                tg.create_task(driver.move_to(10.0 * (k + 1), 0.0, speed=0.2))
        assert driver.resends >= 1
        assert not driver.session.running
        assert not driver.session.awaiting_ack

    run(tmp_path, body)


def test_unknown_command_is_a_syntax_error(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        with pytest.raises(PtzCommandError, match="syntax error"):
            await driver.command("bogus", bytes.fromhex("81 01 7E 7E FF"))

    run(tmp_path, body)


def test_a_slow_camera_times_out_and_the_driver_carries_on(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        camera.counts_per_s = 20.0  # a head that takes ~15 s for this move
        driver.move_timeout_s = 0.3
        with pytest.raises(PtzCommandError, match=r"no completion within 0\.3 s"):
            await driver.move_to(30.0, 0.0)
        driver.move_timeout_s = 5.0
        camera.counts_per_s = 2000.0
        await driver.stop()  # the camera still answers; the next command works
        pan, _ = await driver.position()
        assert 0.0 < pan < 30.0  # stopped part way
        assert driver.health == Health.OK

    run(tmp_path, body)


def test_garbage_from_the_camera_is_rejected_and_commands_still_complete(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        await driver.home()
        camera.device.write(b"\x00\x13\x37 line noise \x90\x99\xff\x42\xff")
        await driver.move_to(12.0, 3.0)
        assert await driver.position() == (12.0, 3.0)
        assert driver.stats.rejects >= 1

    run(tmp_path, body)


def test_unplug_and_replug_reconnects_and_renumbers_the_chain(tmp_path: Path) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        await driver.move_to(5.0, 0.0)
        camera.device.unplug()
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        camera.device.replug()
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)  # the AddressSet reply on the new link
        assert camera.received.count(bytes.fromhex("88 30 01 FF")) == 2
        await driver.move_to(-7.0, 2.0)  # commands work on the new link
        assert await driver.position() == (-7.0, 2.0)
        assert driver.stats.reconnects >= 1
        assert camera.received.count(bytes.fromhex("88 01 00 01 FF")) >= 2  # IF_Clear again

    run(tmp_path, body)


def test_commands_pending_on_a_lost_link_fail_at_once(tmp_path: Path) -> None:
    """A 30 s move is waiting for its completion when the adapter is pulled: it fails now,
    with the reason, not after its move timeout (nor when the link reopens)."""

    async def body(driver: PtzDriver, camera: MockViscaCamera) -> None:
        camera.counts_per_s = 5.0  # a head that needs a minute for this move
        driver.move_timeout_s = 30.0

        async def unplug_while_moving() -> None:
            await until(lambda: bool(driver.session.running))  # ACKed: the move runs
            camera.device.unplug()

        async with asyncio.TaskGroup() as tg:
            tg.create_task(unplug_while_moving())
            with pytest.raises(PtzCommandError, match="the link closed") as err:
                async with asyncio.timeout(5.0):  # far less than the move timeout
                    await driver.move_to(30.0, 0.0)
        assert "link lost" in str(err.value)
        with pytest.raises(PtzCommandError, match="not open"):  # and new ones fail at once
            await driver.home()

    run(tmp_path, body)


def run_idle(tmp_path: Path, body) -> None:
    """A driver with a short silence timeout (0.3 s, so a keepalive every 0.1 s) and a camera
    whose serving task the body may stop and restart (``serve``)."""
    device = PtyDevice(tmp_path / "ptz0")
    camera = MockViscaCamera(device)

    async def main() -> None:
        driver = PtzDriver(str(device.path), pan_counts_per_deg=10.0, tilt_counts_per_deg=10.0)
        driver.timeout_s, driver.keepalive_s = 0.3, 0.1
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            drv = tg.create_task(driver.run(started))
            tasks = [tg.create_task(camera.run())]

            def serve(on: bool) -> None:
                if on:
                    while camera.device.read():
                        pass  # what was sent to a camera that was off is gone
                    tasks.append(tg.create_task(camera.run()))
                else:
                    tasks.pop().cancel()

            async with asyncio.timeout(5.0):
                await started.wait()
            try:
                await body(driver, camera, serve)
            finally:
                drv.cancel()
                for t in tasks:
                    t.cancel()

    try:
        asyncio.run(main())
    finally:
        device.close()


def test_an_idle_camera_is_kept_checked_and_one_that_stops_answering_is_lost(
    tmp_path: Path,
) -> None:
    async def body(driver: PtzDriver, camera: MockViscaCamera, serve) -> None:
        await driver.move_to(3.0, 1.0)
        keepalives = driver.keepalives
        lapses: list[Health] = []
        driver.add_health_listener(lambda d: lapses.append(d.health))
        await until(lambda: driver.keepalives >= keepalives + 10)  # 1 s idle: 3× the timeout
        assert lapses == []  # the inquiries kept it ok all along
        assert driver.last_position_deg == (3.0, 1.0)
        assert driver.health == Health.OK
        serve(False)  # the camera is switched off; the serial adapter stays
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert driver.health_reason.startswith("no data for ")
        serve(True)
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)
        # The inquiries the dead camera never answered were given up, not left waiting to
        # take every later answer meant for the next command.
        driver.keepalive_s = 3600.0
        await until(lambda: not driver.session.awaiting_ack)  # a keepalive still in flight
        for pan_deg in (5.5, -2.0, 7.0):
            camera.pan = pan_deg * 10.0
            assert await driver.position(timeout_s=2.0) == (pan_deg, 1.0)
        assert driver.stats.reconnects == 0

    run_idle(tmp_path, body)
