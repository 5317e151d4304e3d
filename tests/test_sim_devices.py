"""`facadebot sim devices` as a process, with the production drivers on its devices: the GPS
pty, the PTZ pty, the udp_multicast CAN bus, the MAVLink board, the MJPEG stream, the control
socket, the truth log and the robot config it writes."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import os
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from facadebot.camera_geometry import Intrinsics, camera_pose
from facadebot.config import RobotConfig, SimConfig, load_config
from facadebot.drivers.base import Health
from facadebot.drivers.esc import EscDriver
from facadebot.drivers.gps import GpsDriver
from facadebot.drivers.imu import ImuDriver
from facadebot.drivers.ptz import PtzDriver
from facadebot.errors import GiveUpError, InputError
from facadebot.messages import Attitude, GpsFix
from facadebot.sim.devices import can_bus_lock_path, free_can_port, lock_can_bus
from facadebot.sim.launch import SimProcess, launch
from facadebot.sim.render import Renderer
from facadebot.sim.scenarios import SCENARIOS
from facadebot.sim.scene import SceneParams, build_scene
from facadebot.sim.site import sim_world
from facadebot.world import LocalFrame

from .host_traffic import TEST_CAN_GROUPS, TEST_CAN_PORTS
from .polling import until

SIM_TOML = f"""
[camera]
fov_h_deg = 60.0
fov_v_deg = 46.8

[sim]
scenario = "nominal"
seed = 3
can_channel = "{TEST_CAN_GROUPS[1]}"
can_port = {TEST_CAN_PORTS[1]}
texture_m_per_px = 0.05
context_texture_m_per_px = 0.2
gps_noise_m = 0.03
gps_bias_sigma_m = 0.0
gps_multipath_max_m = 0.0
camera_noise_sigma = 0.0
illumination_sigma = 0.0
"""


@dataclass
class Sim:
    process: SimProcess
    config: Path

    @property
    def devices(self) -> dict[str, Any]:
        return self.process.devices

    @property
    def out(self) -> Path:
        return self.process.out

    def control(self, obj: dict[str, Any]) -> dict[str, Any]:
        return self.process.control(obj)

    def state(self) -> dict[str, Any]:
        return self.process.state()


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Sim]:
    folder = tmp_path_factory.mktemp("sim")
    config = folder / "sim.toml"
    config.write_text(SIM_TOML)
    process = launch(folder / "out", "--config", str(config))
    try:
        yield Sim(process, config)
    finally:
        summary = process.stop()
    assert summary["steps"] > 0
    assert summary["frames"] > 0
    # Clean shutdown: the ptys and the control socket are gone.
    for name in ("gps", "ptz", "control.sock"):
        assert not os.path.lexists(folder / "out" / name)


def test_a_second_simulator_on_the_same_can_bus_is_refused(sim: Sim, tmp_path: Path) -> None:
    """Two simulators on one udp_multicast bus each hear the other's daemon (equal node
    ids): each truck obeyed both — found when two missions ran at once. The second is
    refused, naming the bus and the holder; a mission finds a free one."""
    with pytest.raises(GiveUpError, match=r"CAN bus .* is in use by another simulator") as err:
        launch(tmp_path / "out", "--config", str(sim.config), timeout_s=30)
    assert f"pid {sim.process.proc.pid}" in str(err.value)
    assert free_can_port(TEST_CAN_GROUPS[1], TEST_CAN_PORTS[1]) > TEST_CAN_PORTS[1]
    with lock_can_bus(TEST_CAN_GROUPS[2], TEST_CAN_PORTS[2]):
        assert free_can_port(TEST_CAN_GROUPS[2], TEST_CAN_PORTS[2]) == TEST_CAN_PORTS[2] + 1
    assert free_can_port(TEST_CAN_GROUPS[2], TEST_CAN_PORTS[2]) == TEST_CAN_PORTS[2]


def test_the_can_bus_lock_is_exclusive_and_leaves_no_file_behind(tmp_path: Path) -> None:
    """Held: the file names our pid and a second hold is refused. Released: the file is gone
    (it lived in the shared temporary folder, one per port a mission tried). A file a crashed
    simulator left, unlocked, is taken over. A holder that locked a file the path no longer
    names (its previous holder removed it meanwhile) locks the path's new file instead."""
    from facadebot.sim import devices

    bus = (TEST_CAN_GROUPS[2], TEST_CAN_PORTS[2])
    path = can_bus_lock_path(*bus)
    path.unlink(missing_ok=True)
    with lock_can_bus(*bus):
        assert path.read_text().strip() == str(os.getpid())
        busy = f"in use by another simulator.*pid {os.getpid()}"
        with pytest.raises(InputError, match=busy), lock_can_bus(*bus):
            pass
    assert not path.exists()
    path.write_text("12345\n")  # left by a simulator that died: no one holds its lock
    with lock_can_bus(*bus):
        assert path.read_text().strip() == str(os.getpid())
    assert not path.exists()
    # The race: the first file we lock is one its holder removed after we opened it.
    stale = tmp_path / "stale.lock"
    stale.write_text("")
    opened: list[Path] = []
    real_open = Path.open

    def opening(self: Path, *args, **kwargs):  # type: ignore[no-untyped-def]
        opened.append(self)
        if self == path and len(opened) == 1:
            return real_open(stale, *args, **kwargs)  # the path named it when we opened it
        return real_open(self, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Path, "open", opening)
        with devices.lock_can_bus(*bus):
            assert opened == [path, path]  # opened again once the first file proved stale
            assert path.read_text().strip() == str(os.getpid())
    assert stale.read_text() == ""  # nothing written to the file that was gone


