"""Video capture: a V4L2 device, a video file or a stream URL through cv2.VideoCapture, or a
simulated source.

Every OpenCV call on a capture (open, read, release) runs on the driver's own camera thread,
one at a time, so the event loop never waits on the device and a capture is never released
under a read still running: when a read outlasts ``timeout_s`` the driver reports the source
*lost* and moves on, and the release is queued behind that read on the same thread; the
source is reopened (with backoff) only once the release has run.

Stream URLs (``http://``, ``rtsp://``, …; e.g. the simulator's MJPEG over HTTP) are opened with
the FFMPEG backend and its open and read timeouts (``open_timeout_s``, ``read_timeout_s``), so
a frozen server costs seconds, not FFMPEG's default 30 s; a server that went away makes the
read fail at once, the source *lost*, and the reopen with backoff finds it when it is back.
Frames are read as fast as the source gives them, whoever consumes them: a stream is drained
continuously (a slow reader would otherwise build seconds of lag in the socket). The output
queue keeps the newest few (``queue_size``, drop oldest, counted); :attr:`CameraDriver.latest`
is always the newest frame and :meth:`CameraDriver.next_frame` waits for one taken after the
call (what a capture wants after the PTZ settled).

Frames carry our monotonic time, a sequence number and the source's own timestamp where it has
one. :class:`SimulatedCamera` serves pre-rendered frames (from :mod:`facadebot.sim.sequence`)
through the same interface, for the simulator.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import queue
import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Self, TypeVar

from facadebot.messages import CameraFrame

from .base import Driver, LinkError

if TYPE_CHECKING:
    from facadebot.config.schema import VideoDevice

T = TypeVar("T")


def is_stream_url(source: str | int) -> bool:
    """A network stream (``scheme://…``) rather than a device, an index or a file."""
    return isinstance(source, str) and "://" in source


class CallThread:
    """One daemon thread that runs the calls handed to it, in order, each to a future.

    A daemon, unlike a ThreadPoolExecutor's worker: a device call that hangs (a wedged V4L2
    driver) cannot keep the process from exiting. Started at the first call; :meth:`stop`
    ends it after the calls already queued.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._calls: queue.SimpleQueue[
            tuple[concurrent.futures.Future[Any], Callable[[], Any]] | None
        ]
        self._calls = queue.SimpleQueue()
        self._thread: threading.Thread | None = None

    def submit(self, fn: Callable[..., T], *args: Any) -> concurrent.futures.Future[T]:
        fut: concurrent.futures.Future[T] = concurrent.futures.Future()
        self._calls.put((fut, lambda: fn(*args)))
        if self._thread is None:
            self._thread = threading.Thread(target=self._serve, name=self.name, daemon=True)
            self._thread.start()
        return fut

    def stop(self) -> None:
        if self._thread is not None:
            self._calls.put(None)
            self._thread = None

    def _serve(self) -> None:
        while (item := self._calls.get()) is not None:
            fut, call = item
            if not fut.set_running_or_notify_cancel():
                continue  # cancelled while queued
            try:
                fut.set_result(call())
            except BaseException as err:  # handed to the awaiting coroutine, which re-raises
                fut.set_exception(err)


class _FrameSource(Driver):
    """What both cameras share: the newest frame, and waiting for the next one."""

    name = "camera"

    def __init__(self, **kw: Any) -> None:
        kw.setdefault("queue_size", 4)  # frames are big: keep only the newest few
        super().__init__(**kw)
        self.index = 0
        self.latest: CameraFrame | None = None
        """The newest frame (None before the first)."""
        self._next = asyncio.Event()

    def _publish_frame(self, image: Any, device_t_ms: float | None) -> None:
        frame = CameraFrame(self.clock(), self.index, image, device_t_ms)
        self.index += 1
        self.latest = frame
        self.publish(frame)
        self.accepted()
        self._next.set()
        self._next = asyncio.Event()

    async def next_frame(self) -> CameraFrame:
        """The first frame taken after this call (use inside a timeout scope)."""
        await self._next.wait()
        assert self.latest is not None
        return self.latest


class CameraDriver(_FrameSource):
    def __init__(
        self,
        source: str | int = "/dev/video0",
        *,
        open_timeout_s: float = 3.0,
        read_timeout_s: float = 2.0,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.source = source
        self.open_timeout_s = open_timeout_s
        self.read_timeout_s = read_timeout_s
        self._cap: Any = None
        self._thread = CallThread(f"facadebot camera {source}")
        self._last_call: concurrent.futures.Future[Any] | None = None

    @classmethod
    def from_config(cls, section: VideoDevice, **kw: Any) -> Self:
        """The driver for ``[devices.video]``; ``kw`` adds or overrides constructor arguments."""
        settings: dict[str, Any] = {
            "timeout_s": section.timeout_s,
            "open_timeout_s": section.open_timeout_s,
            "read_timeout_s": section.read_timeout_s,
        }
        return cls(section.source, **{**settings, **kw})

    # ----------------------------------------------------------------------- camera thread

    def _submit(self, fn: Callable[..., T], *args: Any) -> concurrent.futures.Future[T]:
        fut = self._thread.submit(fn, *args)
        self._last_call = fut
        return fut

    def _busy(self) -> bool:
        """Whether the camera thread still runs (or has queued) an earlier call."""
        return self._last_call is not None and not self._last_call.done()

    def _open_capture(self) -> Any:
        import cv2

        if is_stream_url(self.source):
            cap = cv2.VideoCapture(
                self.source,
                cv2.CAP_FFMPEG,
                [
                    cv2.CAP_PROP_OPEN_TIMEOUT_MSEC,
                    round(self.open_timeout_s * 1000),
                    cv2.CAP_PROP_READ_TIMEOUT_MSEC,
                    round(self.read_timeout_s * 1000),
                ],
            )
        else:
            src = self.source
            cap = cv2.VideoCapture(int(src) if isinstance(src, str) and src.isdigit() else src)
        if not cap.isOpened():
            cap.release()
            return None
        return cap

    @staticmethod
    def _grab(cap: Any) -> tuple[bool, Any, float]:
        import cv2

        ok, image = cap.read()
        return ok, image, float(cap.get(cv2.CAP_PROP_POS_MSEC)) if ok else 0.0

    @staticmethod
    def _release_result(fut: concurrent.futures.Future[Any]) -> None:
        """Release the capture an abandoned open returns (runs on the camera thread)."""
        if not fut.cancelled() and fut.exception() is None and fut.result() is not None:
            fut.result().release()

    # ----------------------------------------------------------------------- Driver

    async def run(self, started: asyncio.Event | None = None) -> None:
        try:
            await super().run(started)
        finally:
            self._thread.stop()  # after the release that closing queued
            await self._drain_thread()

    async def _drain_thread(self) -> None:
        """Wait, bounded, until the camera thread has run what is queued (a read in flight,
        then the release). The process must not exit with that thread inside OpenCV: a daemon
        thread that comes back to Python while the interpreter shuts down is unwound through
        OpenCV's C++ frames, which aborts the process ("FATAL: exception not rethrown")."""
        last = self._last_call
        if last is None or last.done():
            return
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(max(self.timeout_s, self.read_timeout_s) + 1.0):
                # shield: on timeout, leave the queued release to run, not cancelled
                await asyncio.shield(asyncio.wrap_future(last))

    async def open(self) -> None:
        if self._busy():
            raise LinkError(f"{self.source}: the last read has not returned yet")
        fut = self._submit(self._open_capture)
        try:
            # FFMPEG's own open timeout bounds a stream; this bounds everything else.
            async with asyncio.timeout(self.open_timeout_s + self.timeout_s):
                cap = await asyncio.wrap_future(fut)
        except TimeoutError as err:
            fut.add_done_callback(self._release_result)
            raise LinkError(f"{self.source}: no answer within {self.open_timeout_s:g} s") from err
        if cap is None:
            raise LinkError(f"{self.source}: cannot open the video source")
        self._cap = cap

    async def read_some(self) -> Any:
        if self._cap is None:
            raise LinkError(f"{self.source}: not open")
        fut = self._submit(self._grab, self._cap)
        try:
            async with asyncio.timeout(self.timeout_s):
                ok, image, pos_ms = await asyncio.wrap_future(fut)
        except TimeoutError as err:
            # The read goes on in the camera thread; close() releases only after it returns.
            raise LinkError(f"{self.source}: no frame for {self.timeout_s:g} s") from err
        if not ok or image is None:
            raise LinkError(f"{self.source}: the source stopped giving frames")
        return image, pos_ms

    def close(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            self._submit(cap.release)  # behind any read still running on the camera thread

    def decode(self, data: Any) -> None:
        image, pos_ms = data
        self._publish_frame(image, pos_ms or None)


class SimulatedCamera(_FrameSource):
    """Frames from a list (a rendered sequence), at a fixed rate, through the driver interface."""

    def __init__(
        self, frames: Sequence[Any], rate_hz: float = 10.0, *, loop_frames: bool = False, **kw: Any
    ) -> None:
        super().__init__(**kw)
        self.frames = list(frames)
        self.period_s = 1.0 / rate_hz
        self.loop_frames = loop_frames
        self._at = 0

    async def open(self) -> None:
        if not self.frames:
            raise LinkError("the simulated camera has no frames")

    async def read_some(self) -> Any:
        if self._at >= len(self.frames):
            if not self.loop_frames:
                # The sequence is over: wait, like a camera with no new frame.
                await asyncio.Event().wait()
            self._at = 0
        await asyncio.sleep(self.period_s)  # the simulated frame period
        return self.frames[self._at]

    def close(self) -> None:
        return None

    def decode(self, data: Any) -> None:
        self._publish_frame(data, self.index * self.period_s * 1000.0)
        self._at += 1
