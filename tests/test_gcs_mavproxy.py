"""MAVProxy, the real ground station, against the link: started as a subprocess listening
on loopback UDP (the link sends to it, as the robot's default ``udpout:…:14550`` does), and
scripted through its stdin as ../shared/research/gcs.md measured (commands sent once the
vehicle is seen; end of input quits). Asserted from what MAVProxy prints and from the calls
the vehicle recorded."""

from __future__ import annotations

import asyncio
import importlib.util
import os
import re
import socket
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from facadebot.config.schema import GcsSection
from facadebot.runtime.gcs import CommandKind, GcsLink, Mode, VehicleCommand

from .gcs_support import RecordingVehicle, expected_items

MAVPROXY = importlib.util.find_spec("MAVProxy") is not None
MODULES = (
    "log,signing,wp,rally,fence,ftp,param,relay,tuneopt,arm,mode,calibration,rc,auxopt,misc,"
    "cmdlong,battery,output,adsb,layout"
)
"""MAVProxy 1.8.75's default modules less ``terrain``, which looks up terrain.ardupilot.org
at start (a DNS query off this machine, seen with strace)."""
WAYPOINT_LINE = re.compile(r"^(?:\S+> )?(\d+) (\d+) (-?\d+\.\d+) (-?\d+\.\d+) (-?\d+\.\d+) p1=")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class MavProxy:
    """MAVProxy's output, line by line, with a cursor: :meth:`expect` finds the next line
    (after the previous match) that matches."""

    @classmethod
    async def start(cls, port: int, home: Path) -> MavProxy:
        """MAVProxy listening on loopback UDP ``port``, run in ``home`` (and with it as HOME:
        no ~/.mavproxy of the user's), its output read through :meth:`pump`."""
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{port}",
            f"--default-modules={MODULES}",
            cwd=home,
            env={**os.environ, "HOME": str(home)},
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
        )
        return cls(proc)

    def __init__(self, proc: asyncio.subprocess.Process) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self.cursor = 0
        self.more = asyncio.Event()

    async def pump(self) -> None:
        assert self.proc.stdout is not None
        while line := await self.proc.stdout.readline():
            self.lines.append(line.decode(errors="replace").rstrip())
            self.more.set()

    async def expect(self, pattern: str, within_s: float = 15.0) -> re.Match[str]:
        regex = re.compile(pattern)
        async with asyncio.timeout(within_s):
            while True:
                for k in range(self.cursor, len(self.lines)):
                    found = regex.search(self.lines[k])
                    if found:
                        self.cursor = k + 1
                        return found
                self.more.clear()
                await self.more.wait()

    async def send(self, command: str) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(command.encode() + b"\n")
        await self.proc.stdin.drain()


@pytest.mark.skipif(not MAVPROXY and not os.environ.get("CI"), reason="MAVProxy not installed")
def test_mavproxy_sees_a_rover_lists_the_waypoints_and_switches_the_mode(tmp_path: Path) -> None:
    port = free_udp_port()
    vehicle = RecordingVehicle()

    async def body() -> None:
        link = GcsLink(GcsSection(url=f"udpout:127.0.0.1:{port}"), vehicle)
        mavproxy = await MavProxy.start(port, tmp_path)
        proc = mavproxy.proc
        try:
            async with asyncio.TaskGroup() as tg:
                task = tg.create_task(link.run())
                tg.create_task(mavproxy.pump())
                await mavproxy.expect(r"Detected vehicle 1:1")
                # custom mode 4 read with Rover's table (a copter's 4 would be GUIDED)
                await mavproxy.expect(r"Mode HOLD")
                await mavproxy.send("status HEARTBEAT")
                await mavproxy.expect(r"HEARTBEAT \{type : 10, autopilot : 0")

                await mavproxy.send("wp list")
                count = await mavproxy.expect(r"Requesting (\d+) waypoints")
                start = mavproxy.cursor
                await mavproxy.expect(r"Saved (\d+) waypoints")
                listed = [
                    found.groups()
                    for line in mavproxy.lines[start : mavproxy.cursor]
                    if (found := WAYPOINT_LINE.match(line))
                ]
                expected = expected_items(vehicle)
                assert int(count.group(1)) == len(expected)
                assert [int(c) for c, *_ in listed] == [c for c, _, _ in expected]
                for (_, _, lat, lon, _), (_, lat_e7, lon_e7) in zip(listed, expected, strict=True):
                    assert round(float(lat) * 1e7) == lat_e7
                    assert round(float(lon) * 1e7) == lon_e7

                await mavproxy.send("arm throttle")
                await mavproxy.expect(r"COMPONENT_ARM_DISARM: ACCEPTED")
                await mavproxy.send("mode AUTO")
                await mavproxy.expect(r"Mode AUTO")
                await mavproxy.send("mode HOLD")
                await mavproxy.expect(r"DO_SET_MODE: ACCEPTED")
                await mavproxy.expect(r"Mode HOLD")
                assert proc.stdin is not None
                proc.stdin.close()  # end of input: MAVProxy quits
                async with asyncio.timeout(15.0):
                    await proc.wait()
                task.cancel()
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()

    asyncio.run(body())
    source = (255, 230)  # MAVProxy's system and component ids
    commands = [c for c in vehicle.calls if isinstance(c, VehicleCommand)]
    assert commands == [
        VehicleCommand(CommandKind.ARM, source=source),
        VehicleCommand(CommandKind.SET_MODE, Mode.AUTO, source=source),
        VehicleCommand(CommandKind.SET_MODE, Mode.HOLD, source=source),
    ]


