"""The simulator process: the truck in its world, behind the devices the daemon's drivers open.

:class:`Simulator` runs, in one asyncio TaskGroup on the process's clock
(:mod:`facadebot.timebase`: real time, or ``[sim] realtime_factor`` simulated seconds per real
second on a :class:`~facadebot.timebase.ScaledEventLoop`, the daemon's clock at the same scale;
what falls behind is counted, never raced: physics steps skipped after a stall, camera frames
whose period passed while the last one was rendering):

- the **vehicle** (:mod:`.vehicle`) stepped every ``[sim] dt_s`` from the outputs of the mock
  DroneCAN ESC and servo nodes (:class:`facadebot.drivers.mock.dronecan_nodes.MockNode`, each
  with its own command timeout) on a ``udp_multicast`` bus opened by
  :func:`facadebot.drivers.can_bus.open_can_bus` (TTL 0); the nodes publish NodeStatus and
  esc.Status as real ones do;
- the **GPS** (:mod:`.gnss`) writing NMEA epochs at ``gps_rate_hz`` on a pty
  (:class:`~facadebot.drivers.mock.pty_device.PtyDevice` at ``OUT/gps``), aligned to UTC;
- the **orientation board** (:mod:`.imu_board`) streaming MAVLink to the daemon's ``udpin``
  port on 127.0.0.1;
- the **PTZ head**, the mock VISCA camera
  (:class:`~facadebot.drivers.mock.visca_camera.MockViscaCamera`) on a pty at ``OUT/ptz``,
  moving at finite speed; its pan, tilt and zoom aim the rendered camera;
- the **camera**: every 1 / ``camera_rate_hz`` the view from the PTZ pose
  (:func:`facadebot.camera_geometry.camera_pose`; zoom narrows the field of view) is rendered
  (:mod:`.render`, in a worker thread), JPEG-encoded and served as MJPEG over HTTP on 127.0.0.1
  (:class:`~facadebot.drivers.mock.mjpeg_server.MjpegServer`);
- the **truth log** ``OUT/truth.jsonl``: a ``state`` line at ``truth_rate_hz``, a ``frame``
  line for every camera frame served (:func:`frame_truth`: the pose it was rendered from, so a
  scorer need not interpolate the 10 Hz states across the start of a head's move), and an
  ``event`` line for every collision, fault started or cleared, and harness event due;
- the **control socket** ``OUT/control.sock`` (:mod:`.control`): faults and truth queries;
- the scenario's scheduled events.

Frames a peer sends — garbage on a pty, bad CAN frames, bad MAVLink, bad control requests —
are logged and never stop the simulator; a device task that fails anyway is restarted.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import json
import logging
import math
import os
import socket
import tempfile
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facadebot import timebase
from facadebot.camera_geometry import Intrinsics, camera_pose
from facadebot.config import SimConfig
from facadebot.drivers.can_bus import open_can_bus
from facadebot.drivers.mock.dronecan_nodes import MockNode, run_nodes
from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.drivers.mock.visca_camera import MockViscaCamera
from facadebot.errors import InputError

from . import manifest as mf
from .control import FAULTS, ControlError, ControlServer
from .gnss import GnssParams, GnssReceiver, nmea_epoch
from .imu_board import BodyTruth, ImuNoise, SimImuBoard
from .render import CameraEffects, Renderer
from .scenarios import HARNESS_EVENTS, Scenario, ScenarioEvent
from .scene import Scene
from .vehicle import Vehicle, VehicleParams, VehicleState

log = logging.getLogger(__name__)

PTZ_STEP_S = 0.01
"""The simulated head's control period."""


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 free right now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


class _Sender:
    """A node's way onto the bus that a fault can cut (a dead node sends nothing)."""

    def __init__(self, bus: Any) -> None:
        self.bus = bus
        self.silent = False

    def send(self, msg: Any) -> None:
        if not self.silent:
            self.bus.send(msg)


def _preload() -> None:
    import dronecan  # noqa: F401
    from pymavlink.dialects.v20 import common  # noqa: F401


