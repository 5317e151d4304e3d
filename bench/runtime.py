"""Onboard daemon benchmarks (issue 12's targets), against the simulated truck.

1. **Failsafe reaction**: the daemon as its own process; the truck driving; the GPS unplugged
   through the simulator's control socket; time until the first neutral esc.RawCommand is
   read off the CAN bus by a second bus on the same group (the test harness's CanTap).
   Baseline in the same run: the GPS driver's own notice of the unplug (its health change in
   the daemon's log) — the rest is the daemon's failsafe path.
2. **Control loop**: the daemon in this process; for every pose the EKF publishes, the time
   until the control step's command has been handed to the CAN bus (``bus.send`` returned).
3. **ESC stream jitter** (|period − 20 ms|) while capturing at 10 frames/s with the EKF and
   the navigator running (``frames_per_shot`` raised so a shot lasts seconds), against the
   same driver streaming alone in an otherwise idle loop, in the same run.
4. **CPU and memory**: the daemon process's CPU share at steady state (from /proc), its RSS at
   the start and the end, and each task's share of the daemon's CPU (cProfile in-process,
   cumulative time of each task's coroutine, on the event loop's thread: the ESC stream's
   own thread is not in it).

Parts 2 and 3 are timed over the first half of the in-process window and the profile taken
over the second, so that the profiler's own cost is not in the latencies.

``--quick`` runs each part briefly (for CI: it proves the bench starts and finishes);
``--minutes N`` runs the daemon-process part for N minutes (30 for the memory target).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import cProfile
import itertools
import os
import pstats
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.benchutil import markdown_table  # noqa: E402
from tests.onboard_harness import CanTap, spool_captures, start_daemon, start_sim, wait_for  # noqa: E402


def pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    s = sorted(values)
    return s[min(len(s) - 1, round(q / 100 * (len(s) - 1)))]


def proc_cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def proc_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def failsafe_and_process(cycles: int, minutes: float, out: Path) -> dict[str, Any]:
    sim = start_sim(out / "sim")
    tap = CanTap(sim.devices["can"]["channel"], sim.devices["can"]["port"])
    daemon = start_daemon(Path(sim.devices["robot_config"]), out / "onboard.log")
    latencies, notices = [], []
    missed = 0  # cycles whose GPS "lost" line was not in the daemon's log within 5 s
    try:
        wait_for(lambda: daemon.reached("driving"), 90, "the first drive")
        rss0 = proc_rss_mb(daemon.proc.pid)
        cpu0, wall0 = proc_cpu_s(daemon.proc.pid), time.monotonic()
        for _ in range(cycles):
            wait_for(lambda: sim.state()["speed_mps"] > 0.4, 120, "the truck to drive")
            wait_for(lambda: tap.driving_since(time.monotonic_ns() - 200_000_000), 10, "throttle")
            before = len(daemon.read())
            t0 = time.monotonic_ns()
            sim.control({"fault": "gps_unplug"})
            neutral = wait_for(lambda t0=t0: tap.first_neutral_after(t0), 5, "neutral")
            latencies.append((neutral - t0) / 1e6)
            try:
                lost = wait_for(
                    lambda before=before: next(
                        (
                            r
                            for r in daemon.read()[before:]
                            if r.get("device") == "gps" and "lost" in r["msg"]
                        ),
                        None,
                    ),
                    5,
                    "the GPS driver's notice",
                )
            except AssertionError:  # the baseline's sample is missing, not the measure
                missed += 1
            else:
                notices.append(_ms_since(lost["ts"], t0))
            sim.control({"clear": "gps_unplug"})
        deadline = time.monotonic() + minutes * 60
        scan_end: tuple[float, float, float] | None = None  # CPU s, wall s, RSS at complete
        while time.monotonic() < deadline and daemon.proc.poll() is None:
            time.sleep(1.0)
            if scan_end is None and daemon.reached("complete"):
                scan_end = (
                    proc_cpu_s(daemon.proc.pid),
                    time.monotonic(),
                    proc_rss_mb(daemon.proc.pid),
                )
        cpu1, wall1 = proc_cpu_s(daemon.proc.pid), time.monotonic()
        rss1 = proc_rss_mb(daemon.proc.pid)
        captures = len(spool_captures(Path(sim.devices["robot_config"]).parent / "spool"))
    finally:
        daemon.stop()
        tap.close()
        sim.stop()
    return {
        "latency_ms": latencies,
        "notice_ms": notices,
        "notices_missed": missed,
        "cpu_share": (cpu1 - cpu0) / (wall1 - wall0),
        "window_s": wall1 - wall0,
        "scan": None
        if scan_end is None
        else {
            "cpu_share": (scan_end[0] - cpu0) / (scan_end[1] - wall0),
            "window_s": scan_end[1] - wall0,
            "rss_mb": scan_end[2],
        },
        "rss_mb": (rss0, rss1),
        "captures": captures,
    }


def _ms_since(ts: str, t0_ns: int) -> float:
    """A log record's UTC time relative to a monotonic instant (both clocks read now)."""
    import datetime as dt

    then = dt.datetime.fromisoformat(ts.replace("Z", "+00:00")).timestamp()
    offset = time.time() - time.monotonic()
    return (then - offset - t0_ns * 1e-9) * 1e3


