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
        env = {**os.environ, "HOME": str(tmp_path)}  # no ~/.mavproxy of the user's
        proc = await asyncio.create_subprocess_exec(
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=udpin:127.0.0.1:{port}",
            f"--default-modules={MODULES}",
            cwd=tmp_path,
            env=env,
            stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE,
            stderr=asyncio.subprocess.STDOUT,
        )
        mavproxy = MavProxy(proc)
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
