"""The camera driver on a real video file, and the simulated camera."""

from __future__ import annotations

import asyncio
import itertools
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from facadebot.drivers.base import Health
from facadebot.drivers.mock.mjpeg_server import MjpegServer
from facadebot.drivers.video import CameraDriver, SimulatedCamera
from facadebot.messages import CameraFrame
from facadebot.sim.sequence import SequenceSpec, render_sequence

from .polling import until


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


# --------------------------------------------------------------------------- MJPEG over HTTP


def marker(k: int) -> np.ndarray:
    """Frame ``k`` (k < 50) as a flat grey 5k: it survives JPEG, and reads back by its mean."""
    return np.full((120, 160, 3), 5 * k, np.uint8)


def marker_of(frame: CameraFrame) -> int:
    return round(float(frame.image.mean()) / 5.0)


async def push_until(server: MjpegServer, k: int, done: Callable[[], bool]) -> None:
    """Push frame ``k`` every 20 ms until ``done()`` (FFMPEG probes frames while it opens)."""
    while not done():
        server.push(marker(k))
        await asyncio.sleep(0.02)


def test_a_stream_is_drained_continuously_and_the_newest_frame_kept() -> None:
    """Nobody reads the queue while 40 frames stream by: the driver still takes every one as
    it comes (no lag builds), keeps the newest few (the older ones dropped and counted), and
    ``latest`` is the last frame sent."""

    async def main() -> None:
        with MjpegServer() as server:
            driver = CameraDriver(server.url, read_timeout_s=2.0)
            started, opened = asyncio.Event(), asyncio.Event()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(push_until(server, 0, opened.is_set))
                task = tg.create_task(driver.run(started))
                async with asyncio.timeout(10.0):
                    await started.wait()
                opened.set()
                for k in range(1, 41):
                    server.push(marker(k))
                    await asyncio.sleep(0.01)
                async with asyncio.timeout(10.0):
                    while driver.latest is None or marker_of(driver.latest) != 40:
                        await driver.next_frame()
                queued = [driver.queue.get_nowait() for _ in range(driver.queue.qsize())]
                task.cancel()
        assert driver.health == Health.OK
        assert len(queued) == 4  # queue_size: the newest few
        assert [marker_of(f) for f in queued][-1] == 40
        assert [f.index for f in queued] == list(range(queued[0].index, queued[0].index + 4))
        assert driver.stats.dropped >= 30
        assert driver.stats.reconnects == 0

    asyncio.run(main())


def test_a_frozen_stream_is_ended_by_the_ffmpeg_read_timeout() -> None:
    """The server stays connected but sends nothing: FFMPEG's read timeout (0.3 s here, passed
    as an open parameter) returns the read, long before the driver's own 5 s guard; when frames
    flow again the driver reopens and is ok."""

    async def main() -> None:
        with MjpegServer() as server:
            driver = CameraDriver(
                server.url,
                timeout_s=5.0,
                open_timeout_s=1.0,
                read_timeout_s=0.3,
                backoff_initial_s=0.05,
                backoff_max_s=0.2,
            )
            started, frozen = asyncio.Event(), asyncio.Event()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(push_until(server, 1, frozen.is_set))
                task = tg.create_task(driver.run(started))
                async with asyncio.timeout(10.0):
                    await started.wait()
                    await driver.next_frame()
                frozen.set()
                async with asyncio.timeout(4.0):  # within the driver's guard: FFMPEG returned
                    await driver.wait_for_health(Health.LOST)
                assert driver.health_reason.endswith("the source stopped giving frames")
                tg.create_task(push_until(server, 2, task.done))
                async with asyncio.timeout(10.0):
                    await driver.wait_for_health(Health.OK)
                    frame = await driver.next_frame()
                assert marker_of(frame) == 2
                task.cancel()

    asyncio.run(main())


def test_a_read_that_outlasts_the_timeout_is_not_released_under() -> None:
    """The driver gives up on a read after its 0.3 s guard while FFMPEG's read (1.5 s timeout)
    still runs in the camera thread: the capture is released only after that read returned,
    and the source is not reopened before — then the stream is back."""

    async def main() -> None:
        with MjpegServer() as server:
            driver = CameraDriver(
                server.url,
                timeout_s=0.3,
                open_timeout_s=1.0,
                read_timeout_s=1.5,
                backoff_initial_s=0.02,
                backoff_max_s=0.05,
            )
            started, frozen = asyncio.Event(), asyncio.Event()
            async with asyncio.TaskGroup() as tg:
                tg.create_task(push_until(server, 1, frozen.is_set))
                task = tg.create_task(driver.run(started))
                async with asyncio.timeout(10.0):
                    await started.wait()
                    await driver.next_frame()
                frozen.set()
                async with asyncio.timeout(5.0):
                    await driver.wait_for_health(Health.LOST)
                    assert driver.health_reason.endswith("no frame for 0.3 s")
                # The reopen is refused while that read runs.
                await until(lambda: "the last read has not returned yet" in driver.health_reason)
                tg.create_task(push_until(server, 2, task.done))
                async with asyncio.timeout(10.0):
                    await driver.wait_for_health(Health.OK)
                    frame = await driver.next_frame()
                assert marker_of(frame) == 2
                assert driver.stats.reconnects >= 2
                task.cancel()

    asyncio.run(main())


def start_mjpeg_process(port: int = 0) -> tuple[subprocess.Popen[str], str]:
    """The mock camera as its own process; its URL is the line it prints once it listens."""
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "facadebot.drivers.mock.mjpeg_server"),
            *("--port", str(port), "--rate-hz", "25", "--size", "160x120"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    return proc, proc.stdout.readline().strip()


def test_a_killed_stream_server_is_lost_and_found_again_when_it_restarts() -> None:
    async def main() -> None:
        proc, url = await asyncio.to_thread(start_mjpeg_process)
        port = int(url.split(":")[2].split("/")[0])
        driver = CameraDriver(
            url, open_timeout_s=1.0, read_timeout_s=1.0, backoff_initial_s=0.05, backoff_max_s=0.2
        )
        try:
            started = asyncio.Event()
            async with asyncio.TaskGroup() as tg:
                task = tg.create_task(driver.run(started))
                async with asyncio.timeout(10.0):
                    await started.wait()
                    await driver.next_frame()
                assert driver.health == Health.OK
                proc.kill()  # SIGKILL: no goodbye; the kernel closes its sockets
                await asyncio.to_thread(proc.wait)
                async with asyncio.timeout(5.0):
                    await driver.wait_for_health(Health.LOST)
                proc, again = await asyncio.to_thread(start_mjpeg_process, port)
                assert again == url
                async with asyncio.timeout(10.0):
                    await driver.wait_for_health(Health.OK)
                    frame = await driver.next_frame()
                assert frame.image.shape == (120, 160, 3)
                assert driver.stats.reconnects >= 1
                task.cancel()
        finally:
            proc.kill()
            proc.wait()
        assert [h for _, h, _ in driver.health_changes][-2:] == [Health.LOST, Health.OK]

    asyncio.run(main())
