"""The simulated mission end to end: ``facadebot sim mission`` runs the simulator, a router, the
worker and the unmodified daemon as processes; each scenario of issue 15 item 6 is one run
on a small building (a 16 × 10 m box beside a shed, so that a run takes a minute or two),
asserting its outcome from ``mission.json``.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from facadebot.world.local_frame import LocalFrame

from .onboard_harness import SIM_CONFIG

ROOT = Path(__file__).resolve().parent.parent


def small_site(path: Path) -> Path:
    frame = LocalFrame(47.0, 8.0)

    def ring(x0: float, y0: float, x1: float, y1: float) -> list[list[float]]:
        pts = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        return [[float(v) for v in frame.to_wgs84(x, y)] for x, y in pts]

    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": "Box", "height": "10"},
                "geometry": {"type": "Polygon", "coordinates": [ring(-8, -5, 8, 5)]},
            },
            {
                "type": "Feature",
                "properties": {"name": "Shed", "height": "3"},
                "geometry": {"type": "Polygon", "coordinates": [ring(16, -3, 21, 3)]},
            },
        ],
    }
    path.write_text(json.dumps(doc))
    return path


MIN_COVERAGE = 0.9
"""The box site's scenarios (shortened, faults thrown in) must capture this much."""


def mission(tmp_path: Path, scenario: str, *extra: str) -> tuple[int, dict[str, Any], str]:
    site = small_site(tmp_path / "site.geojson")
    out = tmp_path / "mission"
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "facadebot.cli",
            "sim",
            "mission",
            str(site),
            "--target",
            "Box",
            "--config",
            str(SIM_CONFIG),
            "--scenario",
            scenario,
            "--timeout",
            "400",
            "--min-coverage",
            str(MIN_COVERAGE),
            "-o",
            str(out),
            *extra,
        ],
        capture_output=True,
        text=True,
        check=False,
        cwd=ROOT,
        timeout=900,
    )
    report = (
        json.loads((out / "mission.json").read_text()) if (out / "mission.json").exists() else {}
    )
    return result.returncode, report, result.stdout + result.stderr


def assert_complete_and_nothing_lost(code: int, report: dict[str, Any], output: str) -> None:
    assert code == 0, output[-3000:]
    assert report["outcome"] == "complete"
    cap = report["captures"]
    assert cap["taken"] > 0
    assert cap["lost"] == 0
    assert cap["stored"] + cap["in_spool"] == cap["taken"]
    assert report["coverage"]["overall"] >= MIN_COVERAGE  # else the exit status is 1
    mosaics = [w for w in report["walls"] if w["psnr_db"] is not None]
    assert mosaics, "no wall was mosaicked"
    assert report["path"]["driven_m"] > 0


def test_the_nominal_mission_captures_the_facade_and_mosaics_every_wall(tmp_path: Path) -> None:
    # Run over a folder a finished mission left: its state would have the daemon say
    # "complete" at once, having driven nowhere (a second `make demo` did).
    stale = tmp_path / "mission"
    for folder in ("sim/state", "sim/spool", "store", "logs"):
        (stale / folder).mkdir(parents=True)
        (stale / folder / "left_by_the_last_run").write_text("x")
    (stale / "wall_9.png").write_bytes(b"x")
    code, report, output = mission(tmp_path, "nominal")
    assert not list(stale.rglob("left_by_the_last_run"))
    assert not (stale / "wall_9.png").exists()
    assert_complete_and_nothing_lost(code, report, output)
    assert (tmp_path / "mission" / "report.html").stat().st_size > 10_000
    track = (tmp_path / "mission" / "track.csv").read_text().splitlines()
    assert track[0] == "t_s,x_m,y_m,lat,lon"
    assert len(track) > 100
    assert_every_wall_mosaicked(report)
    assert_passes_complete_longest_first(tmp_path / "mission" / "logs" / "onboard.log")


def assert_passes_complete_longest_first(log: Path) -> None:
    """The passes one planning step completes go out the longest first (the worker starts
    the first it hears of): in the daemon's log, each run of pass events has its frame counts
    in non-increasing order."""
    runs: list[list[int]] = [[]]
    for line in log.read_text().splitlines():
        msg = json.loads(line).get("msg", "") if line.startswith("{") else ""
        found = re.match(r"spool: pass over wall \d+ complete with (\d+) frames", msg)
        if found:
            runs[-1].append(int(found.group(1)))
        elif not msg.startswith("wall ") and runs[-1]:  # "wall W: pass complete" follows each
            runs.append([])
    assert sum(map(len, runs)) >= 4, runs  # the box's four walls
    for run in runs:
        assert run == sorted(run, reverse=True), runs


def assert_every_wall_mosaicked(report: dict[str, Any]) -> None:
    walls = {w["id"]: w for w in report["walls"]}
    assert set(walls) == {0, 1, 2, 3}  # the box's four walls
    for wall in walls.values():
        assert wall["mosaic"] is not None, wall
        # Rectified through the true camera, the median is the wall: an unrelated facade
        # texture, or the right one misplaced by a window, scores ~10 dB against the truth.
        # (Not the mosaic's PSNR: it is not yet reliably above the median's; issue 17.)
        assert wall["median_psnr_db"] > 11.0, wall
        # one least-squares gain per channel can only bring the median closer to the truth
        matched = wall["exposure_matched"]
        assert matched["median_psnr_db"] >= wall["median_psnr_db"] - 0.05, wall
        assert all(0.5 < g < 2.0 for g in matched["median_gain"]), wall