def in_process(seconds: float, out: Path) -> dict[str, Any]:
    """The daemon in this process: control latency, ESC jitter while capturing, task CPU."""
    from facadebot.capture.session import open_session
    from facadebot.capture.spool import Spool
    from facadebot.config import load_config
    from facadebot.config.schema import RobotConfig
    from facadebot.runtime.main import build_onboard
    from facadebot.runtime.mission import State

    sim = start_sim(out / "sim-inproc")
    config = load_config(Path(sim.devices["robot_config"]), kind="robot")
    assert isinstance(config, RobotConfig)
    data = config.model_dump(mode="json", exclude_none=True)
    data["scan"]["frames_per_shot"] = 40  # a shot lasts 4 s at 10 frames/s
    config = RobotConfig.model_validate(data)
    control_ms: list[float] = []
    periods: dict[str, list[float]] = {"capturing": [], "other": []}
    profile = cProfile.Profile()

    async def scenario() -> None:
        spool = Spool.from_config(config.spool, config.capture.robot_id)
        try:
            with open_session(config.zenoh) as session:
                onboard = build_onboard(config, spool, session)
                original = onboard._control

                def timed(pose: Any) -> None:
                    original(pose)
                    if not profiling:
                        control_ms.append((onboard.clock() - pose.t_ns) / 1e6)

                onboard._control = timed  # type: ignore[method-assign]
                run = asyncio.create_task(onboard.run())
                esc = onboard.drivers.esc
                last = -1.0
                profiling = False
                t_profile = time.monotonic() + seconds / 2
                t_end = time.monotonic() + seconds
                while time.monotonic() < t_end:
                    await asyncio.sleep(0.1)
                    if time.monotonic() >= t_profile and not profiling:
                        profiling = True  # the second half: the profiler's cost is not timed
                        profile.enable()
                    new = [t for t in list(esc.command_times) if t > last]  # the last 1000
                    if len(new) > 1 and not profiling:
                        key = "capturing" if onboard.mission.state == State.CAPTURING else "other"
                        periods[key].extend(
                            abs(b - a - 0.02) * 1e3 for a, b in itertools.pairwise(new)
                        )
                    last = new[-1] if new else last
                profile.disable()
                onboard.request_stop("bench done")
                await run
        finally:
            spool.close()

    try:
        asyncio.run(scenario())
    finally:
        sim.stop()
    shares = task_shares(profile)
    return {"control_ms": control_ms, "periods": periods, "shares": shares}


def task_shares(profile: cProfile.Profile) -> list[tuple[str, float]]:
    """Each task coroutine's cumulative time as a share of all the tasks' together."""
    names = {
        "_ekf_task": "ekf",
        "_control_task": "control",
        "_failsafe_task": "failsafe",
        "_scan_task": "scan",
        "_watchdog_task": "watchdog",
        "_status_task": "status",
        "_pump": "driver pumps",
        "run": None,
    }
    stats = pstats.Stats(profile)
    found: dict[str, float] = {}
    for (file, _line, func), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
        if func in names and names[func] and "runtime/daemon.py" in file:
            found[names[func]] = found.get(names[func], 0.0) + ct
        elif func == "run" and "drivers/" in file:
            label = "driver " + Path(file).stem
            found[label] = found.get(label, 0.0) + ct
        elif func == "run" and "capture/publisher.py" in file:
            found["capture stream"] = ct
        elif func == "run" and "runtime/gcs.py" in file:
            found["gcs"] = ct
    total = sum(found.values()) or 1.0
    return sorted(((k, v / total) for k, v in found.items()), key=lambda x: -x[1])


