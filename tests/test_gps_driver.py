"""The GPS driver, hardware-in-the-loop style: the production driver reading a mock receiver
on the other end of a real pseudo-terminal."""

from __future__ import annotations

import asyncio
from pathlib import Path
from typing import Any

import pytest

from facadebot.drivers.base import Health, driver_class
from facadebot.drivers.gps import GpsDriver
from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.errors import InputError
from facadebot.messages import FixQuality, GpsFix

from .reference import nmea_sentence

RMC = nmea_sentence(
    "GNRMC,132819.60,A,4134.49795459,N,09345.03431408,W,0.148,124.888,180320,11.5985,E,D"
)
GGA = nmea_sentence(
    "GNGGA,132819.60,4134.49795459,N,09345.03431408,W,2,10,0.9,278.161,M,-31.442,M,6.6,0133"
)
GGA2 = nmea_sentence(
    "GNGGA,132819.70,4134.49795443,N,09345.03431421,W,2,10,0.9,278.161,M,-31.442,M,6.6,0133"
)


def gga_at(tod: str) -> bytes:
    return nmea_sentence(GGA2[1:-5].decode().replace("132819.70", tod))


class FakeClock:
    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns


async def next_fix(driver: GpsDriver) -> GpsFix:
    async with asyncio.timeout(5.0):
        fix: GpsFix = await driver.queue.get()
        return fix


def run_with_device(tmp_path: Path, body, clock=None) -> None:
    device = PtyDevice(tmp_path / "gps0")

    async def main() -> None:
        driver = GpsDriver(
            str(device.path),
            9600,
            backoff_initial_s=0.02,
            backoff_max_s=0.1,
            **({"clock": clock} if clock else {}),
        )
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            async with asyncio.timeout(5.0):
                await started.wait()
            try:
                await body(driver, device)
            finally:
                task.cancel()

    try:
        asyncio.run(main())
    finally:
        device.close()


def test_fixes_arrive_over_a_pty(tmp_path: Path) -> None:
    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        device.write(RMC + GGA)
        fix = await next_fix(driver)
        assert fix.quality == FixQuality.DGPS
        assert fix.lat_deg == pytest.approx(41.574965910, abs=1e-9)
        assert fix.utc_s == pytest.approx(1584538099.6)
        assert driver.health == Health.OK
        assert driver.stats.messages == 2

    run_with_device(tmp_path, body)


def test_garbage_is_survived_and_counted(tmp_path: Path) -> None:
    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        device.write(b"\x00\xff\xb5b\x01\x02 garbage $GPGGA,bad*00\r\n" + RMC[:20] + GGA + RMC)
        fix = await next_fix(driver)
        assert fix.lat_deg == pytest.approx(41.574965910, abs=1e-9)
        assert driver.stats.rejects >= 2

    run_with_device(tmp_path, body)


def test_unplug_and_replug_reconnects(tmp_path: Path) -> None:
    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        device.write(RMC + GGA)
        await next_fix(driver)
        device.unplug()
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert "link lost" in driver.health_reason or "cannot open" in driver.health_reason
        device.replug()
        async with asyncio.timeout(5.0):
            for k in range(20, 60):  # the driver reopens the new pty behind the same path
                device.write(gga_at(f"1328{k}.70"))  # a new epoch each time: each closes one
                try:
                    async with asyncio.timeout(0.2):
                        fix = await driver.queue.get()
                    break
                except TimeoutError:
                    continue
        assert fix.lat_deg == pytest.approx(41.574965907, abs=1e-9)
        assert driver.stats.reconnects >= 1
        assert driver.health == Health.OK

    run_with_device(tmp_path, body)


def test_silence_marks_the_receiver_lost_while_running_until_data_returns(tmp_path: Path) -> None:
    """Nobody calls a check: the running driver's own timer sees the silence (injected clock)."""
    clock = FakeClock()

    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        device.write(RMC + GGA)
        await next_fix(driver)
        assert driver.health == Health.OK
        clock.ns += 1_500_000_000  # 1.5 silent seconds: within the 2 s timeout
        assert driver.check_health() == pytest.approx(0.5)  # the timer wakes again in 0.5 s
        assert driver.health == Health.OK
        checks = driver.stats.health_checks
        clock.ns += 1_500_000_000  # 3 s: past it
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert driver.health_reason == "no data for 3.0 s (timeout 2 s)"
        assert driver.stats.health_checks > checks  # the running driver's timer saw it
        device.write(GGA2)
        await next_fix(driver)
        assert driver.health == Health.OK
        assert [h for _, h, _ in driver.health_changes] == [Health.OK, Health.LOST, Health.OK]

    run_with_device(tmp_path, body, clock)