@pytest.mark.skipif(not MAVPROXY and not os.environ.get("CI"), reason="MAVProxy not installed")
def test_mavproxy_against_the_daemon_on_the_simulator_lists_its_route_and_drives_it(
    tmp_path: Path,
) -> None:
    """MAVProxy against the whole daemon as its own process (``[scan] start = "operator"``)
    on the simulated truck, watching the CAN bus: it detects a rover in HOLD, arms once the
    daemon is ready, downloads the planned route (home — where it was armed: before, item 0
    stayed at 0°, 0° — and the guards, each followed by its camera actions, every point on
    the site), AUTO drives the truck and HOLD stops it."""
    import time

    from .onboard_harness import CanTap, operator_robot_config, start_daemon, start_sim, wait_for

    port = free_udp_port()
    sim = start_sim(tmp_path / "sim", bus=2)
    robot = operator_robot_config(sim, tmp_path / "robot.toml", port)
    tap = CanTap(sim.devices["can"]["channel"], sim.devices["can"]["port"])
    origin = (sim.devices["world"]["origin_lat_deg"], sim.devices["world"]["origin_lon_deg"])
    daemon = start_daemon(robot, tmp_path / "onboard.log")

    async def until(check: Callable[[], object], within_s: float, what: str) -> None:
        """The harness's wait on the CAN tap (a thread's record) off the loop, while
        MAVProxy's output is still read."""
        await asyncio.to_thread(wait_for, check, within_s, what)

    async def body() -> list[tuple[str, ...]]:
        mavproxy = await MavProxy.start(port, tmp_path)
        proc = mavproxy.proc
        pump = asyncio.create_task(mavproxy.pump())
        try:
            await mavproxy.expect(r"Detected vehicle 1:1", within_s=60)
            await mavproxy.expect(r"Mode HOLD")
            # Arming is refused until every input is ready (the first fix); MAVProxy says so.
            async with asyncio.timeout(60):
                while True:
                    await mavproxy.send("arm throttle")
                    found = await mavproxy.expect(r"COMPONENT_ARM_DISARM: (\w+)")
                    if found.group(1) == "ACCEPTED":
                        break
                    await asyncio.sleep(1.0)  # the daemon's readiness, seen by asking again
            await mavproxy.send("wp list")
            await mavproxy.expect(r"Requesting (\d+) waypoints", within_s=30)
            start = mavproxy.cursor
            await mavproxy.expect(r"Saved (\d+) waypoints", within_s=30)
            listed = [
                item.groups()
                for line in mavproxy.lines[start : mavproxy.cursor]
                if (item := WAYPOINT_LINE.match(line))
            ]
            t_auto = time.monotonic_ns()
            await mavproxy.send("mode AUTO")
            await mavproxy.expect(r"Mode AUTO")
            await until(lambda: tap.driving_since(t_auto), 60, "throttle on the bus in AUTO")
            t_hold = time.monotonic_ns()
            await mavproxy.send("mode HOLD")
            await mavproxy.expect(r"DO_SET_MODE: ACCEPTED")
            await until(lambda: tap.first_neutral_after(t_hold), 2, "neutral in HOLD")
            assert proc.stdin is not None
            proc.stdin.close()
            async with asyncio.timeout(15.0):
                await proc.wait()
            return listed
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
            pump.cancel()

    try:
        listed = asyncio.run(body())
    finally:
        daemon.stop()
        tap.close()
        sim.stop()
    commands = [int(c) for c, *_ in listed]  # MAVProxy prints command, frame, lat, lon, alt
    assert commands[0] == 16  # home, as NAV_WAYPOINT
    guards = [k for k, c in enumerate(commands) if c == 16][1:]
    assert guards, listed
    for k in guards:  # each guard is followed by where to look and the capture
        assert commands[k + 1] in (195, 1000), listed  # DO_SET_ROI_LOCATION / GIMBAL PITCHYAW
    assert 2000 in commands  # IMAGE_START_CAPTURE
    for c, _, lat, lon, _ in listed:
        if int(c) in (16, 195):  # every waypoint and ROI within a few hundred m of the site
            assert abs(float(lat) - origin[0]) < 0.005, listed
            assert abs(float(lon) - origin[1]) < 0.005, listed