def test_the_manifest_and_robot_config_point_at_the_running_devices(sim: Sim) -> None:
    d = sim.devices
    assert json.loads((sim.out / "devices.json").read_text()) == d
    assert Path(d["gps"]["port"]).resolve().name.isdigit()  # /dev/pts/N
    assert d["imu"]["url"].startswith("udpin:127.0.0.1:")
    assert d["video"]["url"].startswith("http://127.0.0.1:")
    check = subprocess.run(
        [sys.executable, "-m", "facadebot.cli", "config", "check", d["robot_config"], "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert check.returncode == 0, check.stdout + check.stderr
    robot = load_config(Path(d["robot_config"]))
    assert isinstance(robot, RobotConfig)
    assert str(robot.devices.gps.port) == d["gps"]["port"]
    assert robot.devices.ptz.port == d["ptz"]["port"]
    assert robot.devices.can.interface == "udp_multicast"
    assert robot.devices.can.hop_limit == 0
    assert robot.devices.can.channel == TEST_CAN_GROUPS[1]
    assert robot.devices.can.port == TEST_CAN_PORTS[1]
    assert robot.devices.imu.url == d["imu"]["url"]
    assert robot.devices.video.source == d["video"]["url"]
    assert robot.world.origin_lat_deg == d["world"]["origin_lat_deg"]
    assert Path(robot.world.footprints).is_relative_to(sim.out)
    assert Path(robot.spool.dir).is_relative_to(sim.out)
    world = sim_world(Path(robot.world.footprints), robot.world)
    assert world.target.name == "Hall A"
    assert world.frame.origin_lat_deg == d["world"]["origin_lat_deg"]


def test_throttle_on_the_esc_moves_the_truck_and_the_gps_fixes_follow(sim: Sim) -> None:
    d = sim.devices
    frame = LocalFrame(d["world"]["origin_lat_deg"], d["world"]["origin_lon_deg"])

    def local(fix: GpsFix) -> np.ndarray:
        x, y = frame.from_wgs84(fix.lon_deg, fix.lat_deg)
        return np.array([float(x), float(y)])

    async def main() -> tuple[np.ndarray, np.ndarray, dict[str, Any], dict[str, Any]]:
        gps = GpsDriver(d["gps"]["port"])
        esc = EscDriver(
            interface="udp_multicast",
            channel=d["can"]["channel"],
            port=d["can"]["port"],
            node_id=100,
        )
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(gps.run()), tg.create_task(esc.run())]
            async with asyncio.timeout(10):
                await until(lambda: {20, 21} <= set(esc.nodes), timeout_s=10)
                before = local(await gps.queue.get())
                s0 = sim.state()
                esc.set(0.6, 0.0)  # 1.2 m/s ahead
                await asyncio.sleep(2.5)
                esc.neutral()
                await until(lambda: sim.state()["speed_mps"] == 0.0, timeout_s=5)
                while not gps.queue.empty():
                    gps.queue.get_nowait()
                after = local(await gps.queue.get())
                s1 = sim.state()
            for t in tasks:
                t.cancel()
        return before, after, s0, s1

    before, after, s0, s1 = asyncio.run(main())
    moved = after - before
    driven = s1["driven_m"] - s0["driven_m"]
    assert 2.0 < driven < 3.5
    assert float(np.hypot(*moved)) == pytest.approx(driven, abs=0.3)
    heading = math.degrees(math.atan2(moved[1], moved[0]))
    assert abs((heading - s0["yaw_deg"] + 180) % 360 - 180) < 8.0  # straight ahead


def test_the_ptz_driver_turns_the_head_and_the_streamed_view_turns_with_it(sim: Sim) -> None:
    d = sim.devices
    cap = cv2.VideoCapture(d["video"]["url"], cv2.CAP_FFMPEG)
    assert cap.isOpened()

    def newest(n: int = 12) -> np.ndarray:
        frame = None
        for _ in range(n):  # drain: keep the newest
            ok, frame = cap.read()
            assert ok
        return np.asarray(frame)

    async def turn(pan_deg: float, tilt_deg: float) -> None:
        ptz = PtzDriver(
            d["ptz"]["port"],
            pan_counts_per_deg=d["ptz"]["pan_counts_per_deg"],
            tilt_counts_per_deg=d["ptz"]["tilt_counts_per_deg"],
        )
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            task = tg.create_task(ptz.run(started))
            async with asyncio.timeout(15):
                await started.wait()
                await ptz.move_to(pan_deg, tilt_deg)
            task.cancel()

    try:
        asyncio.run(turn(0.0, 5.0))
        first, s_first = newest(), sim.state()
        asyncio.run(turn(-75.0, 12.0))
        second, s_second = newest(), sim.state()
    finally:
        cap.release()
    assert (s_second["pan_deg"], s_second["tilt_deg"]) == pytest.approx((-75.0, 12.0), abs=0.05)
    # The same scene rendered here at each pose: the stream shows the pose the head is at.
    config = load_config(sim.config)
    assert isinstance(config, SimConfig)
    s = config.sim
    start = (d["start"]["x_m"], d["start"]["y_m"])
    scene = build_scene(
        sim_world(None, config.world),
        SCENARIOS[s.scenario],
        SceneParams(s.seed, s.render_range_m, s.texture_m_per_px, s.context_texture_m_per_px),
        keep_clear=(start,),
    )
    renderer = Renderer(scene)
    k = Intrinsics.from_fov(
        config.camera.fov_h_deg,
        config.camera.fov_v_deg,
        config.camera.width_px,
        config.camera.height_px,
    )

    def view(st: dict[str, Any]) -> np.ndarray:
        pose = camera_pose(
            st["x_m"],
            st["y_m"],
            math.radians(st["yaw_deg"]),
            math.radians(st["pan_deg"]),
            math.radians(st["tilt_deg"]),
            mount_height_m=config.camera.mount_height_m,
        )
        return renderer.render(pose, k, st["t_s"]).image

    def ncc(a: np.ndarray, b: np.ndarray) -> float:
        x = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY).astype(float)
        y = cv2.cvtColor(b, cv2.COLOR_BGR2GRAY).astype(float)
        x, y = x - x.mean(), y - y.mean()
        return float((x * y).sum() / math.sqrt((x * x).sum() * (y * y).sum()))

    assert second.shape == (480, 640, 3)
    assert ncc(first, view(s_first)) > 0.9
    assert ncc(second, view(s_second)) > 0.9
    assert ncc(second, view(s_first)) < 0.6


