"""The onboard daemon as its own process against the simulator's devices on real transports.

pty GPS and VISCA, a TTL-0 udp_multicast CAN bus with the mock ESC and servo nodes driving the
simulated truck, the MAVLink sensor board on loopback UDP, the camera as MJPEG over HTTP. The
scenarios of issue 12 item 11, each asserting what the daemon did from outside it (its log,
the CAN bus, the spool, systemd's socket, the simulator's truth).

One simulator and daemon serve the module's sequence (first guard, then faults in a row while
it drives on); the kill-and-restart test has its own pair. The latencies printed here are
indications; the figures are bench/runtime.py's.
"""

from __future__ import annotations

import signal
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from facadebot.camera_geometry import project
from facadebot.worker.prediction import frame_camera

from .onboard_harness import (
    CanTap,
    Daemon,
    NotifySocket,
    operator_robot_config,
    spool_captures,
    start_daemon,
    start_sim,
    wait_for,
)

GROUP_INDEX = 1


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, object]]:
    out = tmp_path_factory.mktemp("hil")
    sim = start_sim(out / "sim")
    tap = CanTap(sim.devices["can"]["channel"], sim.devices["can"]["port"])
    notify = NotifySocket(out / "notify.sock")
    daemon = start_daemon(Path(sim.devices["robot_config"]), out / "onboard.log", notify=notify)
    try:
        yield {"sim": sim, "tap": tap, "notify": notify, "daemon": daemon, "out": out}
    finally:
        daemon.stop()
        tap.close()
        notify.close()
        sim.stop()


def driving(m: dict[str, object], timeout_s: float = 60.0) -> int:
    """Wait until the truck drives (its speed in the simulator's truth); the time, ns."""
    sim = m["sim"]
    wait_for(lambda: sim.state()["speed_mps"] > 0.4, timeout_s, "the truck to drive")  # type: ignore[attr-defined]
    return time.monotonic_ns()


def test_ready_status_and_watchdog_reach_systemd(mission: dict[str, object]) -> None:
    notify: NotifySocket = mission["notify"]  # type: ignore[assignment]
    wait_for(lambda: any(m.startswith("READY=1") for m in notify.messages), 30, "READY=1")
    wait_for(lambda: "WATCHDOG=1" in notify.messages, 10, "a watchdog ping")
    ready = next(m for m in notify.messages if m.startswith("READY=1"))
    assert "STATUS=" in ready


def test_the_daemon_reaches_a_guard_and_captures_the_spans_it_covers(
    mission: dict[str, object],
) -> None:
    daemon: Daemon = mission["daemon"]  # type: ignore[assignment]
    sim = mission["sim"]
    wait_for(lambda: daemon.reached("capturing"), 90, "arrival at the first guard")
    wait_for(lambda: daemon.logged("guard captured"), 60, "the first guard's capture")
    guard_msg = daemon.logged("next guard")
    assert guard_msg is not None
    metas = spool_captures(Path(sim.devices["robot_config"]).parent / "spool")  # type: ignore[attr-defined]
    first = [m for m in metas if m.guard_id == 0]
    assert first, "no capture of the first guard in the spool"
    assert len(first) % 3 == 0  # [scan] frames_per_shot = 3
    seqs = [m.seq for m in metas]
    assert seqs == sorted(set(seqs))
    for meta in first:
        # The camera was aimed at its span: the span's centre, half-way up the wall, projects
        # into the frame from the pose and PTZ angles the metadata records.
        wall = meta.wall
        a, b = np.array(wall.start_m), np.array(wall.end_m)
        s = sum(meta.span_m) / 2.0
        centre = a + (b - a) / np.linalg.norm(b - a) * s
        pose = frame_camera(meta)  # the worker's: the pose and head angles the frame records
        uv, depth = project(
            meta.camera.intrinsics(), pose, [[*centre, min(wall.height_m / 2, 6.0)]]
        )
        assert depth[0] > 0
        assert 0 <= uv[0, 0] < meta.camera.width
        assert -0.25 * meta.camera.height <= uv[0, 1] < 1.25 * meta.camera.height