@contextlib.contextmanager
def _hold_lock(path: Path, busy: str, *, remove: bool = False) -> Iterator[None]:
    """Hold ``path`` (an exclusive advisory lock, our pid inside) for the block; a held one
    raises :class:`InputError` with ``busy`` and the holder's pid. With ``remove`` the file is
    unlinked at the end, still under the lock — so one that took it meanwhile, having opened
    the file before it went, finds the path no longer names the file it locked and opens the
    path again."""
    import fcntl

    while True:
        f = path.open("a+")
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            f.seek(0)
            holder = f.read().strip() or "?"
            f.close()
            raise InputError(f"{busy} (pid {holder})") from err
        if _names(path, f.fileno()):
            break
        f.close()  # the holder before us removed it: lock the file the path names now
    try:
        f.seek(0)
        f.truncate()
        f.write(f"{os.getpid()}\n")
        f.flush()
        yield
    finally:
        if remove:
            path.unlink(missing_ok=True)
        f.close()


def _names(path: Path, fd: int) -> bool:
    """Whether ``path`` still names the open file ``fd``."""
    try:
        here, there = os.stat(path), os.fstat(fd)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)


def lock_folder(out: Path) -> contextlib.AbstractContextManager[None]:
    """Hold ``OUT/sim.lock`` for the run: two simulators in one folder would fight over its
    ptys and sockets."""
    return _hold_lock(out / "sim.lock", f"{out}: another simulator is running there")


def can_bus_lock_path(channel: str, port: int) -> Path:
    return Path(tempfile.gettempdir()) / f"facadebot-sim-can-{channel}-{port}.lock"


def lock_can_bus(channel: str, port: int) -> contextlib.AbstractContextManager[None]:
    """Hold this host's lock of the simulated CAN bus ``channel``:``port`` for the run: two
    simulators on one udp_multicast bus (same group and port) each hear the other's daemon —
    found when two missions ran at once and each truck obeyed both daemons, node ids being
    equal. :func:`free_can_port` finds a bus no simulator holds."""
    return _hold_lock(
        can_bus_lock_path(channel, port),
        f"the simulated CAN bus {channel}:{port} is in use by another simulator on this host; "
        "give it another port (--can-port, or [sim] can_port)",
        remove=True,  # in the shared temporary folder: not left behind, one per port tried
    )


def free_can_port(channel: str, first: int, tries: int = 64) -> int:
    """The first port from ``first`` whose simulated CAN bus no simulator on this host holds
    (the simulator takes the lock itself; a race between two launches makes the second one
    fail with :func:`lock_can_bus`'s message, not share the bus)."""
    for port in range(first, min(first + tries, 65536)):
        try:
            with lock_can_bus(channel, port):
                return port
        except InputError:
            continue
    raise InputError(f"no free simulated CAN bus on {channel} from port {first} ({tries} tried)")


def check_clock(realtime_factor: float) -> None:
    """Refuse a ``[sim] realtime_factor`` this process's clock does not run at."""
    clock = timebase.process()
    if not math.isclose(realtime_factor, clock.scale, rel_tol=1e-9):
        # The daemon must run on the same clock: a scale is the environment's, for every
        # process of the simulation, not a setting this process could take on alone.
        raise InputError(
            f"sim.realtime_factor = {realtime_factor:g} needs this process's clock at "
            f"that scale, and it is {clock.scale:g}: run with {timebase.ENV_SCALE}="
            f"{realtime_factor:g} (and the onboard daemon the same), or use "
            "facadebot sim mission, which does so for every process it starts"
        )


def zoom_magnification(counts: float, max_x: float, tele_counts: int) -> float:
    """Optical magnification at a zoom position: geometric from 1× (0, wide) to ``max_x`` at
    ``tele_counts`` (as zoom lenses step), clamped to that range."""
    f = min(1.0, max(0.0, counts / tele_counts))
    return float(max_x**f)


def zoomed(k: Intrinsics, magnification: float) -> Intrinsics:
    """The intrinsics at a magnification (focal lengths scaled, principal point kept)."""
    return Intrinsics(k.fx * magnification, k.fy * magnification, k.cx, k.cy, k.width, k.height)


Snapshot = tuple[float, float, float, float, float, int, float]
"""What a camera frame is rendered from: x, y (m), yaw (rad), pan, tilt (°), zoom, t (s)."""


