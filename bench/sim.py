"""Benchmark: the simulator's renderer and the simulator process with every device streaming.

- **Renderer**: frames per second (wall) and CPU ms per frame at 640 × 480 for views of the
  sample campus's target from its default start, panning around — the ``clean`` scene (walls
  and ground only) as the baseline, then ``nominal`` (trees, signs, cars) and ``person``
  (people walking) — rendering alone, then with the camera effects and the JPEG encoding the
  stream adds. OpenCV at one thread, as on a loaded machine.
- **Simulator process**: ``facadebot sim devices`` as a subprocess with the production drivers
  reading every device from this process (GPS on its pty, ESC driver streaming 50 Hz commands
  on the CAN bus, IMU driver with its 50 Hz streams, PTZ driver, camera driver on the MJPEG
  stream); its CPU share (utime + stime from /proc over a window at steady state), the
  real-time factor it achieved (simulated seconds per wall second, from its truth), frames,
  fixes and IMU messages per second as received here.

Run: ``make bench`` (or ``python bench/sim.py``); ``python bench/sim.py --quick`` takes a few
seconds (fewer frames, a shorter window) so that CI proves it runs.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facadebot.camera_geometry import Intrinsics, camera_pose
from facadebot.config import SimConfig
from facadebot.drivers.esc import EscDriver
from facadebot.drivers.gps import GpsDriver
from facadebot.drivers.imu import ImuDriver
from facadebot.drivers.ptz import PtzDriver
from facadebot.drivers.video import CameraDriver
from facadebot.sim.control import request
from facadebot.sim.launch import launch
from facadebot.sim.render import CameraEffects, Renderer
from facadebot.sim.scenarios import SCENARIOS
from facadebot.sim.scene import SceneParams, build_scene
from facadebot.sim.site import default_start, sim_world
from facadebot.world import facade_walls

CAN_GROUP = "239.74.250.3"
"""Not one of the test suite's groups: a benchmark may run beside the tests."""


def table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join(
        ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        + ["| " + " | ".join(r) + " |" for r in rows]
    )


def renderer_rows(frames: int) -> list[list[str]]:
    cv2.setNumThreads(1)
    world = sim_world(None, SimConfig().world)
    start = default_start(world, facade_walls(world))
    k = Intrinsics.from_fov(60.0, 46.8, 640, 480)
    pans = np.radians(np.linspace(-100.0, 100.0, frames))
    rows = []
    for name in ("clean", "nominal", "person"):
        scene = build_scene(world, SCENARIOS[name], SceneParams(0), keep_clear=(start[:2],))
        renderer, effects = Renderer(scene), CameraEffects(seed=0)
        poses = [
            camera_pose(*start, float(p), math.radians(10.0), mount_height_m=0.5) for p in pans
        ]
        renderer.render(poses[0], k)  # warm the sky cache
        for label, stream in (("render", False), ("render + effects + JPEG", True)):
            t0, c0 = time.perf_counter(), time.process_time()
            for i, pose in enumerate(poses):
                image = renderer.render(pose, k, 0.1 * i).image
                if stream:
                    image = effects.apply(image, 0.1 * i)
                    cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            rows.append([name, label, f"{frames / wall:.1f}", f"{1000 * cpu / frames:.1f}"])
    return rows


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def process_rows(window_s: float) -> list[list[str]]:
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "sim.toml"
        config.write_text(f'[sim]\ncan_channel = "{CAN_GROUP}"\nscenario = "person"\n')
        process = launch(Path(tmp) / "out", "--config", str(config), timeout_s=120.0)
        try:
            rows = asyncio.run(_measure(process.proc.pid, process.devices, window_s))
        finally:
            summary = process.stop()
        rate = summary["frames"] / summary["t_s"]
        rows.append(
            [
                "frames rendered/s over the whole run (skipped periods)",
                f"{rate:.1f} ({summary['frames_skipped']})",
            ]
        )
        rows.append(
            [
                "render + effects + JPEG per frame, wall (in the simulator)",
                f"{summary['render_ms']:.1f} ms",
            ]
        )
        return rows


async def _measure(pid: int, d: dict[str, Any], window_s: float) -> list[list[str]]:
    gps = GpsDriver(d["gps"]["port"])
    esc = EscDriver(interface="udp_multicast", channel=d["can"]["channel"])
    imu = ImuDriver(d["imu"]["url"])
    ptz = PtzDriver(d["ptz"]["port"])
    camera = CameraDriver(d["video"]["url"])
    drivers = [gps, esc, imu, ptz, camera]
    sock = Path(d["control"]["socket"])

    def drain() -> list[int]:
        counts = []
        for drv in drivers:
            n = 0
            while not drv.queue.empty():
                drv.queue.get_nowait()
                n += 1
            counts.append(n)
        return counts

    async with asyncio.TaskGroup() as tg:
        tasks = [tg.create_task(drv.run()) for drv in drivers]
        esc.set(0.2, 0.3)  # a slow circle: the truck, its GPS and its camera all change
        await asyncio.sleep(3.0)  # steady state: every stream requested and flowing
        drain()
        received = np.zeros(len(drivers))
        s0, w0, c0 = request(sock, {"state": True})["state"], time.monotonic(), _cpu_s(pid)
        end = w0 + window_s
        while time.monotonic() < end:
            await asyncio.sleep(0.05)
            received += drain()
        s1, w1, c1 = request(sock, {"state": True})["state"], time.monotonic(), _cpu_s(pid)
        esc.neutral()
        for t in tasks:
            t.cancel()
    wall = w1 - w0
    sim_s = s1["t_s"] - s0["t_s"]
    per_s = received / wall
    return [
        ["simulator CPU (one core = 100 %)", f"{100 * (c1 - c0) / wall:.0f} %"],
        ["real-time factor (simulated s per wall s)", f"{sim_s / wall:.3f}"],
        ["camera frames/s received (MJPEG, 640 × 480)", f"{per_s[4]:.1f}"],
        ["GPS fixes/s received", f"{per_s[0]:.1f}"],
        ["IMU messages/s received (attitude, rate, compass)", f"{per_s[2]:.0f}"],
        ["esc.Status/s received", f"{per_s[1]:.1f}"],
        ["window", f"{wall:.1f} s"],
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few frames and a 3 s window (CI)")
    args = parser.parse_args()
    frames, window = (8, 3.0) if args.quick else (48, 20.0)
    print(f"## Renderer at 640 × 480 ({frames} frames per row, OpenCV on one thread)\n")
    print(table(["scene", "what", "frames/s", "CPU ms per frame"], renderer_rows(frames)))
    print(
        f"\n## `facadebot sim devices` with every device read by its driver ({window:g} s window)\n"
    )
    print(table(["measure", "value"], process_rows(window)))


if __name__ == "__main__":
    main()
