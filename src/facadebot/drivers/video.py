"""Video capture: a V4L2 device or a stream URL through cv2.VideoCapture, or a simulated source.

``VideoCapture.read`` blocks, so each grab runs in a worker thread (``asyncio.to_thread``);
the event loop never waits on the device. A source that cannot be opened, or that stops
giving frames for ``timeout_s``, is *lost* and reopened with backoff (a USB camera replugged,
a stream that dropped). Frames carry our monotonic time, a sequence number and the source's
own timestamp where it has one.

:class:`SimulatedCamera` serves pre-rendered frames (from :mod:`facadebot.sim.sequence`) through
the same driver interface, for the simulator.
"""

from __future__ import annotations

import asyncio
from collections.abc import Sequence
from typing import Any

from facadebot.messages import CameraFrame

from .base import Driver, LinkError


class CameraDriver(Driver):
    name = "camera"

    def __init__(self, source: str | int = "/dev/video0", **kw: Any) -> None:
        kw.setdefault("queue_size", 4)  # frames are big: keep only the newest few
        super().__init__(**kw)
        self.source = source
        self._cap: Any = None
        self.index = 0

    async def open(self) -> None:
        import cv2

        src: Any = (
            int(self.source)
            if isinstance(self.source, str) and self.source.isdigit()
            else self.source
        )
        cap = await asyncio.to_thread(cv2.VideoCapture, src)
        if not cap.isOpened():
            cap.release()
            raise LinkError(f"{self.source}: cannot open the video source")
        self._cap = cap

    async def read_some(self) -> Any:
        if self._cap is None:
            raise LinkError(f"{self.source}: not open")
        try:
            async with asyncio.timeout(self.timeout_s):
                ok, image = await asyncio.to_thread(self._cap.read)
        except TimeoutError as err:
            raise LinkError(f"{self.source}: no frame for {self.timeout_s:g} s") from err
        if not ok or image is None:
            raise LinkError(f"{self.source}: the source stopped giving frames")
        return image

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def decode(self, data: Any) -> None:
        import cv2

        pos = self._cap.get(cv2.CAP_PROP_POS_MSEC) if self._cap is not None else 0.0
        self.publish(CameraFrame(self.clock(), self.index, data, float(pos) if pos else None))
        self.index += 1
        self.accepted()


class SimulatedCamera(Driver):
    """Frames from a list (a rendered sequence), at a fixed rate, through the driver interface."""

    name = "camera"

    def __init__(
        self, frames: Sequence[Any], rate_hz: float = 10.0, *, loop_frames: bool = False, **kw: Any
    ) -> None:
        kw.setdefault("queue_size", 4)
        super().__init__(**kw)
        self.frames = list(frames)
        self.period_s = 1.0 / rate_hz
        self.loop_frames = loop_frames
        self.index = 0

    async def open(self) -> None:
        if not self.frames:
            raise LinkError("the simulated camera has no frames")

    async def read_some(self) -> Any:
        if self.index >= len(self.frames):
            if not self.loop_frames:
                await (
                    asyncio.Event().wait()
                )  # the sequence is over: wait, like a camera with no new frame
            self.index = 0
        await asyncio.sleep(self.period_s)  # the simulated frame period
        return self.frames[self.index]

    def close(self) -> None:
        return None

    def decode(self, data: Any) -> None:
        self.publish(
            CameraFrame(self.clock(), self.index, data, self.index * self.period_s * 1000.0)
        )
        self.index += 1
        self.accepted()
