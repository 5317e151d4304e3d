"""The camera driver on a real video file, and the simulated camera."""

from __future__ import annotations

import asyncio
import itertools
from pathlib import Path

import cv2
import numpy as np

from facadebot.drivers.base import Health
from facadebot.drivers.video import CameraDriver, SimulatedCamera
from facadebot.messages import CameraFrame
from facadebot.sim.sequence import SequenceSpec, render_sequence


def write_video(path: Path, n: int = 12) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (160, 120))
    for k in range(n):
        img = np.full((120, 160, 3), 20 * k % 255, np.uint8)
        cv2.putText(img, str(k), (40, 80), cv2.FONT_HERSHEY_SIMPLEX, 2, (255, 255, 255), 3)
        writer.write(img)
    writer.release()


def test_frames_from_a_video_source(tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    write_video(video)

    async def main() -> list[CameraFrame]:
        driver = CameraDriver(str(video), queue_size=64, backoff_initial_s=0.05)
        frames: list[CameraFrame] = []
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run())
            async with asyncio.timeout(10.0):
                while len(frames) < 12:
                    frames.append(await driver.queue.get())
                await driver.wait_for_health(Health.LOST)  # the file ends: the source stopped
            task.cancel()
        assert "stopped giving frames" in driver.health_reason
        return frames

    frames = asyncio.run(main())
    assert [f.index for f in frames] == list(range(12))
    assert frames[0].image.shape == (120, 160, 3)
    assert all(b.t_ns >= a.t_ns for a, b in itertools.pairwise(frames))


def test_a_missing_source_is_lost(tmp_path: Path) -> None:
    async def main() -> str:
        driver = CameraDriver(
            str(tmp_path / "none.avi"), backoff_initial_s=0.02, backoff_max_s=0.05
        )
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run())
            async with asyncio.timeout(5.0):
                await driver.wait_for_health(Health.LOST)
            task.cancel()
        return driver.health_reason

    assert "cannot open" in asyncio.run(main())


def test_simulated_camera_serves_a_rendered_sequence() -> None:
    seq = render_sequence(SequenceSpec(n_frames=3, seed=2))

    async def main() -> list[CameraFrame]:
        cam = SimulatedCamera(seq.frames, rate_hz=200.0)
        got: list[CameraFrame] = []
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(cam.run())
            async with asyncio.timeout(5.0):
                while len(got) < 3:
                    got.append(await cam.queue.get())
            task.cancel()
        return got

    got = asyncio.run(main())
    assert [f.index for f in got] == [0, 1, 2]
    assert np.array_equal(got[1].image, seq.frames[1])
