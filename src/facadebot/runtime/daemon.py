"""The onboard daemon: the parts of the robot, wired together and run under one supervisor.

``facadebot onboard --config robot.toml`` builds an :class:`Onboard` and awaits :meth:`run`.
Everything the robot does is a row of :meth:`Onboard.task_table` (the drivers with the pumps
that put their messages on the topics, the EKF, the control loop, the failsafe, the scan, the
capture stream, the systemd watchdog, the status reporter) run by the
:class:`~facadebot.runtime.supervisor.Supervisor`. The data flows:

- drivers → topics ``gps/fix``, ``imu/attitude``, ``imu/yaw_rate``, ``esc/status``,
  ``camera/frame``; the EKF task fuses the first three and publishes ``pose`` (≤ 50 Hz after
  measurements, ≥ 20 Hz by prediction);
- the control task turns every pose into a command: the navigator's while DRIVING, neutral
  otherwise, sent to the ESC at once (and streamed at 50 Hz by the driver);
- the failsafe task checks the condition table at 50 Hz and whenever a driver's health
  changes; a tripped condition sends neutral in the same loop iteration and moves the
  mission to FAILSAFE;
- the scan task walks the mission: picks the next guard (planner), plans the path, waits for
  arrival, captures every shot of every span (PTZ, settle, frames, spool), deposits coverage,
  saves the state, and says which walls' passes are complete.

A watchdog *thread* sees a stalled loop (nothing ran for ``[failsafe] loop_stall_s``) and
sends neutral on the CAN bus from the thread itself; the loop then enters FAILSAFE when it
runs again. systemd: READY=1 once every driver made its first connection attempt, WATCHDOG=1
only while the supervisor is healthy (the pings come from a loop task, so a wedged loop stops
them), STATUS= what the robot is doing. SIGTERM/SIGINT: neutral, PTZ stop, the capture in
progress finishes its write, exit 0.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import shapely

from facadebot import timebase
from facadebot.camera_geometry import Intrinsics
from facadebot.capture.message import CaptureMeta
from facadebot.config.schema import RobotConfig
from facadebot.drivers.base import Driver
from facadebot.drivers.factory import RobotDrivers, drivers_from_config
from facadebot.errors import FacadebotError, GiveUpError, RetryLaterError
from facadebot.estimation.ekf import PoseEkf
from facadebot.messages import (
    Attitude,
    CameraFrame,
    DriveCommand,
    EscStatus,
    GpsFix,
    VehiclePose,
    WheelSpeed,
    YawRate,
)
from facadebot.planning.guards import Guard
from facadebot.world import FacadeWall, World, facade_walls, load_world

from .capture_step import Capturer, CaptureSink, Encoder
from .failsafe import Failsafe, FailsafeInputs
from .mission import Change, MissionState, State
from .navigator import FenceEscape, Navigator, NavStatus, plan_path, room_behind
from .scan import ScanSource, build_source, scene_fingerprint, walls_complete
from .sd_notify import SdNotify
from .shots import plan_shots, widen_at_joints
from .state_store import StateStore
from .supervisor import Restart, Supervisor, TaskSpec
from .topics import Topics

log = logging.getLogger(__name__)

CONTROL_PERIOD_S = 0.02
"""The failsafe check and the watchdog heartbeat run at 50 Hz."""
SWITCH_INTERVAL_S = 0.001
"""The interpreter's thread switch interval while the daemon runs (CPython's default 5 ms):
the ESC stream's thread waits at most about this long for the GIL when the loop is busy in
Python code (bench/runtime.py: the stream's p99 period error)."""
BACKUP_MIN_M = 0.2
"""Stuck with less room than this behind: re-plan without backing up."""
BACKUP_MARGIN_M = 0.3
"""Reversing keeps this much further from buildings than the geofence (the body behind the
pose)."""
ESCAPES_PER_FAILSAFE = 3
"""Fence escapes one failsafe may begin: a breach again after one got out (the pose still
settling, or a fix pulled on) is driven out of again, a few times, then held."""
STATUS_PERIOD_S = 5.0


class MissionListener(Protocol):
    """Told of what the ground station shows: transitions, failsafe texts, reached guards."""

    def transition(self, change: Change) -> None: ...
    def text(self, severity: str, text: str) -> None: ...
    def reached(self, guard_index: int) -> None: ...


@dataclass
class CurrentGuard:
    """The guard being driven to or captured at, with the shots already on disk."""

    guard: Guard
    frames_done: dict[tuple[int, int], int] = field(default_factory=dict)
    """(span index, shot index) → frames of that shot already written to the spool."""
    replans: int = 0
    failures: int = 0
    last_seq: int = -1
    """The sequence number of the last frame recorded here."""

    def to_dict(self) -> dict[str, Any]:
        return {
            "x_m": self.guard.x_m,
            "y_m": self.guard.y_m,
            "gain": self.guard.gain,
            "frames_done": [[a, b, n] for (a, b), n in self.frames_done.items()],
            "replans": self.replans,
            "last_seq": self.last_seq,
        }


class Onboard:
    """The daemon's parts (see the module docstring)."""

    def __init__(
        self,
        config: RobotConfig,
        *,
        sink: CaptureSink,
        encode: Encoder,
        robot_id: str,
        drivers: RobotDrivers | None = None,
        extra_tasks: list[TaskSpec] | None = None,
        clock: Callable[[], int] = timebase.monotonic_ns,
        environ: dict[str, str] | None = None,
    ) -> None:
        self.cfg = config
        self.clock = clock
        self.sink, self.encode, self.robot_id = sink, encode, robot_id
        w = config.world
        origin = (
            (w.origin_lat_deg, w.origin_lon_deg)
            if w.origin_lat_deg is not None and w.origin_lon_deg is not None
            else None
        )
        self.world: World = load_world(
            w.footprints,
            target=w.target,
            origin=origin,
            default_height_m=w.default_height_m,
            level_height_m=w.level_height_m,
        )
        self.walls: tuple[FacadeWall, ...] = facade_walls(self.world).walls
        self.source: ScanSource
        self.source, _params = build_source(self.world, config.planning, config.camera)
        self.scene = self.source.scene
        self.intrinsics = Intrinsics.from_fov(
            config.camera.fov_h_deg,
            config.camera.fov_v_deg,
            config.camera.width_px,
            config.camera.height_px,
        )
        self.drivers = drivers if drivers is not None else drivers_from_config(config.devices)
        self.ekf = PoseEkf(config.ekf, self.world.frame)
        self.topics = Topics(clock=clock)
        self.mission = MissionState()
        self._keep_out = shapely.unary_union(list(self.world.blocks))
        self._site = self.scene.free.buffer(config.planning.clearance_m)
        self.navigator = Navigator(
            config.vehicle, config.navigation, self._keep_out, config.planning.clearance_m
        )
        self.failsafe = Failsafe(config.failsafe)
        self.store = StateStore(
            config.runtime.state_dir, scene_fingerprint(self.scene, config.planning)
        )
        self.notify = SdNotify(environ)
        self.current: CurrentGuard | None = None
        self.passes_sent: set[int] = set()
        self.walls_captured: set[int] = set()
        self.captures_total = 0
        """Frames written to the spool over the whole scan (restarts included)."""
        self.capturer = Capturer(
            config,
            self.drivers.ptz,
            self.topics,
            sink,
            encode,
            robot_id=robot_id,
            intrinsics=self.intrinsics,
            clock=clock,
        )
        self.skipped_guards: list[dict[str, Any]] = []
        self.home: tuple[float, float] | None = None
        """Where the scan started: RTL drives back here."""
        self.manual: tuple[float, float] = (0.0, 0.0)
        """The operator's throttle and steering in MANUAL (set by the ground-station link)."""
        self.listeners: list[MissionListener] = []
        self.gcs_link: Any = None
        """The ground-station link when [gcs] is used (its failsafe state)."""
        self._return_path_for: object = None
        self._ekf_logged: tuple[str, float] = ("", -math.inf)
        self._state_changed = asyncio.Event()
        self._health_event = asyncio.Event()
        """Set by the drivers' health listeners."""
        self._stop = asyncio.Event()
        self._beat_ns = clock()
        self._stall_s: float | None = None
        self._stall_lock = threading.Lock()
        self._escape: FenceEscape | None = None
        """Driving out of a geofence breach ([failsafe] fence_recovery)."""
        self._escapes_left = ESCAPES_PER_FAILSAFE
        """Escapes this failsafe may still begin (none after one that could not get out)."""
        self._replan_here = False
        """The escape moved the truck off its path: re-plan from where it stands."""
        self.extra_tasks = extra_tasks or []
        self.supervisor = Supervisor(self.task_table(), on_critical=self._on_critical)
        self._restore()

    # ----------------------------------------------------------------------- the task table

    def task_table(self) -> list[TaskSpec]:
        """Every task of the daemon (name, factory, restart policy, critical, health)."""
        d = self.drivers

        def driver_row(name: str, driver: Driver, critical: bool = False) -> TaskSpec:
            return TaskSpec(
                name,
                lambda: self._run_driver(driver),
                Restart.ALWAYS,
                critical,
                lambda: (driver.health.value, driver.health_reason),
                f"the {name} driver and the pump from its queue to the topics",
            )

        rows = [
            driver_row("gps", d.gps),
            driver_row("imu", d.imu),
            driver_row("esc", d.esc, critical=True),
            driver_row("ptz", d.ptz),
            driver_row("camera", d.camera),
            TaskSpec(
                "ekf", self._ekf_task, Restart.ALWAYS, False, self._ekf_health, "GPS + IMU → pose"
            ),
            TaskSpec(
                "control", self._control_task, Restart.ALWAYS, True, None, "pose → ESC command"
            ),
            TaskSpec(
                "failsafe", self._failsafe_task, Restart.ALWAYS, True, None, "condition table"
            ),
            TaskSpec(
                "scan", self._scan_task, Restart.ON_FAILURE, False, None, "guards, driving, capture"
            ),
            TaskSpec(
                "watchdog", self._watchdog_task, Restart.ALWAYS, True, None, "systemd, stall thread"
            ),
            TaskSpec(
                "status", self._status_task, Restart.ALWAYS, False, None, "STATUS= and a log line"
            ),
        ]
        return rows + list(self.extra_tasks)

    def add_task(self, spec: TaskSpec) -> None:
        """One more row of the task table (before :meth:`run`)."""
        self.extra_tasks.append(spec)
        self.supervisor = Supervisor(self.task_table(), on_critical=self._on_critical)

    # ----------------------------------------------------------------------- running

    async def run(self) -> int:
        """Run until SIGTERM/SIGINT (exit 0) or a critical task fails (exit 1)."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            with contextlib.suppress(NotImplementedError, RuntimeError):
                loop.add_signal_handler(sig, self.request_stop, sig.name)
        for driver in d_all(self.drivers):
            add = getattr(driver, "add_health_listener", None)
            if add is not None:
                add(self._on_driver_health)
        stall = threading.Thread(target=self._stall_watch, name="loop-stall-watch", daemon=True)
        stall.start()
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        code = 0
        try:
            async with asyncio.TaskGroup() as tg:
                tg.create_task(self.supervisor.run(), name="supervisor")
                tg.create_task(self._ready_when_started(), name="ready")
                await self._stop.wait()
                await self._shutdown()
                raise _StopRequestedError
        except* _StopRequestedError:
            code = 0
        except* FacadebotError as group:
            log.critical("onboard daemon stops: %s", "; ".join(str(e) for e in group.exceptions))
            code = 1
        finally:
            self._stop.set()
            self.drivers.esc.neutral()
            self.notify.close()
            sys.setswitchinterval(switch_interval)
        return code

    def _on_driver_health(self, _driver: Driver) -> None:
        self._health_event.set()
        self._check_failsafe()

    def request_stop(self, why: str = "stop requested") -> None:
        log.info("onboard: %s; stopping", why)
        self.notify.stopping(f"stopping ({why})")
        self.drivers.esc.neutral()
        self._stop.set()

    async def _shutdown(self) -> None:
        """Neutral now, PTZ stopped, the capture write in progress finished — within the timeout."""
        self.drivers.esc.neutral()
        try:
            async with asyncio.timeout(self.cfg.runtime.shutdown_timeout_s):
                async with self.capturer.writing:  # a frame being written to the spool completes
                    pass
                if self.drivers.ptz.health.value in ("ok", "degraded"):
                    with contextlib.suppress(FacadebotError):
                        await self.drivers.ptz.stop()
        except TimeoutError:
            log.warning("shutdown: PTZ stop or a capture write did not finish in time")
        self._save()

    async def _ready_when_started(self) -> None:
        """READY=1 once every driver made its first connection attempt (or the timeout passed)."""
        try:
            async with asyncio.timeout(self.cfg.runtime.startup_timeout_s):
                while not all(_attempted(drv) for drv in d_all(self.drivers)):
                    self._health_event.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(self._health_event.wait(), 0.1)
        except TimeoutError:
            log.warning(
                "not every driver answered within %g s; ready anyway",
                self.cfg.runtime.startup_timeout_s,
            )
        self.notify.ready(self.status_line())
        log.info("onboard ready: %s", self.status_line())
        if self.cfg.scan.start == "auto" and self.mission.state == State.IDLE:
            self.fire("arm", "autostart ([scan] start = auto)")

    def _on_critical(self, name: str, err: BaseException) -> None:
        self.drivers.esc.neutral()
        self.mission.try_fire("failsafe", f"critical task {name} failed: {err}", self._now_s())
        self.notify.status(f"critical task {name} failed: {err}")

    # ----------------------------------------------------------------------- drivers and EKF

    async def _run_driver(self, driver: Driver) -> None:
        async with asyncio.TaskGroup() as tg:
            tg.create_task(driver.run())
            tg.create_task(self._pump(driver))

    async def _pump(self, driver: Driver) -> None:
        while True:
            msg = await driver.queue.get()
            if isinstance(msg, GpsFix):
                self.topics.publish("gps/fix", msg)
            elif isinstance(msg, Attitude):
                self.topics.publish("imu/attitude", msg)
            elif isinstance(msg, YawRate):
                self.topics.publish("imu/yaw_rate", msg)
            elif isinstance(msg, EscStatus):
                self.topics.publish("esc/status", msg)
                rpm_per_mps = self.cfg.vehicle.motor_rpm_per_mps
                if rpm_per_mps is not None and msg.esc_index == self.cfg.devices.can.esc_index:
                    self.topics.publish("wheel/speed", WheelSpeed(msg.t_ns, msg.rpm / rpm_per_mps))
            elif isinstance(msg, CameraFrame):
                self.topics.publish("camera/frame", msg)

    def _ekf_health(self) -> tuple[str, str]:
        h = self.ekf.health(self._now_s())
        return {"healthy": "ok", "degraded": "degraded"}.get(h.status, "lost"), h.reason

    async def _ekf_task(self) -> None:
        subs = [
            self.topics.subscribe(n, 64)
            for n in ("gps/fix", "imu/attitude", "imu/yaw_rate", "wheel/speed")
        ]
        min_period = 1.0 / self.cfg.runtime.pose_rate_hz
        last_pub = -math.inf
        queue: asyncio.Queue[Any] = asyncio.Queue(maxsize=256)

        async def merge(sub: Any) -> None:
            while True:
                msg = await sub.get()
                if queue.full():
                    queue.get_nowait()
                queue.put_nowait(msg)

        async with asyncio.TaskGroup() as tg:
            for sub in subs:
                tg.create_task(merge(sub))
            while True:
                try:
                    async with asyncio.timeout(0.05):  # ≥ 20 Hz by prediction
                        msg = await queue.get()
                    self.ekf.process(msg)
                except TimeoutError:
                    if self.ekf.t_s is not None:
                        self.ekf.predict_to(self._now_s())
                now = self._now_s()
                if self.ekf.position_initialized and now - last_pub >= min_period:
                    last_pub = now
                    self.topics.publish("pose", self._pose_message())

    def _pose_message(self) -> VehiclePose:
        p = self.ekf.pose()
        cov = self.ekf.covariance
        idx = (0, 1, 4)  # px, py, yaw in the EKF's state
        rows = [(float(cov[i, idx[0]]), float(cov[i, idx[1]]), float(cov[i, idx[2]])) for i in idx]
        c3 = (rows[0], rows[1], rows[2])
        h = self.ekf.health(self._now_s())
        return VehiclePose(
            self.clock(),
            p.x_m,
            p.y_m,
            p.yaw_rad,
            p.speed_mps,
            p.yaw_rate_radps,
            c3,
            p.lat_deg,
            p.lon_deg,
            h.status,
            h.reason,
        )

    # ----------------------------------------------------------------------- control

    async def _control_task(self) -> None:
        poses = self.topics.subscribe("pose", 2)
        while True:
            try:
                async with asyncio.timeout(0.1):
                    pose: VehiclePose = await poses.get()
            except TimeoutError:
                self._command(0.0, 0.0, "neutral: no pose for 0.1 s")
                continue
            self._control(pose)

    def _control(self, pose: VehiclePose) -> None:
        state = self.mission.state
        if self._escape is not None and state != State.FAILSAFE:
            self._escape = None  # resumed (or stopped) while still backing away
            self._replan_here = True
        if self.failsafe.tripped or not self.mission.moves:
            if self._escaping(pose):
                self.navigator.hold(self._now_s())
                return
            self._command(0.0, 0.0, f"neutral: {state.value}")
            self.navigator.hold(self._now_s())
            return
        if self._replan_here and state in (State.DRIVING, State.RETURNING):
            self._replan_here = False
            if state == State.DRIVING:
                self._replan_to_guard(pose)
            else:
                self._replan_return(pose)
        if state == State.MANUAL:
            throttle, steering = self.manual
            self._command(throttle, steering, "manual")
            return
        t = self._now_s()
        cmd = self.navigator.step(pose.x_m, pose.y_m, pose.yaw_rad, pose.speed_mps, t)
        if cmd.status == NavStatus.ARRIVED:
            self._command(0.0, 0.0, "neutral: arrived")
            where = "the guard" if state == State.DRIVING else "the start"
            self.fire("arrived", f"within {self.cfg.navigation.arrival_tolerance_m:g} m of {where}")
            if state == State.DRIVING:
                for listener in self.listeners:
                    listener.reached(len(self.source_guards()))
            return
        if cmd.status == NavStatus.STUCK:
            self._command(0.0, 0.0, "neutral: stuck")
            room = self._room_behind(pose)
            where = "on the way to the guard" if state == State.DRIVING else "on the way back"
            if room >= BACKUP_MIN_M:
                log.warning("stuck %s; backing up %.1f m", where, room)
                self.navigator.back_up(pose.x_m, pose.y_m, t, room)
            elif state == State.DRIVING:
                self._stuck(pose)
            else:
                self.fire("pause", "stuck on the way back to the start")
            return
        if cmd.status == NavStatus.BACKED_UP:
            self._command(0.0, 0.0, "neutral: backed up")
            if state == State.DRIVING:
                self._stuck(pose)
            else:
                self._replan_return(pose)
            return
        reason = "backing up" if cmd.status == NavStatus.BACKING else "navigator"
        self._command(cmd.throttle, cmd.steering, reason)

    def _escaping(self, pose: VehiclePose) -> bool:
        """Drive out of a geofence breach while it is the only condition tripped and the
        mission was driving (``[failsafe] fence_recovery``); False: hold as usual."""
        cfg = self.cfg.failsafe
        if (
            cfg.fence_recovery != "back_away"
            or self.mission.state != State.FAILSAFE
            or self.mission.failsafe_from not in (State.DRIVING, State.RETURNING)
        ):
            self._escape = None
            return False
        t = self._now_s()
        if self._escape is None:
            if self._escapes_left <= 0 or set(self.failsafe.tripped) != {"geofence"}:
                return False
            self._escapes_left -= 1
            escape = FenceEscape(
                self._keep_out,
                self._site,
                self.cfg.planning.clearance_m - cfg.geofence_tolerance_m,
                cfg.site_margin_m,
                cfg.fence_recovery_margin_m,
                cfg.fence_recovery_time_s,
                self.cfg.navigation.backup_speed_mps,
                self.cfg.vehicle.max_speed_mps,
            )
            why_not = escape.begin(pose.x_m, pose.y_m, pose.yaw_rad, t)
            if why_not is not None:
                log.warning(
                    "fence breach: holding (%s)", why_not, extra={"failsafe": "fence_recovery"}
                )
                self._escapes_left = 0
                return False
            way = "in reverse" if escape.reverse else "forward"
            log.warning(
                "fence breach: backing away %s, %.2f m in",
                way,
                escape.depth0_m,
                extra={"failsafe": "fence_recovery"},
            )
            for listener in self.listeners:
                listener.text("warning", f"Fence breach: backing away {way}")
            self._escape = escape
        elif set(self.failsafe.tripped) - {"geofence"}:
            log.warning(
                "fence breach: recovery stopped (%s)",
                self.failsafe.reason(),
                extra={"failsafe": "fence_recovery"},
            )
            self._escape = None
            return False
        command = self._escape.step(pose.x_m, pose.y_m, pose.yaw_rad, t)
        if command is None:
            outcome = self._escape.outcome
            self._escape = None
            if outcome == "out":
                log.info(
                    "fence breach: out, %.2f m clear",
                    self.cfg.failsafe.fence_recovery_margin_m,
                    extra={"failsafe": "fence_recovery"},
                )
                self._replan_here = True
            else:
                log.warning(
                    "fence breach: holding (%s)", outcome, extra={"failsafe": "fence_recovery"}
                )
                self._escapes_left = 0
            return False
        self._command(command[0], command[1], "fence recovery")
        return True

    def _replan_to_guard(self, pose: VehiclePose) -> None:
        """A new path from here to the current guard (after a fence recovery), or a skip."""
        cur = self.current
        if cur is None:
            return
        try:
            path = plan_path(self.scene, (pose.x_m, pose.y_m), cur.guard.xy)
        except GiveUpError as err:
            self._skip_guard(f"no path after the fence recovery: {err}")
            return
        self.navigator.set_path(path, self._now_s())

    def _room_behind(self, pose: VehiclePose) -> float:
        """Room to back up: clear of every building by the geofence's limit plus
        BACKUP_MARGIN_M (the body behind the pose)."""
        clear = (
            self.cfg.planning.clearance_m - self.cfg.failsafe.geofence_tolerance_m + BACKUP_MARGIN_M
        )
        return room_behind(
            self._keep_out, pose.x_m, pose.y_m, pose.yaw_rad, self.cfg.navigation.backup_m, clear
        )

    def _replan_return(self, pose: VehiclePose) -> None:
        """Backed up on the way back: a new path to the start from here, or a pause."""
        assert self.home is not None  # RETURNING has a path only with a home
        try:
            path = plan_path(self.scene, (pose.x_m, pose.y_m), self.home)
        except GiveUpError as err:
            self.fire("pause", f"stuck on the way back to the start: {err}")
            return
        self.navigator.set_path(path, self._now_s())

    def _stuck(self, pose: VehiclePose) -> None:
        """Stuck (and backed up, when configured) on the way to the guard: re-plan from here,
        or skip the guard once ``max_replans`` re-plans have not helped."""
        cur = self.current
        if cur is None:
            return
        if cur.replans < self.cfg.navigation.max_replans:
            cur.replans += 1
            log.warning(
                "stuck on the way to the guard; re-planning (%d of %d)",
                cur.replans,
                self.cfg.navigation.max_replans,
            )
            try:
                self.navigator.set_path(
                    plan_path(self.scene, (pose.x_m, pose.y_m), cur.guard.xy), self._now_s()
                )
                return
            except GiveUpError as err:
                log.warning("re-planning failed: %s", err)
        self._skip_guard(
            f"stuck {self.cfg.navigation.stuck_time_s:g} s without progress after {cur.replans} re-plans"
        )

    def _command(self, throttle: float, steering: float, reason: str) -> None:
        esc = self.drivers.esc
        if throttle == 0.0 and steering == 0.0:
            esc.keep_neutral()
        else:
            esc.set(throttle, steering)
            esc.send_now()
        self.topics.publish("drive/command", DriveCommand(self.clock(), throttle, steering, reason))

    # ----------------------------------------------------------------------- failsafe

    async def _failsafe_task(self) -> None:
        while True:
            self._check_failsafe()
            await asyncio.sleep(CONTROL_PERIOD_S)

    def _gcs_lost_reason(self) -> str | None:
        if self.gcs_link is None:
            return None
        st = self.gcs_link.state()
        if not st.lost:
            return None
        return f"no heartbeat for {st.heartbeat_age_s:.1f} s (timeout {self.cfg.gcs.link_timeout_s:g} s)"

    def _check_failsafe(self) -> None:
        t = self._now_s()
        before = dict(self.failsafe.tripped)
        tripped = self.failsafe.evaluate(self._failsafe_inputs(), t)
        for name in tripped.keys() - before.keys():
            for listener in self.listeners:
                listener.text("warning", f"Failsafe: {tripped[name]}")
        state = self.mission.state
        if (
            set(tripped) == {"gcs_lost"}
            and self.cfg.gcs.failsafe_action == "rtl"
            and state in (State.PLANNING, State.DRIVING, State.CAPTURING, State.HOLD, State.MANUAL)
        ):
            self.fire("rtl", tripped["gcs_lost"])  # ArduPilot FS_ACTION 1: return, not hold
            return
        if "gcs_lost" in tripped and state == State.RETURNING and len(tripped) == 1:
            return  # already on the way back
        if tripped:
            if state != State.IDLE and self._escape is None:
                self.drivers.esc.keep_neutral()
            if state not in (State.IDLE, State.FAILSAFE):
                self.fire("failsafe", self.failsafe.reason())
        elif state == State.FAILSAFE and self.failsafe.may_resume(t):
            if self.cfg.failsafe.resume == "auto":
                self.fire("cleared", f"healthy for {self.cfg.failsafe.resume_after_s:g} s")
            else:
                self.fire("cleared_hold", "healthy; waiting for the operator to continue")

    def _failsafe_inputs(self) -> FailsafeInputs:
        pose: VehiclePose | None = self.topics.latest("pose")
        distance = outside = None
        if pose is not None:
            pt = shapely.Point(pose.x_m, pose.y_m)
            distance = float(self._keep_out.distance(pt))
            outside = float(self._site.distance(pt))
        with self._stall_lock:
            stalled, self._stall_s = self._stall_s, None
        h = self.ekf.health(self._now_s())
        return FailsafeInputs(
            drivers={
                n: (drv.health.value, drv.health_reason) for n, drv in self.drivers.named().items()
            },
            gps_fix_alive=self.topics.alive("gps/fix"),
            ekf_health=h.status,
            ekf_reason=h.reason,
            gcs_enabled=self.gcs_link is not None and self.cfg.gcs.failsafe_enabled,
            gcs_lost_reason=self._gcs_lost_reason(),
            building_distance_m=distance,
            outside_site_m=outside or 0.0,
            clearance_m=self.cfg.planning.clearance_m,
            loop_stalled_s=stalled,
        )

    def _stall_watch(self) -> None:
        """Thread: neutral from here when the loop has not beaten for loop_stall_s; the stall's
        length is handed to the failsafe once the loop runs again."""
        limit_ns = int(self.cfg.failsafe.loop_stall_s * 1e9)
        self._beat_ns = self.clock()
        worst_ns = 0
        while not self._stop.is_set():
            timebase.sleep(limit_ns * 1e-9 / 4)
            age = self.clock() - self._beat_ns
            if age > limit_ns:
                if worst_ns == 0:
                    self.drivers.esc.neutral_from_thread()
                    log.error(
                        "main loop stalled for over %.2f s: neutral sent from the watchdog thread",
                        age * 1e-9,
                    )
                worst_ns = max(worst_ns, age)
            elif worst_ns:
                with self._stall_lock:
                    self._stall_s = max(self._stall_s or 0.0, worst_ns * 1e-9)
                worst_ns = 0

    # ----------------------------------------------------------------------- the scan

    async def _scan_task(self) -> None:
        while True:
            state = self.mission.state
            if (
                state == State.ARMED
                and self.cfg.scan.start == "auto"
                and self.failsafe.may_resume(self._now_s())
            ):
                self.fire("start", "every input healthy")
            elif state == State.PLANNING:
                await self._plan_next()
            elif state == State.CAPTURING:
                await self._capture_next()
            elif state == State.RETURNING and self._return_path_for != self.mission.history[-1]:
                await self._plan_return()
            else:
                self._state_changed.clear()
                with contextlib.suppress(TimeoutError):
                    async with asyncio.timeout(0.2):
                        await self._state_changed.wait()
                continue
            await asyncio.sleep(0)

    async def _plan_return(self) -> None:
        """RETURNING: a path back to where the scan started (or the robot armed)."""
        self._return_path_for = self.mission.history[-1]
        pose: VehiclePose | None = self.topics.latest("pose")
        if pose is None or self.home is None:
            self.fire("pause", "no pose or no start position to return to")
            return
        try:
            path = await asyncio.to_thread(plan_path, self.scene, (pose.x_m, pose.y_m), self.home)
        except GiveUpError as err:
            self.fire("pause", f"no path back to the start: {err}")
            return
        self.navigator.set_path(path, self._now_s())
        log.info(
            "returning to the start (%.1f, %.1f) m: %.1f m", *self.home, self.navigator.length_m
        )

    async def _plan_next(self) -> None:
        pose: VehiclePose | None = self.topics.latest("pose")
        if pose is None:
            await asyncio.sleep(0.1)
            return
        if self.current is None:
            guard = await asyncio.to_thread(self.source.next_guard, (pose.x_m, pose.y_m))
            if self.mission.state != State.PLANNING:
                return
            if guard is None:
                await self._complete_passes(self.walls_captured - self.passes_sent)
                self.fire("done", f"coverage {100 * self.source.coverage.fraction:.1f} %")
                self._save()
                return
            # Here, not when the last guard was captured: next_guard has just dropped the
            # guards no longer worth a visit, and the passes a scan's end completes go out
            # together, the longest first.
            await self._complete_passes(
                walls_complete(self.scene, self.source.coverage, self.source) & self.walls_captured
            )
            self.current = CurrentGuard(guard)
            log.info(
                "next guard (%.1f, %.1f) m, gain %.2f, %d spans",
                guard.x_m,
                guard.y_m,
                guard.gain,
                len(guard.spans),
            )
        try:
            path = await asyncio.to_thread(
                plan_path, self.scene, (pose.x_m, pose.y_m), self.current.guard.xy
            )
        except GiveUpError as err:
            self._skip_guard(f"no path: {err}")
            return
        self.navigator.set_path(path, self._now_s())
        self._save()
        self.fire(
            "guard",
            f"({self.current.guard.x_m:.1f}, {self.current.guard.y_m:.1f}) m, path {self.navigator.length_m:.1f} m",
        )

    async def _capture_next(self) -> None:
        cur = self.current
        pose: VehiclePose | None = self.topics.latest("pose")
        if cur is None or pose is None:
            self.fire("skip", "no guard or no pose at capture")
            return
        shots = plan_shots(
            self._capture_guard(cur.guard),
            self.walls,
            x_m=pose.x_m,
            y_m=pose.y_m,
            yaw_rad=pose.yaw_rad,
            fov_h_deg=self.cfg.camera.fov_h_deg,
            overlap=self.cfg.scan.overlap,
            pan_limit_deg=self.cfg.scan.pan_limit_deg,
            mount_height_m=self.cfg.camera.mount_height_m,
            mount_forward_m=self.cfg.camera.mount_forward_m,
            fov_v_deg=self.cfg.camera.fov_v_deg,
            max_rows=self.cfg.scan.tilt_rows_max,
            tilt_max_deg=self.cfg.scan.tilt_max_deg,
            min_seen=self.cfg.scan.tilt_rows_min_seen,
        )
        per_shot = self.cfg.scan.frames_per_shot
        todo = [
            s
            for s in shots
            if cur.frames_done.get((s.span_index, s.shot), 0) < per_shot
            and s.wall_id not in self.passes_sent  # that wall's pass is over (scan.py)
        ]
        if not todo:
            added = await asyncio.to_thread(self.source.deposit, cur.guard)
            log.info(
                "guard captured: %d shots, coverage +%.2f → %.1f %%",
                len(shots),
                added,
                100 * self.source.coverage.fraction,
            )
            self.current = None
            self._save()
            self.fire("captured", f"{len(shots)} shots")  # planning marks the passes complete
            return
        shot = todo[0]
        key = (shot.span_index, shot.shot)

        def frame_written(meta: CaptureMeta) -> None:
            self.captures_total += 1
            cur.frames_done[key] = cur.frames_done.get(key, 0) + 1
            cur.last_seq = meta.seq
            self.walls_captured.add(shot.wall_id)
            self._save()

        wall = next(w for w in self.walls if w.id == shot.wall_id)
        try:
            await self.capturer.take(
                shot,
                wall,
                cur.guard,
                len(self.source_guards()),
                already=cur.frames_done.get(key, 0),
                still_capturing=lambda: self.mission.state == State.CAPTURING,
                on_frame=frame_written,
            )
        except (RetryLaterError, OSError) as err:
            cur.failures += 1
            log.warning(
                "shot %s of wall %d failed (%d): %s", shot.shot, shot.wall_id, cur.failures, err
            )
            if cur.failures > self.cfg.scan.shot_retries:
                self._skip_guard(f"shot failed {cur.failures} times: {err}")
            return
        cur.failures = 0

    def _capture_guard(self, guard: Guard) -> Guard:
        """``guard`` with its spans as captured: widened where they meet another guard's with
        less than ``[scan] joint_overlap_m`` in common (a tour's every other guard; the online
        planner's, those before it)."""
        margin = self.cfg.scan.joint_overlap_m
        if margin <= 0:
            return guard
        pool: list[Guard] = getattr(self.source, "tour", None) or self.source_guards()
        others = [g for g in pool if g.xy.tolist() != guard.xy.tolist()]
        return widen_at_joints(guard, others, self.walls, margin)

    def source_guards(self) -> list[Guard]:
        guards: list[Guard] = getattr(self.source, "guards", [])
        return guards

    async def _complete_passes(self, walls: set[int]) -> None:
        """Mark the passes over ``walls`` complete (those not yet sent), the longest first: a
        scan ends with several walls complete at once, the worker starts the first it hears
        of, and its last mosaic is done soonest when the longest job starts first."""
        for wall_id in sorted(
            walls - self.passes_sent, key=lambda w: (-self.sink.pass_frames(w), w)
        ):
            await self._pass_complete(wall_id)

    async def _pass_complete(self, wall_id: int) -> None:
        await asyncio.to_thread(self.sink.mark_pass_complete, wall_id)
        self.passes_sent.add(wall_id)
        self._save()
        log.info("wall %d: pass complete", wall_id)

    def _skip_guard(self, reason: str) -> None:
        cur = self.current
        if cur is not None:
            self.skipped_guards.append(
                {"x_m": cur.guard.x_m, "y_m": cur.guard.y_m, "reason": reason}
            )
            log.warning("guard (%.1f, %.1f) skipped: %s", cur.guard.x_m, cur.guard.y_m, reason)
            skip = getattr(self.source, "skip", None)
            if skip is not None:  # a tour would serve the same guard again
                skip(cur.guard)
        self.current = None
        self._save()
        self.mission.try_fire("skip", reason, self._now_s())
        self._state_changed.set()

    # ----------------------------------------------------------------------- state

    def _save(self) -> None:
        self.store.save(
            {
                "source": self.source.save(),
                "current": self.current.to_dict() if self.current is not None else None,
                "passes_sent": sorted(self.passes_sent),
                "walls_captured": sorted(self.walls_captured),
                "captures_total": self.captures_total,
                "skipped_guards": self.skipped_guards,
                "home": list(self.home) if self.home is not None else None,
                "history": [c.to_dict() for c in self.mission.history],
            }
        )

    def _restore(self) -> None:
        state = self.store.load()
        if state is None:
            return
        self.source.restore(state["source"])
        self.passes_sent = set(state.get("passes_sent", []))
        self.walls_captured = set(state.get("walls_captured", []))
        self.captures_total = int(state.get("captures_total", 0))
        self.skipped_guards = list(state.get("skipped_guards", []))
        home = state.get("home")
        self.home = (float(home[0]), float(home[1])) if home else None
        cur = state.get("current")
        if cur is not None:
            from facadebot.planning.guards import make_guard
            from facadebot.planning.plan import goodness_params

            guard = make_guard(
                self.scene,
                goodness_params(self.cfg.planning, self.cfg.camera),
                (cur["x_m"], cur["y_m"]),
                cur["gain"],
            )
            done = {(int(a), int(b)): int(n) for a, b, n in cur["frames_done"]}
            self.current = CurrentGuard(
                guard, done, int(cur.get("replans", 0)), last_seq=int(cur.get("last_seq", -1))
            )
            self._count_unrecorded_frames(self.current)
        log.info(
            "resumed from %s: coverage %.1f %%, %d guards done%s",
            self.store.path,
            100 * self.source.coverage.fraction,
            len(self.source_guards()),
            f", guard in progress with {sum(self.current.frames_done.values())} frames on disk"
            if self.current
            else "",
        )

    def _count_unrecorded_frames(self, cur: CurrentGuard) -> None:
        """Frames of ``cur`` written to the spool after the last one the state recorded (the
        daemon was killed between the two writes) count as taken."""
        index = len(self.source_guards())
        spans = {(s.s0_m, s.s1_m): k for k, s in enumerate(self._capture_guard(cur.guard).spans)}
        for meta in self.sink.captures_after(cur.last_seq):
            k = spans.get(meta.span_m)
            if meta.guard_id != index or k is None:
                continue
            cur.frames_done[(k, meta.shot)] = cur.frames_done.get((k, meta.shot), 0) + 1
            self.captures_total += 1
            cur.last_seq = meta.seq
            self.walls_captured.add(meta.wall.id)
            log.info(
                "frame %d of shot %d was on disk but not recorded: counted", meta.seq, meta.shot
            )

    # ----------------------------------------------------------------------- watchdog and status

    async def _watchdog_task(self) -> None:
        period = CONTROL_PERIOD_S
        ping_every = (self.notify.watchdog_s or 0.0) / 2.0
        last_ping = -math.inf
        while True:
            self._beat_ns = self.clock()
            now = self._now_s()
            healthy, _why = self.supervisor.healthy()
            if ping_every and healthy and now - last_ping >= ping_every:
                self.notify.watchdog()
                last_ping = now
            await asyncio.sleep(period)

    async def _status_task(self) -> None:
        last = ""
        while True:
            line = self.status_line()
            if line != last:
                self.notify.status(line)
                last = line
            self._log_estimator()
            await asyncio.sleep(STATUS_PERIOD_S)

    def _log_estimator(self) -> None:
        """The EKF's state of mind for the operator's log — σ, health, what each sensor gave —
        when its health changes, and once a minute."""
        if not self.ekf.position_initialized:
            return
        h = self.ekf.health(self._now_s())
        now = self._now_s()
        if h.status == self._ekf_logged[0] and now - self._ekf_logged[1] < 60.0:
            return
        self._ekf_logged = (h.status, now)
        counts = self.ekf.counts()
        log.info(
            "ekf: %s (%s), position σ %.2f m; gps %s",
            h.status,
            h.reason,
            self.ekf.pose().position_sigma_m,
            counts["gps"],
            extra={"ekf_counts": counts, "ekf_health": h.status},
        )

    def status_line(self) -> str:
        s = self.mission.state.value
        cov = 100 * self.source.coverage.fraction
        extra = f"; {self.failsafe.reason()}" if self.failsafe.tripped else ""
        return f"{s}: coverage {cov:.1f} %, {self.capturer.frames_written} captures{extra}"

    def status(self) -> dict[str, Any]:
        """Everything a person or the ground station wants to know, as JSON-able values."""
        healthy, why = self.supervisor.healthy()
        return {
            "state": self.mission.state.value,
            "healthy": healthy,
            "healthy_reason": why,
            "coverage": round(self.source.coverage.fraction, 4),
            "captures": self.capturer.frames_written,
            "failsafe": dict(self.failsafe.tripped),
            "tasks": self.supervisor.snapshot(),
            "topics": self.topics.snapshot(),
            "history": [c.to_dict() for c in self.mission.history][-20:],
        }

    # ----------------------------------------------------------------------- helpers

    def fire(self, event: str, reason: str) -> None:
        """Take the mission transition of ``event`` if the state allows it (else nothing)."""
        change = self.mission.try_fire(event, reason, self._now_s())
        if change is None:
            return
        self._state_changed.set()
        if change.source == State.FAILSAFE:
            self._escapes_left = ESCAPES_PER_FAILSAFE
        if not self.mission.moves:
            self.drivers.esc.neutral()
        if event in ("start", "arm") and self.home is None:
            pose: VehiclePose | None = self.topics.latest("pose")
            if pose is not None:
                self.home = (pose.x_m, pose.y_m)
        if event in ("manual", "auto", "hold"):
            self.manual = (0.0, 0.0)
        for listener in self.listeners:
            listener.transition(change)

    def _now_s(self) -> float:
        return self.clock() * 1e-9


class _StopRequestedError(Exception):
    """Raised inside the TaskGroup to end it after a clean shutdown."""


def d_all(drivers: RobotDrivers) -> list[Driver]:
    return list(drivers.all())


def _attempted(driver: Driver) -> bool:
    """The driver opened its link or failed to: its first connection attempt is made."""
    return (
        driver.health.value != "starting" or driver.health_reason == "link open, waiting for data"
    )


__all__ = ["CaptureSink", "Onboard"]