def test_the_imu_driver_reads_the_yaw_the_truth_has(sim: Sim) -> None:
    async def main() -> list[float]:
        imu = ImuDriver(sim.devices["imu"]["url"])
        yaws: list[float] = []
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(imu.run())
            async with asyncio.timeout(10):
                while len(yaws) < 25:
                    msg = await imu.queue.get()
                    if isinstance(msg, Attitude) and msg.source == "imu":
                        yaws.append(math.degrees(msg.yaw_rad))
            task.cancel()
        return yaws

    yaws = asyncio.run(main())
    truth = sim.state()["yaw_deg"]
    errors = [(y - truth + 180) % 360 - 180 for y in yaws]
    assert abs(float(np.median(errors))) < 1.0


def test_faults_on_the_control_socket_change_what_the_drivers_see(sim: Sim) -> None:
    d = sim.devices

    async def main() -> None:
        gps = GpsDriver(d["gps"]["port"], backoff_max_s=0.5)
        esc = EscDriver(
            interface="udp_multicast",
            channel=d["can"]["channel"],
            port=d["can"]["port"],
            node_timeout_s=1.0,
        )
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(gps.run()), tg.create_task(esc.run())]
            async with asyncio.timeout(20):
                await until(lambda: gps.health == Health.OK and 20 in esc.nodes, timeout_s=10)
                sim.control({"fault": "gps_unplug"})
                await until(lambda: gps.health == Health.LOST, timeout_s=5)
                assert sim.state()["faults"] == ["gps_unplug"]
                sim.control({"clear": "gps_unplug"})
                await until(lambda: gps.health == Health.OK, timeout_s=5)
                sim.control({"fault": "gps_dropout", "duration_s": 1.0})
                await until(
                    lambda: not gps.queue.empty() and math.isnan(gps.queue.get_nowait().lat_deg),
                    timeout_s=5,
                )
                sim.control({"fault": "esc_silent"})
                await until(
                    lambda: esc.health == Health.LOST and "node 20" in esc.health_reason,
                    timeout_s=5,
                )
                sim.control({"clear": "all"})
                await until(lambda: esc.health == Health.OK, timeout_s=5)
                await until(lambda: "gps_dropout" not in sim.state()["faults"], timeout_s=5)
            for t in tasks:
                t.cancel()

    asyncio.run(main())
    events = [json.loads(line) for line in (sim.out / "truth.jsonl").read_text().splitlines()]
    faults = [(e["name"], e["active"]) for e in events if e.get("event") == "fault"]
    assert faults[:3] == [("gps_unplug", True), ("gps_unplug", False), ("gps_dropout", True)]
    assert ("gps_dropout", False) in faults
    assert ("esc_silent", False) in faults
    states = [e for e in events if e["type"] == "state"]
    assert len(states) > 20
    assert all(b["t_s"] > a["t_s"] for a, b in itertools.pairwise(states))
    assert {
        "x_m",
        "y_m",
        "yaw_deg",
        "speed_mps",
        "steer_deg",
        "pan_deg",
        "tilt_deg",
        "zoom",
        "faults",
        "collisions",
    } <= set(states[-1])
    # one frame line per frame served: rendered before it was sent, in order
    frames = [e for e in events if e["type"] == "frame"]
    assert len(frames) > 20
    assert all(f["mono_ns"] <= f["sent_ns"] for f in frames)
    assert all(b["sent_ns"] > a["sent_ns"] for a, b in itertools.pairwise(frames))
    assert {"x_m", "y_m", "yaw_deg", "pan_deg", "tilt_deg", "zoom", "t_s"} <= set(frames[-1])


