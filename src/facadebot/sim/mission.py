"""The simulated mission: the simulator, a zenoh router, the worker and the unmodified onboard
daemon, each its own process, run until the scan is complete and every wall is mosaicked.

``facadebot sim mission`` (and ``make demo``) call :func:`run_mission`:

1. ``facadebot sim devices`` builds the world and its devices (:func:`.launch.launch`, with
   its readiness handshake) and writes the robot config for them;
2. ``facadebot zenoh-router`` on a free loopback port: the daemon and the worker both
   connect to it, as robots and workers meet in the field (and a link outage is the router
   going away);
3. ``facadebot worker`` with its store in OUT;
4. ``facadebot onboard`` with the simulator's robot config, its zenoh session pointed at the
   router (and its ground-station link at ``--gcs``);
5. the harness follows the daemon's state file and the simulator's truth log: it acts on the
   scenario's harness events (``worker_kill``: kill -9 and restart the worker;
   ``link_down``: stop the router for the event's duration), and waits until the mission is
   complete and the robot's spool is empty (every capture stored by the worker), stops the
   daemon and the simulator (the truck's part is done), then waits until the worker has
   built (or failed) every wall's mosaic;
6. everything is stopped cleanly (SIGTERM / SIGINT, in the reverse order) and the run is
   scored (:mod:`.report`): ``mission.json``, ``track.csv``, ``report.html``.

Every process's log is kept in ``OUT/logs``. Ctrl-C stops the processes and scores what
there is.

Time: ``[sim] realtime_factor`` (or ``--speed``, :attr:`MissionOptions.speed`) simulated
seconds per real second. The simulator and the daemon are started with the same
:mod:`facadebot.timebase` (``FACADEBOT_TIME_SCALE`` and one ``FACADEBOT_TIME_EPOCH_NS``, so that
their monotonic timestamps compare); the router and the worker are not: the router only relays
(its lease is a link's, in real time) and the worker's work — storing, mosaicking — is
computation that takes what it takes, with no period or timeout tied to the truck's. The
harness's own scan timeout and its scheduled events (a link down for 30 s) are in simulated
time; the spool drain and the mosaics (the worker's) are waited for in real time, and so are
process starts and stops. ``mission.json``'s ``clock`` says the factor asked, the factor
achieved (simulated seconds the simulator stepped per real second), the steps it dropped and
the frames it skipped, and each process's share of a core during the scan.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w

from facadebot import timebase
from facadebot.config import SimConfig, load_config
from facadebot.config.schema import RobotConfig, SimSection
from facadebot.errors import GiveUpError, InputError

from .launch import SimProcess, launch

log = logging.getLogger(__name__)

POLL_S = 0.5
STORE_POLL_S = 5.0
"""How often the worker's store is asked for its walls (a ``worker status`` process: ~0.6 s
of CPU each, a third of a core at 2 s)."""
STOP_TIMEOUT_S = 15.0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass
class Child:
    """A ``facadebot`` subcommand running as a child process with its log in a file."""

    name: str
    args: list[str]
    log: Path
    env: dict[str, str] = field(default_factory=dict)
    """Added to the harness's environment (the clock, for the daemon)."""
    nice: int = 0
    """How much nicer than the harness it runs (the processes it starts inherit it)."""
    proc: subprocess.Popen[bytes] | None = None
    starts: int = 0

    def start(self) -> None:
        self.log.parent.mkdir(parents=True, exist_ok=True)
        with open(self.log, "ab") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "facadebot.cli", *self.args],
                stdout=out,
                stderr=out,
                env={**os.environ, "PYTHONUNBUFFERED": "1", **self.env},
            )
        if self.nice:  # set before it has started processes of its own (they inherit it)
            with contextlib.suppress(OSError):
                mine = os.getpriority(os.PRIO_PROCESS, 0)
                os.setpriority(os.PRIO_PROCESS, self.proc.pid, min(19, mine + self.nice))
        self.starts += 1
        log.info("started %s (pid %d)", self.name, self.proc.pid)

    @property
    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        if self.alive:
            assert self.proc is not None
            self.proc.kill()
            self.proc.wait()

    def stop(self, sig: int = signal.SIGTERM) -> int | None:
        """Stop with ``sig`` (then SIGKILL after the timeout); the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %g s: killed", self.name, STOP_TIMEOUT_S)
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


@dataclass
class MissionOptions:
    out: Path
    world: Path | None = None
    target: str | None = None
    scenario: str | None = None
    sim_config: Path | None = None
    start: str | None = None
    seed: int | None = None
    gcs: str | None = None
    """A ground-station URL for the daemon's link (e.g. udpout:127.0.0.1:14550)."""
    timeout_s: float = 900.0
    """The scan's, in simulated seconds."""
    mosaic_timeout_s: float = 600.0
    """The spool drain's and the mosaics', each in real seconds (the worker's time)."""
    speed: float | None = None
    """Simulated seconds per real second (default: the sim config's ``realtime_factor``)."""