def test_gps_unplugged_mid_drive_holds_at_once_and_resumes_when_it_returns(
    mission: dict[str, object],
) -> None:
    daemon: Daemon = mission["daemon"]  # type: ignore[assignment]
    tap: CanTap = mission["tap"]  # type: ignore[assignment]
    sim = mission["sim"]
    driving(mission)
    wait_for(
        lambda: tap.driving_since(time.monotonic_ns() - 200_000_000), 10, "throttle on the bus"
    )
    before = len(daemon.transitions())
    t0 = time.monotonic_ns()
    sim.control({"fault": "gps_unplug"})  # type: ignore[attr-defined]
    neutral = wait_for(lambda: tap.first_neutral_after(t0), 5, "neutral on the CAN bus")
    print(f"GPS unplug → neutral on the bus: {(neutral - t0) / 1e6:.1f} ms")
    assert neutral - t0 < 1_000_000_000
    reason = wait_for(lambda: daemon.reached("failsafe", before), 5, "FAILSAFE")
    assert "GPS lost" in reason
    sim.control({"clear": "gps_unplug"})  # type: ignore[attr-defined]
    wait_for(lambda: daemon.reached("driving", before), 30, "driving again")
    t1 = time.monotonic_ns()
    wait_for(lambda: tap.driving_since(t1), 10, "throttle on the bus again")


@pytest.mark.parametrize(
    ("fault", "words"),
    [("esc_silent", "esc lost"), ("imu_heartbeat_off", "imu lost")],
)
def test_a_silent_esc_node_or_a_lost_imu_heartbeat_holds(
    mission: dict[str, object], fault: str, words: str
) -> None:
    daemon: Daemon = mission["daemon"]  # type: ignore[assignment]
    tap: CanTap = mission["tap"]  # type: ignore[assignment]
    sim = mission["sim"]
    driving(mission)
    before = len(daemon.transitions())
    t0 = time.monotonic_ns()
    sim.control({"fault": fault})  # type: ignore[attr-defined]
    reason = wait_for(lambda: daemon.reached("failsafe", before), 15, f"FAILSAFE after {fault}")
    assert words in reason
    held = time.monotonic_ns()
    assert tap.first_neutral_after(t0) is not None
    # Held: every command the daemon sent after the failsafe is neutral, until it is cleared.
    time.sleep(0.5)  # a window of commands to look at
    assert all(v == 0.0 for _t, v in tap.since(held + 50_000_000))
    sim.control({"clear": fault})  # type: ignore[attr-defined]
    wait_for(lambda: daemon.reached("driving", before), 30, "driving again")


def test_sigterm_sends_neutral_on_the_bus_before_the_daemon_exits(
    mission: dict[str, object],
) -> None:
    daemon: Daemon = mission["daemon"]  # type: ignore[assignment]
    tap: CanTap = mission["tap"]  # type: ignore[assignment]
    driving(mission)
    wait_for(
        lambda: tap.driving_since(time.monotonic_ns() - 200_000_000), 10, "throttle on the bus"
    )
    t0 = time.monotonic_ns()
    daemon.signal(signal.SIGTERM)
    code = daemon.proc.wait(5)
    exited = time.monotonic_ns()
    assert code == 0
    print(f"SIGTERM → exit: {(exited - t0) / 1e6:.0f} ms")
    assert exited - t0 < 2_000_000_000
    neutral = tap.first_neutral_after(t0)
    assert neutral is not None
    assert neutral <= exited
    assert tap.since(neutral)[-1][1] == 0.0  # the last command it ever sent is neutral


def test_sigkill_mid_capture_and_restart_resume_without_a_repeated_capture(
    tmp_path: Path,
) -> None:
    sim = start_sim(tmp_path / "sim", bus=2)
    config = Path(sim.devices["robot_config"])
    spool = config.parent / "spool"
    try:
        first = start_daemon(config, tmp_path / "onboard-1.log")
        try:
            # Killed while capturing, once the guard's first frame is on disk.
            wait_for(lambda: first.reached("capturing"), 90, "arrival at the first guard")
            wait_for(lambda: spool_captures(spool), 30, "a first frame in the spool")
            first.signal(signal.SIGKILL)
            first.proc.wait(5)
        finally:
            first.stop()
        before = spool_captures(spool)
        second = start_daemon(config, tmp_path / "onboard-2.log")
        try:
            assert wait_for(lambda: second.logged("resumed from"), 30, "the resumption")
            wait_for(lambda: second.logged("guard captured"), 60, "the guard's capture")
            wait_for(
                lambda: second.reached("capturing", 0) and len(second.transitions()) > 8,
                90,
                "more of the scan",
            )
        finally:
            assert second.stop() == 0
    finally:
        sim.stop()
    after = spool_captures(spool)
    assert len(after) > len(before)
    seqs = [m.seq for m in after]
    assert len(set(seqs)) == len(seqs), "a sequence number was reused"
    assert seqs == sorted(seqs)
    shots: dict[tuple[object, ...], int] = {}
    for m in after:
        key = (m.guard_id, m.wall.id, m.span_m, m.shot)
        shots[key] = shots.get(key, 0) + 1
    # Every shot has exactly its frames: none was taken again after the restart.
    assert set(shots.values()) == {3}, shots