def test_a_receiver_that_never_speaks_is_lost_after_its_timeout(tmp_path: Path) -> None:
    clock = FakeClock()

    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        assert driver.health == Health.STARTING
        assert driver.health_reason == "link open, waiting for data"
        clock.ns += 2_500_000_000
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        assert driver.health_reason == "no data for 2.5 s since the link opened (timeout 2 s)"

    run_with_device(tmp_path, body, clock)


def test_mostly_garbage_is_degraded_until_good_input_outweighs_it(tmp_path: Path) -> None:
    bad = nmea_sentence("GPGGA,132819.60,4134.49,N,09345.03,W,2,10,0.9,278.1,M,-31.4,M,6.6,0133")
    bad = bad.replace(bad[-4:-2], b"00" if bad[-4:-2] != b"00" else b"11")  # a wrong checksum

    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        device.write(RMC + GGA)
        await next_fix(driver)
        device.write(bad * 20)
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.DEGRADED)
        assert driver.health_reason.startswith("20 of the last 22 inputs rejected"), (
            driver.health_reason
        )
        for k in range(20, 40):  # 40 good sentences: the rejects fall to a quarter of the window
            device.write(gga_at(f"1328{k}.70") * 2)
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.OK)
        assert driver.stats.recent.count(False) <= len(driver.stats.recent) / 4

    run_with_device(tmp_path, body)


def test_health_listeners_are_called_in_the_loop_on_every_change(tmp_path: Path) -> None:
    clock = FakeClock()
    seen: list[tuple[Health, str]] = []

    def listener(driver: Any) -> None:
        asyncio.get_running_loop()  # raises unless called in the event loop
        seen.append((driver.health, driver.health_reason))

    def broken(driver: Any) -> None:
        raise RuntimeError("a listener with a bug")

    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        driver.add_health_listener(broken)
        driver.add_health_listener(listener)
        device.write(RMC + GGA)
        await next_fix(driver)
        clock.ns += 3_000_000_000
        async with asyncio.timeout(5.0):
            await driver.wait_for_health(Health.LOST)
        device.write(GGA2)
        await next_fix(driver)
        assert seen == [
            (Health.OK, "receiving"),
            (Health.LOST, "no data for 3.0 s (timeout 2 s)"),
            (Health.OK, "receiving"),
        ]
        assert driver.stats.listener_errors == 3  # the broken one raised each time, harmlessly
        driver.remove_health_listener(listener)

    run_with_device(tmp_path, body, clock)


def test_the_health_history_is_bounded() -> None:
    from facadebot.drivers.base import HEALTH_HISTORY

    driver = GpsDriver("/dev/null-unused")
    for k in range(HEALTH_HISTORY + 40):
        driver._set_health(Health.LOST if k % 2 else Health.OK, f"change {k}")
    assert len(driver.health_changes) == HEALTH_HISTORY
    assert driver.health_changes[-1][2] == f"change {HEALTH_HISTORY + 39}"


def test_a_cancelled_driver_lets_go_of_the_port(tmp_path: Path) -> None:
    """The daemon restarts a driver task: the new driver must find the port free (it is opened
    with an exclusive lock), so leaving run() closes it."""
    device = PtyDevice(tmp_path / "gps0")

    async def one_fix() -> GpsDriver:
        driver = GpsDriver(str(device.path), backoff_initial_s=0.02, backoff_max_s=0.05)
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            async with asyncio.timeout(5.0):
                await started.wait()
            device.write(RMC + GGA)
            assert (await next_fix(driver)).quality == FixQuality.DGPS
            task.cancel()
        assert driver.stats.reconnects == 0  # the second driver never met a busy port
        return driver

    async def main() -> None:
        first = await one_fix()
        await one_fix()  # while the first driver object is still alive
        assert not first.link_up

    try:
        asyncio.run(main())
    finally:
        device.close()


def test_full_queue_drops_the_oldest(tmp_path: Path) -> None:
    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        driver.queue = asyncio.Queue(maxsize=2)
        driver.decode(RMC + GGA + GGA2 + GGA)
        assert driver.queue.qsize() == 2
        assert driver.stats.dropped == 1

    run_with_device(tmp_path, body)


def test_a_missing_port_is_lost_not_fatal(tmp_path: Path) -> None:
    async def main() -> None:
        driver = GpsDriver(str(tmp_path / "nope"), 9600, backoff_initial_s=0.01, backoff_max_s=0.02)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run())
            async with asyncio.timeout(5.0):
                await driver.wait_for_health(Health.LOST)
            task.cancel()
        assert "cannot open" in driver.health_reason

    asyncio.run(main())


def test_a_slow_receiver_trickling_bytes_still_gives_whole_fixes(tmp_path: Path) -> None:
    async def body(driver: GpsDriver, device: PtyDevice) -> None:
        for byte in RMC + GGA + gga_at("132820.70"):  # one byte per read, as at a very low baud
            device.write(bytes([byte]))
            await asyncio.sleep(0.0005)
        first, second = await next_fix(driver), await next_fix(driver)
        assert first.utc_s == pytest.approx(1584538099.6)
        assert second.utc_s == pytest.approx(1584538100.7)
        assert driver.stats.rejects == 0

    run_with_device(tmp_path, body)