@dataclass
class MissionRun:
    """What the harness saw, for the report."""

    options: MissionOptions
    devices: dict[str, Any] = field(default_factory=dict)
    robot_config: Path | None = None
    store: Path | None = None
    state_file: Path | None = None
    harness_events: list[dict[str, Any]] = field(default_factory=list)
    outcome: str = "running"
    """complete, timeout, interrupted, or the failure."""
    clock: timebase.Timebase = field(default_factory=timebase.Timebase)
    """The simulator's and the daemon's clock; the harness's scan timeout and events too."""
    t_start_s: float = 0.0
    """On :attr:`clock`."""
    t_start_wall_s: float = 0.0
    t_complete_s: float | None = None
    """Simulated seconds from the start to the scan's completion."""
    t_mosaics_s: float | None = None
    """Real seconds from the start until every mosaic was done."""
    t_scan_end_wall_s: float | None = None
    """Real seconds from the start to the scan's end: complete, timed out or failed."""
    cpu_s: dict[str, float] = field(default_factory=dict)
    """CPU seconds (user + system) each process used from its start to the scan's end."""
    exit_codes: dict[str, int | None] = field(default_factory=dict)
    restarts: dict[str, int] = field(default_factory=dict)


def sim_arguments(o: MissionOptions) -> list[str]:
    args = [str(o.world)] if o.world is not None else []
    for flag, value in (
        ("--target", o.target),
        ("--config", o.sim_config),
        ("--scenario", o.scenario),
        ("--seed", o.seed),
        ("--speed", o.speed),
    ):
        if value is not None:
            args += [flag, str(value)]
    if o.start is not None:
        args.append(f"--start={o.start}")
    return args + can_bus_arguments(o)


def sim_settings(o: MissionOptions) -> SimSection:
    """The ``[sim]`` section the simulator will run with (its defaults without a config)."""
    config = SimConfig() if o.sim_config is None else load_config(o.sim_config, "sim")
    assert isinstance(config, SimConfig)
    return config.sim


def can_bus_arguments(o: MissionOptions) -> list[str]:
    """``--can-port`` of a simulated CAN bus no other simulator on this host holds: two
    missions at once must not share one (each truck would obey both daemons)."""
    from .devices import free_can_port

    sim = sim_settings(o)
    return ["--can-port", str(free_can_port(sim.can_channel, sim.can_port))]


def realtime_factor(o: MissionOptions) -> float:
    """``--speed``, else the sim config's ``[sim] realtime_factor`` (1 without a config)."""
    if o.speed is not None:
        if not (0.0 < o.speed <= timebase.MAX_SCALE):
            raise InputError(f"--speed must be in (0, {timebase.MAX_SCALE:g}] (got {o.speed:g})")
        return o.speed
    return sim_settings(o).realtime_factor


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds of a running process (``/proc/PID/stat``), None if gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def robot_config_for(sim_robot: Path, router: str, gcs: str | None, out: Path) -> Path:
    """The simulator's robot config with its zenoh session pointed at the router."""
    config = load_config(sim_robot, kind="robot")
    assert isinstance(config, RobotConfig)
    data = config.model_dump(mode="json", exclude_none=True)
    data["zenoh"].update({"mode": "peer", "connect": [router], "listen": ["tcp/127.0.0.1:0"]})
    data["capture"]["robot_id"] = "sim-truck"
    if gcs is not None:
        data["gcs"]["url"] = gcs
    path = out / "robot.toml"
    path.write_text(
        "# The onboard daemon's config for this simulated mission (facadebot sim mission).\n"
        + tomli_w.dumps(data)
    )
    load_config(path, kind="robot")  # it must validate as it is written
    return path