def test_a_task_that_raises_is_restarted_and_the_mission_carries_on(tmp_path: Path) -> None:
    import asyncio

    from facadebot.capture.session import open_session
    from facadebot.capture.spool import Spool
    from facadebot.config import load_config
    from facadebot.runtime.main import build_onboard
    from facadebot.runtime.mission import State
    from facadebot.runtime.supervisor import Restart, TaskSpec

    sim = start_sim(tmp_path / "sim", bus=2)
    config = load_config(Path(sim.devices["robot_config"]), kind="robot")
    runs: list[int] = []

    async def flaky() -> None:
        runs.append(len(runs))
        if len(runs) == 1:
            raise RuntimeError("a bug in a non-critical task")
        await asyncio.Event().wait()

    async def scenario() -> dict[str, object]:
        spool = Spool.from_config(config.spool, config.capture.robot_id)  # type: ignore[attr-defined]
        try:
            with open_session(config.zenoh) as session:  # type: ignore[attr-defined]
                onboard = build_onboard(
                    config,  # type: ignore[arg-type]
                    spool,
                    session,
                    [TaskSpec("flaky", flaky, Restart.ALWAYS, False)],
                )
                run = asyncio.create_task(onboard.run())
                async with asyncio.timeout(120):
                    while onboard.mission.state != State.CAPTURING:  # noqa: ASYNC110 - the mission signals nothing to a test
                        await asyncio.sleep(0.05)
                snapshot = onboard.supervisor.snapshot()
                onboard.request_stop("test done")
                return {"code": await run, "flaky": snapshot["flaky"]}
        finally:
            spool.close()

    try:
        result = asyncio.run(scenario())
    finally:
        sim.stop()
    flaky_state = result["flaky"]
    assert flaky_state["failures"] == 1  # type: ignore[index]
    assert flaky_state["starts"] == 2  # type: ignore[index]
    assert flaky_state["status"] == "running"  # type: ignore[index]
    assert result["code"] == 0