@pytest.mark.parametrize(
    ("scenario", "condition"),
    [("gps_dropout", "ekf_failed"), ("esc_silent", "driver_lost")],
)
def test_a_fault_mid_drive_holds_the_truck_and_the_mission_still_completes(
    tmp_path: Path, scenario: str, condition: str
) -> None:
    code, report, output = mission(tmp_path, scenario)
    assert_complete_and_nothing_lost(code, report, output)
    tripped = {e["condition"] for e in report["failsafe_events"]}
    assert condition in tripped or "gps_lost" in tripped, report["failsafe_events"]
    assert any(t["to"] == "failsafe" for t in report["transitions"])


def test_a_gps_fix_pulled_onto_a_wall_is_backed_out_of_and_the_mission_completes(
    tmp_path: Path,
) -> None:
    """``gps_pull``: passing a wall, the fix jumps to 0.2 m from it; the daemon's pose follows
    into the geofence, the failsafe stops the truck and the fence recovery backs it away (the
    real process, the real EKF, the escape's commands over DroneCAN); the truck hits nothing
    and the scan completes once the pull ends."""
    code, report, output = mission(tmp_path, "gps_pull")
    assert_complete_and_nothing_lost(code, report, output)
    events = report["failsafe_events"]
    assert any(e["condition"] == "geofence" and "from a building" in e["msg"] for e in events)
    recoveries = [e["msg"] for e in events if e["condition"] == "fence_recovery"]
    assert any(m.startswith("fence breach: backing away") for m in recoveries), events
    assert report["simulator"]["collisions"] == 0
    truth = (tmp_path / "mission" / "sim" / "truth.jsonl").read_text().splitlines()
    pulls = [e for e in map(json.loads, truth) if e.get("name") == "gps_pull"]
    assert [e["active"] for e in pulls] == [True, False]  # began passing a wall, and ended


@pytest.mark.parametrize("scenario", ["worker_restart", "link_down"])
def test_the_worker_killed_or_the_link_down_loses_no_capture(tmp_path: Path, scenario: str) -> None:
    code, report, output = mission(tmp_path, scenario)
    assert_complete_and_nothing_lost(code, report, output)
    assert [e["name"] for e in report["harness_events"]] == [
        "worker_kill" if scenario == "worker_restart" else "link_down"
    ]
    if scenario == "worker_restart":
        assert report["restarts"]["worker"] == 1


def test_with_people_walking_through_the_captures_every_wall_is_still_mosaicked(
    tmp_path: Path,
) -> None:
    code, report, output = mission(tmp_path, "person")
    assert_complete_and_nothing_lost(code, report, output)
    assert_every_wall_mosaicked(report)


def test_sigterm_stops_every_process_of_the_mission_and_still_writes_the_report(
    tmp_path: Path,
) -> None:
    """A service manager's stop, ``kill``, or SIGINT ignored in a background job: before,
    SIGTERM ended the harness at once and left the simulator, the worker and the daemon
    running without it. Now it is Ctrl-C: every child stopped, the run scored — also when a
    second signal follows (make interrupted sends its own: the demo's children were left)."""
    import os
    import signal
    import time

    site = small_site(tmp_path / "site.geojson")
    out = tmp_path / "mission"
    harness = subprocess.Popen(
        [
            *(sys.executable, "-m", "facadebot.cli", "sim", "mission", str(site)),
            *("--target", "Box", "--config", str(SIM_CONFIG), "--scenario", "clean"),
            *("--timeout", "400", "-o", str(out)),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    assert harness.stderr is not None
    seen = []
    for line in harness.stderr:  # its progress lines, until everything runs
        seen.append(line)
        if "on its way" in line:
            break
    assert any("on its way" in line for line in seen), "".join(seen)
    pids = [json.loads((out / "sim" / "devices.json").read_text())["pid"]]
    harness.send_signal(signal.SIGTERM)
    harness.send_signal(signal.SIGINT)  # a second one (make passes its own on): still clean
    _, err = harness.communicate(timeout=120)
    assert harness.returncode == 1, "".join(seen) + err  # not complete: 1, scored
    assert "interrupted; scoring against the truth" in err
    report = json.loads((out / "mission.json").read_text())
    assert report["outcome"] == "interrupted"
    assert set(report["exit_codes"]) >= {"router", "worker", "onboard"}
    assert all(code is not None for code in report["exit_codes"].values()), report["exit_codes"]
    deadline = time.monotonic() + 10
    while True:  # the simulator has exited (its pid gone, or a zombie no longer ours)
        try:
            os.kill(pids[0], 0)
        except ProcessLookupError:
            break
        assert time.monotonic() < deadline, "the simulator still runs after the harness"
        time.sleep(0.1)


def test_the_worker_runs_nicer_than_the_truck_s_stand_ins(tmp_path: Path) -> None:
    """On the robot the worker is another computer; here it shares the machine with the
    simulator and the daemon, whose real time its mosaics (every core) must not take."""
    import os

    from facadebot.sim.mission import WORKER_NICE, Child

    base = os.getpriority(os.PRIO_PROCESS, 0)
    child = Child(
        "router",
        ["zenoh-router", "--listen", "tcp/127.0.0.1:0"],
        tmp_path / "router.log",
        nice=WORKER_NICE,
    )
    child.start()
    try:
        assert child.proc is not None
        assert os.getpriority(os.PRIO_PROCESS, child.proc.pid) == min(19, base + WORKER_NICE)
    finally:
        child.stop()
    plain = Child("router", ["zenoh-router", "--listen", "tcp/127.0.0.1:0"], tmp_path / "b.log")
    plain.start()
    try:
        assert plain.proc is not None
        assert os.getpriority(os.PRIO_PROCESS, plain.proc.pid) == base
    finally:
        plain.stop()