def test_a_busy_port_is_lost_until_it_is_free(tmp_path: Path) -> None:
    """Another program holds the port (exclusive lock): lost with the reason, then connected."""
    import serial

    device = PtyDevice(tmp_path / "gps0")
    holder = serial.serial_for_url(str(device.path), exclusive=True, timeout=0)

    async def main() -> None:
        driver = GpsDriver(str(device.path), backoff_initial_s=0.02, backoff_max_s=0.05)
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            async with asyncio.timeout(5.0):
                await driver.wait_for_health(Health.LOST)
            assert "exclusively lock" in driver.health_reason
            assert not started.is_set()
            holder.close()  # the other program lets go
            async with asyncio.timeout(5.0):
                await started.wait()
            device.write(RMC + GGA)
            fix = await next_fix(driver)
            assert fix.quality == FixQuality.DGPS
            assert driver.stats.reconnects >= 1
            task.cancel()

    try:
        asyncio.run(main())
    finally:
        holder.close()
        device.close()


def test_registry() -> None:
    assert driver_class("nmea_gps") is GpsDriver
    with pytest.raises(InputError, match="unknown driver 'sonar'"):
        driver_class("sonar")


def test_probe_gps_prints_json_fixes(tmp_path: Path) -> None:
    """`facadebot probe gps` in a subprocess against a mock receiver streaming a real log."""
    import json
    import subprocess
    import sys
    import threading

    from .conftest import require_data

    log = require_data("logs", "nmea", "mt3339.log")
    lines = [
        line for line in log.read_bytes().splitlines(keepends=True) if not line.startswith(b"#")
    ]
    device = PtyDevice(tmp_path / "gps0")
    stop = threading.Event()

    def stream() -> None:
        while not stop.is_set():
            for line in lines:
                if stop.is_set():
                    return
                try:
                    device.write(line)
                except BlockingIOError:  # nobody reads yet: the pty's buffer is full
                    stop.wait(0.01)
                except OSError:
                    return
                stop.wait(0.002)

    writer = threading.Thread(target=stream, daemon=True)
    try:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "facadebot.cli",
                "probe",
                "gps",
                "--port",
                str(device.path),
                "--json",
                "--count",
                "3",
                "--timeout",
                "10",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        writer.start()
        out, err = proc.communicate(timeout=60)
    finally:
        stop.set()
        device.close()
    assert proc.returncode == 0, err
    records = [json.loads(line) for line in out.splitlines()]
    assert len(records) == 3
    assert all(
        r["type"] == "gps_fix"
        and {"time", "lat", "lon", "alt_m", "quality", "mode", "hdop"} <= set(r)
        for r in records
    )
    assert any(r["time"] is not None and r["time"].endswith("Z") for r in records)


def test_probe_gps_fails_when_the_device_never_answers(tmp_path: Path) -> None:
    import subprocess
    import sys

    device = PtyDevice(tmp_path / "gps0")
    try:
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "facadebot.cli",
                "probe",
                "gps",
                "--port",
                str(device.path),
                "--timeout",
                "0.5",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        device.close()
    assert proc.returncode == 1
    assert "no answer from" in proc.stderr


def test_drivers_are_built_from_the_robot_config(tmp_path: Path) -> None:
    """config/robot.toml's [devices] sections reach the drivers' settings."""
    from facadebot.config import RobotConfig, load_config
    from facadebot.drivers.factory import drivers_from_config

    root = Path(__file__).resolve().parents[1]
    cfg = load_config(root / "config" / "robot.toml")
    assert isinstance(cfg, RobotConfig)
    drivers = drivers_from_config(cfg.devices)
    assert drivers.gps.port == cfg.devices.gps.port
    assert drivers.ptz.pan_counts_per_deg == cfg.devices.ptz.pan_counts_per_deg
    assert drivers.esc.channel == cfg.devices.can.channel
    assert drivers.esc.period_s == 1.0 / cfg.devices.can.command_rate_hz
    assert drivers.imu.url == cfg.devices.imu.url
    assert drivers.camera.source == cfg.devices.video.source
    assert drivers.camera.read_timeout_s == cfg.devices.video.read_timeout_s
    assert drivers.gps.timeout_s == cfg.devices.gps.timeout_s
    assert drivers.ptz.move_timeout_s == cfg.devices.ptz.move_timeout_s
    assert drivers.esc.node_timeout_s == cfg.devices.can.node_timeout_s
    assert drivers.imu.timeout_s == cfg.devices.imu.timeout_s
    # A key of the section that no constructor takes would be a TypeError here.
    assert GpsDriver.from_config(cfg.devices.gps, timeout_s=9.0).timeout_s == 9.0
    assert len({type(d) for d in drivers.all()}) == 5