def idle_esc_baseline(seconds: float) -> list[float]:
    """The ESC driver streaming alone on a virtual bus in an idle loop: its period error."""
    from facadebot.drivers.esc import EscDriver

    async def main() -> list[float]:
        esc = EscDriver(interface="virtual", channel="bench-runtime-idle")
        task = asyncio.create_task(esc.run())
        await asyncio.sleep(seconds)
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
        t = list(esc.command_times)
        return [abs(b - a - 0.02) * 1e3 for a, b in itertools.pairwise(t)]

    return asyncio.run(main())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="a few seconds of each part")
    parser.add_argument(
        "--minutes", type=float, default=2.0, help="steady-state window of the daemon process"
    )
    args = parser.parse_args()
    cycles, minutes, seconds = (3, 0.2, 20.0) if args.quick else (20, args.minutes, 90.0)
    with tempfile.TemporaryDirectory(prefix="bench-runtime-") as tmp:
        out = Path(tmp)
        proc = failsafe_and_process(cycles, minutes, out)
        inproc = in_process(seconds, out)
        base = idle_esc_baseline(10.0 if not args.quick else 3.0)
    lat, notice = proc["latency_ms"], proc["notice_ms"]
    print(
        "\nFailsafe reaction: GPS unplugged while driving → first neutral RawCommand on the CAN bus\n"
    )
    print(
        markdown_table(
            ["path", "samples", "p50 ms", "p99 ms", "max ms", "target"],
            [
                [
                    "unplug → neutral on the bus (daemon)",
                    len(lat),
                    f"{pct(lat, 50):.1f}",
                    f"{pct(lat, 99):.1f}",
                    f"{max(lat):.1f}",
                    "p99 ≤ 100 ms",
                ],
                [
                    "unplug → the GPS driver's notice (baseline)",
                    f"{len(notice)} ({proc['notices_missed']} not logged within 5 s)",
                    f"{pct(notice, 50):.1f}",
                    f"{pct(notice, 99):.1f}",
                    f"{max(notice, default=float('nan')):.1f}",
                    "",
                ],
            ],
        )
    )
    c = inproc["control_ms"]
    print(
        "\nControl loop: pose published → its command handed to the CAN bus (daemon in this process)\n"
    )
    print(
        markdown_table(
            ["samples", "p50 ms", "p99 ms", "max ms", "target"],
            [
                [
                    len(c),
                    f"{pct(c, 50):.2f}",
                    f"{pct(c, 99):.2f}",
                    f"{max(c):.2f}" if c else "nan",
                    "p99 ≤ 5 ms",
                ]
            ],
        )
    )
    per = inproc["periods"]
    print("\nESC 50 Hz stream: |period − 20 ms|\n")
    rows = []
    for label, values in (
        (
            "daemon, capturing at 10 frames/s (EKF, navigator, capture, stream running)",
            per["capturing"],
        ),
        ("daemon, driving and planning", per["other"]),
        ("ESC driver alone, idle loop (baseline)", base),
    ):
        rows.append(
            [
                label,
                len(values),
                f"{pct(values, 50):.2f}",
                f"{pct(values, 99):.2f}",
                f"{max(values) if values else float('nan'):.2f}",
            ]
        )
    print(markdown_table(["while", "periods", "p50 ms", "p99 ms", "max ms"], rows))
    print("\nDaemon process at steady state (a separate process, the simulator beside it)\n")
    r0, r1 = proc["rss_mb"]
    rows = []
    scan = proc["scan"]
    if scan is not None:
        rows.append(
            [
                "the scan: first drive → complete (driving, capturing at 10 frames/s)",
                f"{scan['window_s']:.0f}",
                f"{100 * scan['cpu_share']:.1f} %",
                f"{r0:.0f}",
                f"{scan['rss_mb']:.0f}",
                "CPU ≤ 25 %",
            ]
        )
    rows.append(
        [
            "the whole window (the scan, then complete and idle)"
            if scan is not None
            else "the whole window (the scan did not complete in it)",
            f"{proc['window_s']:.0f}",
            f"{100 * proc['cpu_share']:.1f} %",
            f"{r0:.0f}",
            f"{r1:.0f}",
            "RSS flat over 30 min",
        ]
    )
    print(
        markdown_table(
            ["window", "s", "CPU of one core", "RSS start MiB", "RSS end MiB", "target"], rows
        )
    )
    print(f"\n{proc['captures']} captures in the spool at the end of the window.")
    print(
        "\nShare of the daemon's CPU per task (cProfile, cumulative time of each task's coroutine)\n"
    )
    print(markdown_table(["task", "share"], [[k, f"{100 * v:.1f} %"] for k, v in inproc["shares"]]))


if __name__ == "__main__":
    signal.signal(signal.SIGINT, signal.default_int_handler)
    main()