WORKER_NICE = 10
"""The worker's niceness here: on the robot it is another computer's work; here it shares the
machine with the simulator and the daemon, which stand in for the truck's hardware and its own
computer and must keep real time (a mosaic's registration runs on every core)."""


def worker_config_for(store: Path, router: str, out: Path) -> Path:
    path = out / "worker.toml"
    doc = {
        "zenoh": {"mode": "peer", "connect": [router], "listen": ["tcp/127.0.0.1:0"]},
        "store": {"dir": str(store)},
        # Two walls at a time: on a 2-core machine a wall's mosaic (a minute or more) would
        # otherwise queue the next behind it while the truck drives on.
        "worker": {"processes": 2},
        "logging": {"level": "info"},
    }
    path.write_text("# The mosaic worker of this simulated mission.\n" + tomli_w.dumps(doc))
    load_config(path, kind="worker")
    return path


def mission_state(state_file: Path) -> str | None:
    """The daemon's mission state from its state file (the last transition's target)."""
    try:
        doc = json.loads(state_file.read_text())
    except (OSError, ValueError):
        return None
    history = doc.get("state", {}).get("history") or []
    return str(history[-1]["to"]) if history else None


class TruthTail:
    """Reads the simulator's truth log as it grows (harness events)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.offset = 0

    def new_events(self) -> list[dict[str, Any]]:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return []
        cut = data.rfind(b"\n") + 1
        self.offset += cut
        out = []
        for line in data[:cut].splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if row.get("type") == "event":
                out.append(row)
        return out


def run_mission(
    options: MissionOptions, progress: Callable[[str], None] = lambda line: None
) -> MissionRun:
    """Run the mission (see the module docstring); the processes are stopped on return."""
    out = options.out
    logs = out / "logs"
    run = MissionRun(options)
    run.clock = clock = timebase.Timebase(realtime_factor(options), time.monotonic_ns())
    run.t_start_s, run.t_start_wall_s = clock.monotonic(), time.monotonic()
    sim: SimProcess | None = None
    children: list[Child] = []
    try:
        progress(
            "starting the simulator"
            + ("" if clock.real else f" (simulated time at {clock.scale:g}× real time)")
        )
        sim = launch(
            out / "sim", *sim_arguments(options), log=logs / "sim.log", env=clock.environ()
        )
        run.devices = sim.devices
        router_ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        router = Child("router", ["zenoh-router", "--listen", router_ep], logs / "router.log")
        run.store = out / "store"
        worker = Child(
            "worker",
            ["worker", "--config", str(worker_config_for(run.store, router_ep, out))],
            logs / "worker.log",
            nice=WORKER_NICE,
        )
        run.robot_config = robot_config_for(
            Path(sim.devices["robot_config"]), router_ep, options.gcs, out
        )
        robot = load_config(run.robot_config, kind="robot")
        assert isinstance(robot, RobotConfig)
        run.state_file = robot.runtime.state_dir / "mission.json"
        daemon = Child(
            "onboard",
            ["--log-json", "-v", "onboard", "--config", str(run.robot_config)],
            logs / "onboard.log",
            env=clock.environ(),
        )
        children = [router, worker, daemon]
        for child in children:
            child.start()
        progress("router, worker and daemon started; the truck is on its way")
        _follow(run, sim, router, worker, daemon, progress)
        run.t_scan_end_wall_s = time.monotonic() - run.t_start_wall_s
        procs: dict[str, Any] = {c.name: c.proc for c in children} | {"sim": sim.proc}
        for name, proc in procs.items():
            used = None if proc is None else cpu_seconds(proc.pid)
            if used is not None:
                run.cpu_s[name] = round(used, 1)
        if run.outcome == "complete":
            _await_spool_drained(run, robot, progress)
            # The truck's part is done: stop it and its devices, so that the mosaics have
            # the machine (on 2 cores the simulator alone takes a third of one).
            run.exit_codes[daemon.name] = daemon.stop(signal.SIGTERM)
            run.devices["summary"] = sim.stop()
            sim = None
            _await_mosaics(run, progress)
    except KeyboardInterrupt:
        run.outcome = "interrupted"
    except (GiveUpError, InputError) as err:
        run.outcome = f"failed: {err}"
        raise
    finally:
        for child in reversed(children):
            run.exit_codes[child.name] = child.stop(signal.SIGTERM)
            run.restarts[child.name] = max(0, child.starts - 1)
        if sim is not None:
            try:
                run.devices["summary"] = sim.stop()
            except GiveUpError as err:
                log.warning("%s", err)
    return run


def _follow(
    run: MissionRun,
    sim: SimProcess,
    router: Child,
    worker: Child,
    daemon: Child,
    progress: Callable[[str], None],
) -> None:
    """Until the daemon says complete (or the timeout): act on the harness events."""
    assert run.state_file is not None
    tail = TruthTail(Path(run.devices["truth"]))
    router_back_at: float | None = None
    last_state = None
    clock = run.clock  # simulated time: the scan's timeout and the events' durations
    deadline = clock.monotonic() + run.options.timeout_s
    while True:
        now = clock.monotonic()
        state = mission_state(run.state_file)
        if state != last_state and state is not None:
            progress(f"mission: {state}")
            last_state = state
        if state == "complete" and router_back_at is None:  # (a link still down: its end)
            run.outcome = "complete"
            run.t_complete_s = now - run.t_start_s
            return
        if not daemon.alive:
            run.outcome = (
                f"failed: the onboard daemon exited ({daemon.proc and daemon.proc.returncode})"
            )
            return
        if now > deadline:
            run.outcome = "timeout"
            return
        for event in tail.new_events():
            if event.get("event") != "harness":
                continue
            name = event.get("name")
            run.harness_events.append({**event, "harness_t_s": round(now - run.t_start_s, 3)})
            if name == "worker_kill":
                progress("harness: worker killed (kill -9) and restarted")
                worker.kill()
                worker.start()
            elif name == "link_down":
                duration = float(event.get("duration_s") or 30.0)
                progress(f"harness: link to the worker down for {duration:g} s")
                router.kill()
                router_back_at = now + duration
        if router_back_at is not None and now >= router_back_at:
            progress("harness: link to the worker back")
            router.start()
            router_back_at = None
        if not worker.alive and worker.starts and run.outcome == "running":
            log.warning("the worker exited; restarting it")
            worker.start()
        time.sleep(POLL_S)


def store_walls(store: Path) -> list[dict[str, Any]]:
    """``facadebot worker status --store STORE --json``'s walls (empty while there is none)."""
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "worker",
            "status",
            "--store",
            str(store),
            "--json",
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    if result.returncode != 0:
        return []
    walls: list[dict[str, Any]] = json.loads(result.stdout).get("walls", [])
    return walls