def test_a_ground_station_arms_starts_holds_and_drives_the_daemon_by_hand(
    tmp_path: Path,
) -> None:
    """pymavlink as the ground station, against the daemon (``[scan] start = "operator"``),
    watching what reaches the CAN bus: arm → AUTO drives, HOLD stops, MANUAL_CONTROL drives
    and its silence stops, a bad PARAM_SET is refused."""
    import socket as socket_module

    from pymavlink import mavutil
    from pymavlink.dialects.v20 import all as mavlink

    with socket_module.socket(socket_module.AF_INET, socket_module.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    sim = start_sim(tmp_path / "sim", bus=2)
    robot = operator_robot_config(sim, tmp_path / "robot.toml", port)
    tap = CanTap(sim.devices["can"]["channel"], sim.devices["can"]["port"])
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    daemon = start_daemon(robot, tmp_path / "onboard.log")

    def command(cmd: int, *params: float) -> int:
        """COMMAND_LONG to 1:1 (a heartbeat first, as a ground station sends); its ACK."""
        gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        gcs.mav.command_long_send(1, 1, cmd, 0, *p)
        ack = wait_for(
            lambda: gcs.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.2),
            5,
            f"ACK of {cmd}",
        )
        return int(ack.result)

    try:
        hb = wait_for(
            lambda: gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5), 30, "HEARTBEAT"
        )
        assert hb.type == mavlink.MAV_TYPE_GROUND_ROVER
        assert hb.custom_mode == 4  # HOLD while idle
        # Arming is refused while an input is not ready (no fix yet), then accepted.
        wait_for(lambda: command(400, 1) == mavlink.MAV_RESULT_ACCEPTED, 30, "arming accepted")
        wait_for(lambda: daemon.reached("armed"), 10, "armed")
        assert not tap.driving_since(0)  # armed, but [scan] start = operator: it waits
        t_auto = time.monotonic_ns()
        wait_for(lambda: command(176, 1, 10) == mavlink.MAV_RESULT_ACCEPTED, 30, "AUTO accepted")
        wait_for(lambda: tap.driving_since(t_auto), 60, "throttle on the bus in AUTO")
        t_hold = time.monotonic_ns()
        assert command(176, 1, 4) == mavlink.MAV_RESULT_ACCEPTED
        wait_for(lambda: tap.first_neutral_after(t_hold), 2, "neutral on the bus in HOLD")
        time.sleep(0.5)  # a window of commands to look at
        assert all(v == 0.0 for _t, v in tap.since(t_hold + 200_000_000))
        # A bad parameter value is refused with the old value echoed.
        gcs.mav.param_set_send(1, 1, b"CRUISE_SPEED", -3.0, mavlink.MAV_PARAM_TYPE_REAL32)
        echo = wait_for(
            lambda: gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2), 5, "PARAM_VALUE"
        )
        assert echo.param_value > 0
        # MANUAL: the stick drives; 1.5 s without it, neutral.
        assert command(176, 1, 0) == mavlink.MAV_RESULT_ACCEPTED
        t_manual = time.monotonic_ns()
        for _ in range(10):
            gcs.mav.manual_control_send(1, 0, 0, 400, 0, 0)  # z: 40 % throttle
            time.sleep(0.1)
        wait_for(lambda: tap.driving_since(t_manual), 5, "throttle from the stick")
        t_quiet = time.monotonic_ns()
        neutral = wait_for(lambda: tap.first_neutral_after(t_quiet), 5, "neutral after the stick")
        assert neutral - t_quiet > 1_000_000_000  # the 1.5 s timeout, not at once
    finally:
        daemon.stop()
        gcs.close()
        tap.close()
        sim.stop()


def test_at_twice_real_time_the_daemon_reaches_a_guard_on_the_simulators_clock(
    tmp_path: Path,
) -> None:
    """``sim mission --speed 2``'s setting, by hand: the simulator and the unmodified daemon
    on one Timebase at scale 2. The daemon drives to its first guard and captures it; its
    captures' monotonic and UTC times are on the simulator's clock (the truth at a capture's
    ``t_mono_ns`` has the UTC the capture records), and simulated time ran faster than the
    wall."""
    import json

    from facadebot import timebase

    clock = timebase.Timebase(2.0, time.monotonic_ns())
    sim = start_sim(tmp_path / "sim", "--speed", "2", bus=2, env=clock.environ())
    config = Path(sim.devices["robot_config"])
    assert sim.devices["time"] == clock.environ()
    wall0, sim0 = time.monotonic(), sim.state()["t_s"]
    daemon = start_daemon(config, tmp_path / "onboard.log", extra_env=clock.environ())
    try:
        wait_for(lambda: daemon.logged("simulated time: 2×"), 30, "the daemon on scaled time")
        wait_for(lambda: daemon.reached("capturing"), 90, "arrival at the first guard")
        wait_for(lambda: daemon.logged("guard captured"), 60, "the first guard's capture")
        wall1, sim1 = time.monotonic(), sim.state()["t_s"]
    finally:
        assert daemon.stop() == 0
        summary = sim.stop()
    # Simulated time outran the wall (2× asked; well over 1× even on a loaded machine).
    assert (sim1 - sim0) / (wall1 - wall0) > 1.3
    assert summary["realtime_factor"] == 2.0
    assert summary["realtime_factor_achieved"] > 1.3
    rows = [json.loads(line) for line in (config.parent / "truth.jsonl").read_text().splitlines()]
    states = [r for r in rows if r["type"] == "state"]
    mono = np.array([r["mono_ns"] for r in states], dtype=float)
    utc = np.array([r["utc_s"] for r in states])
    metas = spool_captures(config.parent / "spool")
    assert metas
    for meta in metas:
        assert mono[0] <= meta.t_mono_ns <= mono[-1]
        # One clock: the UTC the daemon stamped is the simulator's UTC at that moment.
        assert abs(float(np.interp(meta.t_mono_ns, mono, utc)) - meta.t_utc_s) < 0.5
