"""Capturing at a guard: aim the head at a shot, let it settle, take frames, spool each one.

:meth:`Capturer.take` does one shot — the PTZ to its pan and tilt (waiting for VISCA's
completion), ``[scan] settle_s``, the head's position read back (the angles the metadata
records are the camera's, not the ones asked for), then ``frames_per_shot`` new frames from
the camera topic. Each frame is encoded and written to the spool with its metadata
(:class:`~facadebot.capture.message.CaptureMeta`: sequence, wall and span, guard, times,
pose with covariance, PTZ angles and zoom, intrinsics) *before* anything else sees it, and
``on_frame`` is told after every write, so the daemon records the frames on disk one by one;
a frame written but not yet recorded when the daemon was killed is still in the spool (only a
live publisher's acknowledgement removes it), where the restarted daemon finds it: killed
mid-shot and restarted, it takes only the frames still missing.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import Any, Protocol

from facadebot import timebase
from facadebot.camera_geometry import Intrinsics
from facadebot.capture.message import CameraRef, CaptureMeta, PoseEstimate, PtzState, WallRef
from facadebot.config.schema import RobotConfig
from facadebot.drivers.ptz import PtzDriver
from facadebot.errors import RetryLaterError
from facadebot.messages import CameraFrame, VehiclePose
from facadebot.planning.guards import Guard
from facadebot.world import FacadeWall

from .shots import Shot
from .topics import Topics

log = logging.getLogger(__name__)

FRAME_TIMEOUT_S = 2.0
"""A frame must arrive within this after the head settled (the camera runs at ~10 Hz)."""


class CaptureSink(Protocol):
    """Where captures go: the onboard spool (durable before anything else sees a frame)."""

    def next_seq(self) -> int: ...
    def write(self, image: bytes, meta: CaptureMeta) -> object: ...
    def pass_frames(self, wall_id: int) -> int:
        """How many frames the pass over ``wall_id`` holds so far."""
        ...

    def mark_pass_complete(self, wall_id: int) -> object: ...
    def captures_after(self, seq: int) -> list[CaptureMeta]:
        """The metadata of the captures still held with a sequence number above ``seq``."""
        ...


Encoder = Callable[[Any], bytes]
"""A BGR frame → the bytes the spool stores (JPEG or PNG, ``[capture] encoding``)."""


class Capturer:
    """Takes shots and spools their frames (see the module docstring)."""

    def __init__(
        self,
        config: RobotConfig,
        ptz: PtzDriver,
        topics: Topics,
        sink: CaptureSink,
        encode: Encoder,
        *,
        robot_id: str,
        intrinsics: Intrinsics,
        clock: Callable[[], int] = timebase.monotonic_ns,
    ) -> None:
        self.cfg = config
        self.ptz, self.topics, self.sink, self.encode = ptz, topics, sink, encode
        self.robot_id = robot_id
        self.intrinsics = intrinsics
        self.clock = clock
        self.writing = asyncio.Lock()
        """Held while a frame is being written (shutdown waits for it)."""
        self.frames_written = 0

    async def take(
        self,
        shot: Shot,
        wall: FacadeWall,
        guard: Guard,
        guard_id: int,
        *,
        already: int,
        still_capturing: Callable[[], bool],
        on_frame: Callable[[CaptureMeta], None],
    ) -> None:
        """The frames of ``shot`` beyond the ``already`` on disk; RetryLaterError when the
        head, the camera or the mission state stop it."""
        if shot.clamped:
            log.warning(
                "wall %d span %d: pan beyond ±%g°, clamped",
                shot.wall_id,
                shot.span_index,
                self.cfg.scan.pan_limit_deg,
            )
        await self.ptz.move_to(math.degrees(shot.pan_rad), math.degrees(shot.tilt_rad))
        await asyncio.sleep(self.cfg.scan.settle_s)
        pan_deg, tilt_deg = await self.ptz.position()
        frames = self.topics.subscribe("camera/frame", 2 * self.cfg.scan.frames_per_shot)
        for _k in range(already, self.cfg.scan.frames_per_shot):
            try:
                async with asyncio.timeout(FRAME_TIMEOUT_S):
                    frame: CameraFrame = await frames.get()
            except TimeoutError:
                raise RetryLaterError(f"no camera frame within {FRAME_TIMEOUT_S:g} s") from None
            if not still_capturing():
                raise RetryLaterError("capture interrupted")
            pose: VehiclePose = self.topics.latest("pose")
            image = await asyncio.to_thread(self.encode, frame.image)
            async with self.writing:
                meta = self.meta(
                    self.sink.next_seq(),
                    frame,
                    pose,
                    shot,
                    wall,
                    guard,
                    guard_id,
                    pan_deg,
                    tilt_deg,
                )
                await asyncio.to_thread(self.sink.write, image, meta)
            self.frames_written += 1
            on_frame(meta)

    def meta(
        self,
        seq: int,
        frame: CameraFrame,
        pose: VehiclePose,
        shot: Shot,
        wall: FacadeWall,
        guard: Guard,
        guard_id: int,
        pan_deg: float,
        tilt_deg: float,
    ) -> CaptureMeta:
        """The metadata of one frame (see :class:`~facadebot.capture.message.CaptureMeta`)."""
        k = self.intrinsics
        lat = pose.lat_deg if pose.lat_deg is not None else guard.lat_deg
        lon = pose.lon_deg if pose.lon_deg is not None else guard.lon_deg
        cov = pose.covariance
        cam = self.cfg.camera
        return CaptureMeta(
            robot_id=self.robot_id,
            seq=seq,
            wall=WallRef(
                id=wall.id,
                start_m=(float(wall.start[0]), float(wall.start[1])),
                end_m=(float(wall.end[0]), float(wall.end[1])),
                height_m=wall.height_m,
            ),
            span_m=shot.span_m,
            guard_id=guard_id,
            shot=shot.shot,
            t_mono_ns=frame.t_ns,
            t_utc_s=timebase.utc() - (self.clock() - frame.t_ns) * 1e-9,
            pose=PoseEstimate(
                x_m=pose.x_m,
                y_m=pose.y_m,
                yaw_rad=pose.yaw_rad,
                covariance=(cov[0], cov[1], cov[2]),
                lat_deg=lat,
                lon_deg=lon,
            ),
            ptz=PtzState(pan_deg=pan_deg, tilt_deg=tilt_deg, zoom=self.cfg.scan.zoom),
            camera=CameraRef(
                fx=k.fx,
                fy=k.fy,
                cx=k.cx,
                cy=k.cy,
                width=k.width,
                height=k.height,
                mount_height_m=cam.mount_height_m,
                mount_forward_m=cam.mount_forward_m,
            ),
            encoding=self.cfg.capture.encoding,
        )