def _await_spool_drained(
    run: MissionRun, robot: RobotConfig, progress: Callable[[str], None]
) -> None:
    """Until the robot's spool holds no capture (each one acknowledged by the worker, so
    stored), or the mosaic timeout; the daemon keeps streaming meanwhile."""
    frames = Path(robot.spool.dir) / "frames"
    deadline = time.monotonic() + run.options.mosaic_timeout_s
    said = False
    while time.monotonic() < deadline:
        left = len(list(frames.glob("*.cap"))) if frames.is_dir() else 0
        if not left:
            return
        if not said:
            progress(f"{left} captures still in the robot's spool: streaming them")
            said = True
        time.sleep(POLL_S)
    progress("the spool did not drain within the mosaic timeout")


def _await_mosaics(run: MissionRun, progress: Callable[[str], None]) -> None:
    """Until every wall with frames has its mosaic done or failed (or the timeout)."""
    assert run.store is not None
    deadline = time.monotonic() + run.options.mosaic_timeout_s
    progress("waiting for the worker's mosaics")
    last = ""
    while time.monotonic() < deadline:
        walls = store_walls(run.store)
        states = {w["wall"]: w["mosaic"]["state"] for w in walls}
        line = ", ".join(f"wall {k} {v}" for k, v in sorted(states.items()))
        if line != last:
            progress(f"mosaics: {line}")
            last = line
        if walls and all(s in ("done", "failed") for s in states.values()):
            run.t_mosaics_s = time.monotonic() - run.t_start_wall_s
            return
        time.sleep(STORE_POLL_S)
    run.outcome = "complete (mosaics timed out)"