def test_bad_arguments_are_input_errors(tmp_path: Path) -> None:
    for args, message in (
        (["--scenario", "nope"], "unknown scenario 'nope'"),
        (["--start", "1,2"], "--start: expected X,Y,YAW"),
        (["--start=0,-20,0"], "inside building sample/hall-a"),
        # The scale is the environment's, for the daemon too: not this process's alone.
        (["--speed", "2"], "sim.realtime_factor = 2 needs this process's clock at that scale"),
    ):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "facadebot.cli",
                "sim",
                "devices",
                "-o",
                str(tmp_path / "x"),
                *args,
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, proc.stderr
        assert message in proc.stderr


def test_a_relative_output_folder_gives_absolute_paths_in_the_robot_config(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``-o out/sim`` from the shell: the robot config the daemon reads from another folder
    must not name paths relative to the simulator's working directory."""
    config = tmp_path / "sim.toml"
    config.write_text(
        SIM_TOML.replace(TEST_CAN_GROUPS[1], TEST_CAN_GROUPS[2]).replace(
            str(TEST_CAN_PORTS[1]), str(TEST_CAN_PORTS[2])
        )
    )
    monkeypatch.chdir(tmp_path)
    process = launch(Path("out") / "sim", "--config", str(config))
    try:
        robot = load_config(Path(process.devices["robot_config"]))
        assert isinstance(robot, RobotConfig)
        footprints = Path(robot.world.footprints)
        assert footprints.is_absolute()
        assert footprints.is_file()
        assert footprints.is_relative_to(tmp_path / "out" / "sim")
        assert Path(robot.spool.dir).is_absolute()
    finally:
        process.stop()