def frame_truth(snapshot: Snapshot, shot_ns: int, sent_ns: int) -> dict[str, Any]:
    """The truth log's ``frame`` line: the pose a frame was rendered from (taken at
    ``shot_ns``) and when it was handed to the stream (``sent_ns``; no client can have it
    earlier)."""
    x, y, yaw, pan, tilt, zoom, t = snapshot
    return {
        "type": "frame",
        "t_s": round(t, 4),
        "mono_ns": shot_ns,
        "sent_ns": sent_ns,
        "x_m": round(x, 4),
        "y_m": round(y, 4),
        "yaw_deg": round(math.degrees(yaw), 3),
        "pan_deg": round(pan, 3),
        "tilt_deg": round(tilt, 3),
        "zoom": zoom,
    }


@dataclass
class FrameStats:
    rendered: int = 0
    skipped: int = 0
    """Frame periods that passed while the previous frame was still being rendered."""
    render_s: float = 0.0
    """Total time spent rendering and encoding."""


@dataclass
class Simulator:
    """The simulated truck and its devices (see the module docstring)."""

    scene: Scene
    config: SimConfig
    out: Path
    start: tuple[float, float, float]
    scenario: Scenario
    world_file: Path
    pan_counts_per_deg: float = 14.4
    tilt_counts_per_deg: float = 14.4
    utc: Callable[[], float] = timebase.utc
    """UTC of simulated time (the GPS's epochs: ``utc()`` at the start plus simulated time)."""
    frame_sink: Any = None
    """Something with ``push_jpeg(bytes)`` and ``url`` (default: an MJPEG server, started
    and stopped by :meth:`run`)."""
    faults: dict[str, float | None] = field(default_factory=dict)
    """Active fault → sim time it ends (``None``: until cleared)."""
    frames: FrameStats = field(default_factory=FrameStats)
    steps: int = 0
    steps_dropped: int = 0

    def __post_init__(self) -> None:
        sim, veh = self.config.sim, self.config.vehicle
        check_clock(sim.realtime_factor)
        world = self.scene.world
        self.vehicle = Vehicle(
            VehicleParams(
                wheelbase_m=veh.wheelbase_m,
                max_steer_deg=veh.max_steer_deg,
                max_speed_mps=veh.max_speed_mps,
                accel_mps2=sim.accel_mps2,
                brake_mps2=sim.brake_mps2,
                steer_rate_dps=sim.servo_rate_dps,
                wheel_slip=sim.wheel_slip,
            ),
            VehicleState(*self.start),
            [(b.ident, b.footprint) for b in world.buildings],
        )
        self.gnss = GnssReceiver(
            world,
            GnssParams(
                sim.gps_noise_m,
                sim.gps_bias_sigma_m,
                sim.gps_bias_time_s,
                sim.gps_multipath_range_m,
                sim.gps_multipath_max_m,
                sim.gps_dropout_per_min,
                sim.gps_dropout_s,
                sim.gps_altitude_m,
            ),
            np.random.default_rng([sim.seed, 21]),
        )
        self.renderer = Renderer(self.scene)
        self.effects = CameraEffects(
            seed=sim.seed,
            noise_sigma=sim.camera_noise_sigma,
            illumination_sigma=sim.illumination_sigma,
            auto_exposure_s=sim.auto_exposure_s,
        )
        cam = self.config.camera
        self.intrinsics = Intrinsics.from_fov(
            cam.fov_h_deg, cam.fov_v_deg, cam.width_px, cam.height_px
        )
        self.imu_port = free_port()
        self.pending: list[ScenarioEvent] = list(self.scenario.events)
        self.t_s = 0.0
        self._loop_t0 = 0.0
        self._wall_t0: float | None = None
        self._wall_t1: float | None = None
        """Real monotonic time the clock started and the run ended (None: not yet)."""
        self._utc0 = self.utc()
        self._truth_file: Any = None
        self._control: ControlServer | None = None
        self.devices: dict[str, Any] = {}

    # ----------------------------------------------------------------------- truth

    @property
    def pan_deg(self) -> float:
        return float(self.ptz.pan) / self.pan_counts_per_deg

    @property
    def tilt_deg(self) -> float:
        return float(self.ptz.tilt) / self.tilt_counts_per_deg

    def throttle(self) -> float:
        return 0.0 if "esc_silent" in self.faults else float(self.esc.output)

    def steering(self) -> float:
        return 0.0 if "servo_silent" in self.faults else float(self.servo.output)

    def state(self) -> dict[str, Any]:
        """The truth now (the ``state`` lines of truth.jsonl and the control socket's reply)."""
        st = self.vehicle.state
        lon, lat = self.scene.world.frame.to_wgs84(st.x_m, st.y_m)
        zoom = int(self.ptz.zoom)
        mag = zoom_magnification(zoom, self.config.sim.zoom_max_x, self.config.sim.zoom_tele_counts)
        return {
            "t_s": round(self.t_s, 4),
            "mono_ns": timebase.monotonic_ns(),
            "utc_s": round(self._utc0 + self.t_s, 3),
            "x_m": round(st.x_m, 4),
            "y_m": round(st.y_m, 4),
            "yaw_deg": round(math.degrees(st.yaw_rad), 3),
            "lat": round(float(lat), 9),
            "lon": round(float(lon), 9),
            "speed_mps": round(st.speed_mps, 4),
            "steer_deg": round(math.degrees(st.steer_rad), 3),
            "driven_m": round(st.driven_m, 3),
            "throttle": round(self.throttle(), 4),
            "steering": round(self.steering(), 4),
            "pan_deg": round(self.pan_deg, 3),
            "tilt_deg": round(self.tilt_deg, 3),
            "zoom": zoom,
            "fov_h_deg": round(
                2 * math.degrees(math.atan(self.intrinsics.width / 2 / (self.intrinsics.fx * mag))),
                3,
            ),
            "faults": sorted(self.faults),
            "collisions": len(self.vehicle.collisions),
        }

    def _event(self, kind: str, **fields: Any) -> None:
        event = {
            "type": "event",
            "t_s": round(self.t_s, 4),
            "mono_ns": timebase.monotonic_ns(),
            "event": kind,
            **fields,
        }
        self._write_truth(event)
        if self._control is not None:
            self._control.announce(event)

    def _write_truth(self, obj: dict[str, Any]) -> None:
        if self._truth_file is not None:
            self._truth_file.write(json.dumps(obj) + "\n")
            self._truth_file.flush()

    # ----------------------------------------------------------------------- faults

    def active_faults(self) -> list[str]:
        return sorted(self.faults)

    def inject(self, name: str, duration_s: float | None) -> None:
        """Start fault ``name`` (see :data:`.control.FAULTS`), for ``duration_s`` or until cleared."""
        if name not in FAULTS:
            raise ControlError(f"unknown fault {name!r}")
        until = None if duration_s is None else self.t_s + duration_s
        if name in self.faults:
            self.faults[name] = until
            return
        self.faults[name] = until
        self._apply(name, True)
        self._event("fault", name=name, active=True, duration_s=duration_s)

    def clear(self, name: str) -> None:
        for fault in list(self.faults) if name == "all" else [name]:
            if fault in self.faults:
                del self.faults[fault]
                self._apply(fault, False)
                self._event("fault", name=fault, active=False)

    def _apply(self, name: str, on: bool) -> None:
        if name == "gps_unplug":
            if on:
                self.gps_dev.unplug()
            else:
                self.gps_dev.replug()
        elif name == "ptz_unplug":
            if on:
                self.ptz_dev.unplug()
            else:
                self.ptz_dev.replug()
                self.ptz.framer = type(self.ptz.framer)()
        elif name == "gps_dropout":
            self.gnss.forced_dropout = on
        elif name == "gps_pull":
            self.gnss.forced_pull = on
        elif name == "esc_silent":
            self._esc_sender.silent = on
        elif name == "servo_silent":
            self._servo_sender.silent = on
        elif name == "imu_heartbeat_off":
            self.imu.heartbeat = not on
        elif name == "imu_silent":
            self.imu.silent = on
        # gps_silent and camera_stop are read by their tasks.

    def _due(self, ev: ScenarioEvent) -> bool:
        st = self.vehicle.state
        if ev.at_s is not None:
            due = self.t_s >= ev.at_s
        else:
            due = ev.at_driven_m is not None and st.driven_m >= ev.at_driven_m
        if due and ev.within_m is not None:
            return self.vehicle.clearance_m() <= ev.within_m
        return due

    def _scheduled(self) -> None:
        for name, until in list(self.faults.items()):
            if until is not None and self.t_s >= until:
                self.clear(name)
        for ev in [e for e in self.pending if self._due(e)]:
            self.pending.remove(ev)
            if ev.handled_by == "sim":
                self.inject(ev.name, ev.duration_s)
            else:
                self._event(
                    "harness",
                    name=ev.name,
                    duration_s=ev.duration_s,
                    description=HARNESS_EVENTS[ev.name],
                )

    # ----------------------------------------------------------------------- tasks

    async def _physics(self) -> None:
        loop = asyncio.get_running_loop()
        dt = self.config.sim.dt_s
        while True:
            target = loop.time() - self._loop_t0
            behind = int((target - self.t_s) / dt)
            if behind > 25:  # a stall of half a second: skip ahead rather than race
                log.warning(
                    "the simulator stalled for %.2f s at t = %.2f s; skipping ahead",
                    behind * dt,
                    self.t_s,
                )
                self.steps_dropped += behind - 1
                self.t_s += (behind - 1) * dt
                behind = 1
            for _ in range(max(0, behind)):
                self.t_s += dt
                self.steps += 1
                hit = self.vehicle.step(dt, self.throttle(), self.steering(), self.t_s)
                if hit is not None:
                    self._event(
                        "collision",
                        building=hit.building,
                        x_m=round(hit.x_m, 3),
                        y_m=round(hit.y_m, 3),
                    )
                self._scheduled()
            await asyncio.sleep(max(0.0, self._loop_t0 + self.t_s + dt - loop.time()))

    async def _gps(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.sim.gps_rate_hz
        next_utc = -math.inf
        while True:
            utc = self._utc0 + (loop.time() - self._loop_t0)
            # Receivers report on UTC ticks; a late wake-up sends its epoch late rather than
            # dropping it, unless it is a whole second behind.
            next_utc += period
            if utc - next_utc > 1.0:
                next_utc = (math.floor(utc / period) + 1) * period
            await asyncio.sleep(max(0.0, next_utc - utc))
            st = self.vehicle.state
            epoch = self.gnss.epoch(
                self.t_s,
                next_utc,
                st.x_m,
                st.y_m,
                st.speed_mps * math.cos(st.yaw_rad),
                st.speed_mps * math.sin(st.yaw_rad),
            )
            if "gps_silent" in self.faults or "gps_unplug" in self.faults:
                continue
            self._write_port(self.gps_dev, nmea_epoch(epoch))

    @staticmethod
    def _write_port(dev: PtyDevice, data: bytes) -> None:
        """Write to a pty whose other end someone has open (with nobody there the bytes would
        queue in the pty and reach the next reader stale, or fill it)."""
        if dev.master is None:
            return
        try:
            os.read(dev.master, 4096)  # EIO: no one has the other end open
        except BlockingIOError:
            pass
        except OSError as err:
            if err.errno == errno.EIO:
                return
            raise
        with contextlib.suppress(BlockingIOError):  # a reader that stopped reading: lose it
            dev.write(data)

    async def _ptz(self) -> None:
        while True:
            if "ptz_unplug" not in self.faults:
                try:
                    for frame in self.ptz.framer.feed(self.ptz_dev.read()):
                        self.ptz.handle(frame)
                except OSError as err:  # the pty filled or went away between read and reply
                    log.debug("ptz: reply lost: %s", err)
                except Exception:  # any bytes from the driver: never fatal
                    log.warning("ptz: a command could not be handled", exc_info=True)
            try:
                self.ptz.step(PTZ_STEP_S)  # the head moves whether or not anyone listens
            except OSError as err:
                log.debug("ptz: completion lost: %s", err)
            await asyncio.sleep(PTZ_STEP_S)

    def _frame_jpeg(
        self, x: float, y: float, yaw: float, pan: float, tilt: float, zoom: int, t: float
    ) -> bytes:
        cam, sim = self.config.camera, self.config.sim
        pose = camera_pose(
            x,
            y,
            yaw,
            math.radians(pan),
            math.radians(tilt),
            mount_height_m=cam.mount_height_m,
            mount_forward_m=cam.mount_forward_m,
        )
        k = zoomed(self.intrinsics, zoom_magnification(zoom, sim.zoom_max_x, sim.zoom_tele_counts))
        raw = self.renderer.render(pose, k, t)
        image = self.effects.apply(raw.image, t)
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, sim.camera_jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding of a rendered frame failed")
        return bytes(jpeg.tobytes())

    def _snapshot(self) -> Snapshot:
        st = self.vehicle.state
        return (
            st.x_m,
            st.y_m,
            st.yaw_rad,
            self.pan_deg,
            self.tilt_deg,
            int(self.ptz.zoom),
            self.t_s,
        )

    async def _camera(self) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.sim.camera_rate_hz
        next_t = loop.time()
        while True:
            next_t += period
            now = loop.time()
            if now > next_t:
                missed = math.floor((now - next_t) / period) + 1
                self.frames.skipped += missed
                next_t += missed * period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if "camera_stop" in self.faults:
                continue
            t0 = time.perf_counter()
            snapshot = self._snapshot()
            shot_ns = timebase.monotonic_ns()
            jpeg = await asyncio.to_thread(self._frame_jpeg, *snapshot)
            self.frames.render_s += time.perf_counter() - t0
            self.frames.rendered += 1
            self.frame_sink.push_jpeg(jpeg)
            self._write_truth(frame_truth(snapshot, shot_ns, timebase.monotonic_ns()))

    async def _truth(self) -> None:
        period = 1.0 / self.config.sim.truth_rate_hz
        while True:
            self._write_truth({"type": "state", **self.state()})
            await asyncio.sleep(period)

    async def _nodes(self, bus: Any) -> None:
        while True:
            try:
                await run_nodes(bus, self.esc, self.servo)
            except Exception:  # a frame the mock nodes could not digest: serve on
                log.warning("CAN nodes: restarted after an error", exc_info=True)
                await asyncio.sleep(0.05)

    @staticmethod
    async def _restarting(name: str, make: Callable[[], Awaitable[None]]) -> None:
        while True:
            try:
                await make()
            except Exception:
                log.warning("%s: restarted after an error", name, exc_info=True)
                await asyncio.sleep(0.1)

    # ----------------------------------------------------------------------- the run

    async def run(self, ready: Callable[[dict[str, Any]], None] | None = None) -> None:
        """Start every device, write ``devices.json`` and ``robot.toml``, call ``ready`` with
        the manifest, and run until cancelled; everything is closed on the way out."""
        try:
            async with contextlib.AsyncExitStack() as stack:
                stack.enter_context(lock_folder(self.out))
                sim = self.config.sim
                stack.enter_context(lock_can_bus(sim.can_channel, sim.can_port))
                await self._run(stack, ready)
        finally:
            self._wall_t1 = time.monotonic()

    async def _run(
        self, stack: contextlib.AsyncExitStack, ready: Callable[[dict[str, Any]], None] | None
    ) -> None:
        sim = self.config.sim
        loop = asyncio.get_running_loop()
        # The protocol libraries load their message definitions on first import (dronecan's
        # DSDL: ~0.5 s): in a thread and before the clock starts, not inside a device's loop.
        await asyncio.to_thread(_preload)
        self._loop_t0 = loop.time()
        self._wall_t0 = time.monotonic()  # real time, for the factor achieved
        self._utc0 = self.utc()
        self.gps_dev = PtyDevice(self.out / "gps")
        stack.callback(self.gps_dev.close)
        self.ptz_dev = PtyDevice(self.out / "ptz")
        stack.callback(self.ptz_dev.close)
        self.ptz = MockViscaCamera(self.ptz_dev, counts_per_s=sim.ptz_counts_per_s)
        bus = await asyncio.to_thread(
            open_can_bus, "udp_multicast", sim.can_channel, port=sim.can_port
        )
        stack.callback(bus.shutdown)
        self._esc_sender, self._servo_sender = _Sender(bus), _Sender(bus)
        self.esc = MockNode(self._esc_sender, sim.esc_node_id, command_timeout_s=sim.esc_timeout_s)
        rpm_per_mps = self.config.vehicle.motor_rpm_per_mps
        if rpm_per_mps is not None:  # the motor turns with the wheels, whatever was commanded
            self.esc.rpm = lambda: self.vehicle.state.speed_mps * rpm_per_mps
        self.servo = MockNode(
            self._servo_sender, sim.servo_node_id, command_timeout_s=sim.esc_timeout_s
        )
        self.imu = SimImuBoard(
            ("127.0.0.1", self.imu_port),
            self._body_truth,
            np.random.default_rng([sim.seed, 31]),
            ImuNoise(
                sim.attitude_noise_deg,
                sim.gyro_noise_dps,
                sim.gyro_bias_dps,
                sim.compass_noise_deg,
                sim.compass_bias_deg,
                sim.magnetic_declination_deg,
            ),
            rate_hz=sim.imu_rate_hz,
        )
        if self.frame_sink is None:
            from facadebot.drivers.mock.mjpeg_server import MjpegServer

            server = MjpegServer(jpeg_quality=sim.camera_jpeg_quality)
            server.start()
            stack.callback(server.stop)
            self.frame_sink = server
        # A first frame before anyone is told the stream is there.
        self.frame_sink.push_jpeg(await asyncio.to_thread(self._frame_jpeg, *self._snapshot()))
        self._truth_file = stack.enter_context(
            (self.out / "truth.jsonl").open("w", encoding="utf-8")
        )
        self._control = ControlServer(self, self.out / "control.sock")
        await self._control.start()
        stack.push_async_callback(self._control.close)
        self.devices = mf.manifest(
            self.out,
            world=self.scene.world,
            world_file=self.world_file,
            config=self.config,
            scenario=self.scenario.name,
            start=self.start,
            imu_port=self.imu_port,
            video_url=self.frame_sink.url,
            ptz_counts_per_deg=(self.pan_counts_per_deg, self.tilt_counts_per_deg),
        )
        robot = mf.robot_config(self.devices, self.config, self.out, free_port(socket.SOCK_STREAM))
        self._event(
            "start",
            scenario=self.scenario.name,
            seed=sim.seed,
            **{"start": self.devices["start"]},
        )
        async with asyncio.TaskGroup() as tg:
            tg.create_task(self._physics())
            tg.create_task(self._restarting("gps", self._gps))
            tg.create_task(self._restarting("ptz", self._ptz))
            tg.create_task(self._nodes(bus))
            tg.create_task(self._restarting("imu", self.imu.run))
            tg.create_task(self._restarting("camera", self._camera))
            tg.create_task(self._truth())
            await asyncio.to_thread(mf.write_outputs, self.out, self.devices, robot)  # fsyncs
            if ready is not None:
                ready(self.devices)

    def _body_truth(self) -> BodyTruth:
        st = self.vehicle.state
        return BodyTruth(
            st.yaw_rad, st.yaw_rate_radps, st.speed_mps, st.accel_mps2, self.throttle()
        )

    def summary(self) -> dict[str, Any]:
        """What the run did (printed at the end). ``realtime_factor_achieved``: simulated
        seconds the physics stepped (not those skipped after a stall) per real second."""
        wall_s = 0.0
        if self._wall_t0 is not None:  # up to the end of the run, or now while it runs
            wall_s = (self._wall_t1 or time.monotonic()) - self._wall_t0
        stepped_s = self.steps * self.config.sim.dt_s
        return {
            "t_s": round(self.t_s, 3),
            "wall_s": round(wall_s, 3),
            "realtime_factor": self.config.sim.realtime_factor,
            "realtime_factor_achieved": round(stepped_s / wall_s, 4) if wall_s > 0 else None,
            "steps": self.steps,
            "steps_dropped": self.steps_dropped,
            "frames": self.frames.rendered,
            "frames_skipped": self.frames.skipped,
            "render_ms": round(1000 * self.frames.render_s / max(1, self.frames.rendered), 2),
            "driven_m": round(self.vehicle.state.driven_m, 3),
            "collisions": len(self.vehicle.collisions),
        }


def run_until_signalled(
    sim: Simulator, ready: Callable[[dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Run ``sim`` until SIGINT or SIGTERM; every device is closed before this returns the
    run's :meth:`Simulator.summary`."""
    import signal

    async def main() -> None:
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        try:
            async with asyncio.TaskGroup() as tg:
                runner = tg.create_task(sim.run(ready))
                stopper = tg.create_task(stop.wait())
                await asyncio.wait({runner, stopper}, return_when=asyncio.FIRST_COMPLETED)
                runner.cancel()
                stopper.cancel()
        finally:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)

    try:
        timebase.run(main())  # on the process's clock: a ScaledEventLoop unless at real time
    except ExceptionGroup as group:  # the task group's: one failure is the run's own error
        if len(group.exceptions) == 1 and isinstance(group.exceptions[0], Exception):
            raise group.exceptions[0] from None  # (a busy CAN bus: an input error, exit 2)
        raise
    return sim.summary()
