"""The onboard daemon's parts on their own: mission table, topics, supervisor, navigator,
failsafe table, shots, the state store and sd_notify."""

from __future__ import annotations

import asyncio
import itertools
import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import shapely

from facadebot.config.schema import FailsafeSection, NavigationSection, VehicleSection
from facadebot.errors import InputError
from facadebot.messages import FixQuality, GpsFix
from facadebot.planning.guards import Guard, Span
from facadebot.planning.scene import build_scene
from facadebot.runtime.failsafe import CONDITIONS, Failsafe, FailsafeInputs
from facadebot.runtime.mission import MissionState, State, TransitionError
from facadebot.runtime.navigator import (
    FenceEscape,
    Navigator,
    NavStatus,
    fence_breach,
    plan_path,
    room_behind,
)
from facadebot.runtime.sd_notify import SdNotify
from facadebot.runtime.shots import plan_shots, widen_at_joints
from facadebot.runtime.state_store import StateStore
from facadebot.runtime.supervisor import CriticalTaskError, Restart, Supervisor, TaskSpec
from facadebot.runtime.topics import Topics
from facadebot.sim.vehicle import Vehicle, VehicleParams, VehicleState
from facadebot.world import FacadeWall, build_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.sample import sample_world

# --------------------------------------------------------------------------- mission table


def test_the_mission_walks_its_table_and_refuses_what_is_not_in_it() -> None:
    m = MissionState()
    for event, expected in [
        ("arm", State.ARMED),
        ("start", State.PLANNING),
        ("guard", State.DRIVING),
        ("arrived", State.CAPTURING),
        ("captured", State.PLANNING),
        ("done", State.COMPLETE),
    ]:
        assert m.fire(event, "test", 0.0).target == expected
    with pytest.raises(TransitionError, match="'guard' is not allowed in state complete"):
        m.fire("guard", "test", 1.0)
    assert [c.event for c in m.history] == ["arm", "start", "guard", "arrived", "captured", "done"]


def test_resume_and_cleared_return_to_what_was_interrupted() -> None:
    m = MissionState(State.DRIVING)
    m.fire("pause", "operator", 0.0)
    m.fire("failsafe", "GPS lost", 1.0)  # a failsafe during a pause ...
    assert m.fire("cleared", "healthy", 2.0).target == State.HOLD  # ... returns to the pause
    assert m.fire("resume", "operator", 3.0).target == State.DRIVING
    m.fire("failsafe", "EKF failed", 4.0)
    assert not m.moves
    assert m.fire("cleared_hold", "healthy", 5.0).target == State.HOLD
    assert m.fire("resume", "operator", 6.0).target == State.DRIVING
    assert m.moves


# --------------------------------------------------------------------------- topics


class FakeClock:
    """An injected monotonic clock (ns) that tests move by hand."""

    def __init__(self) -> None:
        self.ns = 1_000_000_000

    def __call__(self) -> int:
        return self.ns

    def advance(self, s: float) -> None:
        self.ns += int(s * 1e9)


def fix(t_ns: int) -> GpsFix:
    return GpsFix(t_ns, 42.0, -71.0, FixQuality.AUTONOMOUS)


def test_a_full_subscriber_loses_its_oldest_message_and_the_topic_ages() -> None:
    clock = FakeClock()
    topics = Topics(clock=clock)
    sub = topics.subscribe("gps/fix", maxsize=2)
    for k in range(5):
        topics.publish("gps/fix", fix(k))
    assert sub.dropped == 3
    assert [sub.get_nowait().t_ns, sub.get_nowait().t_ns] == [3, 4]  # type: ignore[union-attr]
    assert topics.latest("gps/fix").t_ns == 4
    assert topics.alive("gps/fix")
    clock.advance(2.01)  # the GPS topic's staleness budget is 2 s
    assert not topics.alive("gps/fix")
    with pytest.raises(TypeError, match="carries GpsFix"):
        topics.publish("gps/fix", "not a fix")
    with pytest.raises(KeyError, match="unknown topic 'gps'"):
        topics.latest("gps")


# --------------------------------------------------------------------------- supervisor


def test_a_failing_task_is_restarted_and_counted_and_a_critical_one_ends_the_group() -> None:
    runs: list[str] = []
    critical_calls: list[str] = []

    third_run = asyncio.Event()

    async def flaky() -> None:
        runs.append("flaky")
        if len(runs) < 3:
            raise RuntimeError("boom")
        third_run.set()
        await asyncio.sleep(3600)

    async def once() -> None:
        raise ValueError("bad")

    async def critical() -> None:
        await third_run.wait()
        raise RuntimeError("critical boom")

    sup = Supervisor(
        [
            TaskSpec("flaky", flaky, Restart.ALWAYS, False),
            TaskSpec("once", once, Restart.NEVER, False),
            TaskSpec("crit", critical, Restart.ALWAYS, True),
        ],
        on_critical=lambda name, err: critical_calls.append(name),
        backoff_initial_s=0.001,
    )

    async def main() -> None:
        with pytest.raises(ExceptionGroup) as info:
            await sup.run()
        assert info.group_contains(CriticalTaskError)

    asyncio.run(main())
    assert runs == ["flaky"] * 3
    assert sup.states["flaky"].failures == 2
    assert sup.states["once"].status == "failed"
    assert critical_calls == ["crit"]
    healthy, why = sup.healthy()
    assert not healthy
    assert "crit" in why


def test_the_supervisor_is_healthy_while_everything_runs() -> None:
    async def forever() -> None:
        await asyncio.sleep(3600)

    sup = Supervisor([TaskSpec("a", forever, Restart.ALWAYS, True)])

    async def main() -> tuple[bool, str]:
        started = asyncio.Event()
        task = asyncio.create_task(sup.run(started))
        await started.wait()
        await asyncio.sleep(0)
        result = sup.healthy()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return result

    assert asyncio.run(main()) == (True, "all tasks running")


# --------------------------------------------------------------------------- navigator


@pytest.fixture(scope="module")
def campus_scene():  # type: ignore[no-untyped-def]
    world = build_world(geojson_footprints(sample_world(0), "sample"), target="Hall A")
    return build_scene(world, d_max_m=50.0, clearance_m=1.0, bucket_width_m=2.0)


def drive(nav: Navigator, x: float, y: float, yaw: float, steps: int, dt: float = 0.05):  # type: ignore[no-untyped-def]
    """A kinematic bicycle (rear axle) following the navigator's commands; returns the last
    command and the track."""
    v, track, cmd = 0.0, [(x, y)], None
    veh = nav.vehicle
    for k in range(steps):
        cmd = nav.step(x, y, yaw, v, k * dt)
        if cmd.status != NavStatus.DRIVING:
            break
        v += np.clip(cmd.throttle * veh.max_speed_mps - v, -1.0 * dt, 1.0 * dt)  # accel limit
        delta = cmd.steering * math.radians(veh.max_steer_deg)
        x += v * math.cos(yaw) * dt
        y += v * math.sin(yaw) * dt
        yaw += v / veh.wheelbase_m * math.tan(delta) * dt
        track.append((x, y))
    return cmd, np.array(track)


def test_the_navigator_drives_a_bicycle_around_a_building_to_the_guard(campus_scene) -> None:  # type: ignore[no-untyped-def]
    scene = campus_scene
    start = np.array([0.0, 46.0])  # north of Hall A (x −44.7 … 42.5, y −34.4 … 40.1)
    goal = np.array([-48.0, 12.0])  # west of it, between Lab C and the Tower: round a corner
    assert scene.in_free_space(start)[0]
    assert scene.in_free_space(goal)[0]
    path = plan_path(scene, start, goal)
    assert shapely.covers(scene.free.buffer(1e-6), shapely.LineString(path))
    nav = Navigator(VehicleSection(), NavigationSection())
    nav.set_path(path, 0.0)
    cmd, track = drive(nav, *start, yaw=0.0, steps=4000)
    assert cmd is not None
    assert cmd.status == NavStatus.ARRIVED
    assert np.hypot(*(track[-1] - goal)) <= NavigationSection().arrival_tolerance_m + 0.05
    # The truck never entered the buildings (it follows the path within a small error).
    keep_out = shapely.unary_union(list(scene.world.blocks))
    assert min(keep_out.distance(shapely.Point(p)) for p in track) > 0.3


def test_a_path_from_inside_the_clearance_band_leads_out_to_free_space_first() -> None:
    """A re-plan where the truck has drifted within the clearance of a wall (the stuck
    check's, mid-drive): the path starts where the truck is and steps into free space. In a
    fresh interpreter, as the daemon runs it: there ``shapely.ops`` had never been imported,
    and ``plan_path`` used it without importing it — AttributeError, and the critical control
    task took the daemon down (found on the simulated NE49 mission); in the test process
    another module had imported it."""
    code = """
import json, numpy as np, shapely
from facadebot.planning.scene import build_scene
from facadebot.runtime.navigator import plan_path
from facadebot.world import build_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.sample import sample_world
world = build_world(geojson_footprints(sample_world(0), "sample"), target="Hall A")
scene = build_scene(world, d_max_m=50.0, clearance_m=1.0, bucket_width_m=2.0)
wall = shapely.unary_union(list(scene.world.blocks)).boundary
near = wall.interpolate(wall.project(shapely.Point(0.0, 46.0)))
away = np.array([0.0 - near.x, 46.0 - near.y])
start = np.array([near.x, near.y]) + 0.5 * away / np.hypot(*away)  # 0.5 m from Hall A
path = plan_path(scene, start, np.array([-48.0, 12.0]))
print(json.dumps({"start": start.tolist(), "path": path.tolist(),
                  "start_free": bool(scene.in_free_space(start)[0]),
                  "second_free": bool(scene.in_free_space(path[1])[0])}))
"""
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=120
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.splitlines()[-1])
    assert not out["start_free"]
    np.testing.assert_allclose(out["path"][0], out["start"])
    assert out["second_free"]
    np.testing.assert_allclose(out["path"][-1], [-48.0, 12.0])


def test_a_truck_that_does_not_move_is_stuck_after_the_configured_time(campus_scene) -> None:  # type: ignore[no-untyped-def]
    nav = Navigator(VehicleSection(), NavigationSection(stuck_time_s=5.0))
    nav.set_path(np.array([[0.0, 0.0], [20.0, 0.0]]), 0.0)
    statuses = [nav.step(0.0, 0.0, 0.0, 0.0, t).status for t in (0.0, 2.0, 4.9, 5.1)]
    assert statuses == [NavStatus.DRIVING] * 3 + [NavStatus.STUCK]


def test_a_stuck_truck_backs_up_swinging_its_nose_toward_the_path() -> None:
    """Nose-in at a wall (facing +x) with the path going off to its left (+y): forward it
    cannot turn; backing up 1 m with the steering reversed swings the nose toward the path,
    then the navigator says BACKED_UP once and the re-planned path is driven forward."""
    nav = Navigator(VehicleSection(), NavigationSection(stuck_time_s=5.0, backup_m=1.0))
    nav.set_path(np.array([[0.0, 0.0], [0.0, 10.0]]), 0.0)
    x, y, yaw, v = 0.0, 0.0, 0.0, 0.0
    assert nav.step(x, y, yaw, 0.0, 0.0).status == NavStatus.DRIVING
    assert nav.step(x, y, yaw, 0.0, 5.1).status == NavStatus.STUCK  # the wall: no progress
    nav.back_up(x, y, 5.1)
    veh, dt, statuses = nav.vehicle, 0.05, []
    for k in range(400):
        cmd = nav.step(x, y, yaw, abs(v), 5.1 + k * dt)
        statuses.append(cmd.status)
        if cmd.status != NavStatus.BACKING:
            break
        assert cmd.throttle < 0.0
        v += np.clip(cmd.throttle * veh.max_speed_mps - v, -1.0 * dt, 1.0 * dt)
        delta = cmd.steering * math.radians(veh.max_steer_deg)
        x, y = x + v * math.cos(yaw) * dt, y + v * math.sin(yaw) * dt
        yaw += v / veh.wheelbase_m * math.tan(delta) * dt
    assert statuses[-1] == NavStatus.BACKED_UP
    assert math.hypot(x, y) >= 1.0
    assert x < 0.0  # it went backwards
    assert yaw > math.radians(30)  # and the nose swung toward +y, the path's side
    nav.set_path(np.array([[x, y], [0.0, 10.0]]), 30.0)  # the daemon's re-plan from here
    cmd = nav.step(x, y, yaw, 0.0, 30.0)
    assert cmd.status == NavStatus.DRIVING
    assert cmd.throttle > 0.0  # forward again


def test_the_room_behind_stops_short_of_a_building_behind_the_truck() -> None:
    wall = shapely.box(-3.0, -5.0, -2.0, 5.0)  # 2 m behind a truck at the origin facing +x
    assert room_behind(wall, 0.0, 0.0, 0.0, 1.0, 0.8) == pytest.approx(1.0)  # 1 m: clear
    assert room_behind(wall, 0.0, 0.0, 0.0, 3.0, 0.75) == pytest.approx(1.2)  # 0.75 short of it
    assert room_behind(wall, 0.0, 0.0, math.pi, 3.0, 0.8) == pytest.approx(3.0)  # facing it
    assert room_behind(wall, -1.5, 0.0, 0.0, 1.0, 0.8) == 0.0  # already too close


def test_a_back_up_that_is_blocked_ends_when_its_time_is_up() -> None:
    nav = Navigator(VehicleSection(), NavigationSection(backup_m=1.0, backup_time_s=8.0))
    nav.set_path(np.array([[0.0, 0.0], [10.0, 0.0]]), 0.0)
    nav.back_up(0.0, 0.0, 1.0)
    assert nav.step(0.0, 0.0, 0.0, 0.0, 8.9).status == NavStatus.BACKING
    nav.hold(8.9)  # a failsafe holds it 20 s: not backing time
    assert nav.step(0.0, 0.0, 0.0, 0.0, 28.95).status == NavStatus.BACKING
    assert nav.step(0.0, 0.0, 0.0, 0.0, 29.1).status == NavStatus.BACKED_UP  # 8.05 s backing


def test_time_held_by_a_failsafe_does_not_count_toward_stuck() -> None:
    """4 s driving without progress, held 30.9 s (GPS lost on the way): not stuck until 1 s
    more has been driven — before, the first step after the hold was stuck at once and burnt
    a re-plan."""
    nav = Navigator(VehicleSection(), NavigationSection(stuck_time_s=5.0))
    nav.set_path(np.array([[0.0, 0.0], [20.0, 0.0]]), 0.0)
    assert nav.step(0.0, 0.0, 0.0, 0.0, 0.0).status == NavStatus.DRIVING
    assert nav.step(0.0, 0.0, 0.0, 0.0, 4.0).status == NavStatus.DRIVING
    nav.hold(4.0)
    nav.hold(20.0)  # held on: the hold began at 4 s
    assert nav.step(0.0, 0.0, 0.0, 0.0, 34.9).status == NavStatus.DRIVING  # 4 s driven
    assert nav.step(0.0, 0.0, 0.0, 0.0, 35.8).status == NavStatus.DRIVING  # 4.9 s
    assert nav.step(0.0, 0.0, 0.0, 0.0, 36.0).status == NavStatus.STUCK  # 5.1 s


def test_the_look_ahead_shrinks_round_a_corner_so_the_truck_keeps_clear_of_the_building() -> None:
    """Pure pursuit at 3 m/s looks 4.5 m ahead and cuts a building's corner well inside the
    clearance (on the simulated NE49 mission a cut chord led into a neighbour); told of the
    buildings, the chord to the look-ahead point keeps clearance − corner_cut_m (0.75 m)."""
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    # Round the corner at (0, 10) 1 m out, as the roadmap's grown corners do.
    path = np.array([[-1.0, -8.0], [-1.0, 10.0], [-0.71, 10.71], [0.0, 11.0], [12.0, 11.0]])
    vehicle = VehicleSection(max_speed_mps=4.0, cruise_speed_mps=3.0)
    closest = {}
    for told in (False, True):
        nav = Navigator(vehicle, NavigationSection(), box if told else None, 1.0)
        nav.set_path(path, 0.0)
        cmd, track = drive(nav, -1.0, -8.0, yaw=math.pi / 2, steps=4000)
        assert cmd is not None
        assert cmd.status == NavStatus.ARRIVED
        closest[told] = min(box.distance(shapely.Point(p)) for p in track)
    assert closest[False] < 0.7  # the corner cut
    assert closest[True] >= 0.75


def escape_drive(escape: FenceEscape, truck: Vehicle, t0: float = 0.0, steps: int = 1000):  # type: ignore[no-untyped-def]
    """Drive the simulator's truck with the escape's commands at 50 Hz; the commands sent."""
    dt, sent = 0.02, []
    for k in range(steps):
        st = truck.state
        command = escape.step(st.x_m, st.y_m, st.yaw_rad, t0 + k * dt)
        if command is None:
            break
        sent.append(command)
        assert truck.step(dt, *command, t0 + k * dt) is None, "the escape hit the building"
    return sent


def fence_escape(keep_out, site=None, time_s: float = 10.0) -> FenceEscape:  # type: ignore[no-untyped-def]
    site = shapely.box(-50.0, -50.0, 50.0, 50.0) if site is None else site
    return FenceEscape(keep_out, site, 0.5, 5.0, 0.3, time_s, 0.3, 4.0)


def test_a_truck_nose_in_past_the_fence_backs_straight_out_of_it() -> None:
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    truck = Vehicle(VehicleParams(max_speed_mps=4.0), VehicleState(-0.45, 5.0, 0.0), [("b", box)])
    escape = fence_escape(box)
    depth, out = fence_breach(box, escape.site, (-0.45, 5.0), 0.5, 5.0)
    assert depth == pytest.approx(0.05)
    assert out is not None
    np.testing.assert_allclose(out, [-1.0, 0.0])  # away from the wall
    assert escape.begin(-0.45, 5.0, 0.0, 0.0) is None
    assert escape.reverse
    sent = escape_drive(escape, truck)
    assert escape.outcome == "out"
    assert all(throttle < 0.0 for throttle, _ in sent)
    assert box.distance(shapely.Point(truck.state.x_m, truck.state.y_m)) >= 0.8 - 1e-9
    assert abs(truck.state.y_m - 5.0) < 0.05  # straight back


def test_a_truck_alongside_a_wall_past_the_fence_drives_forward_turning_away() -> None:
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    start = VehicleState(-0.4, 3.0, math.pi / 2)  # along the wall, heading +y
    truck = Vehicle(VehicleParams(max_speed_mps=4.0), start, [("b", box)])
    escape = fence_escape(box)
    assert escape.begin(-0.4, 3.0, math.pi / 2, 0.0) is None
    assert not escape.reverse
    sent = escape_drive(escape, truck)
    assert escape.outcome == "out"
    assert sent[0][0] > 0.0
    assert sent[0][1] > 0.0
    assert truck.state.x_m < -0.8 + 1e-9


def test_a_truck_outside_the_site_backs_toward_it() -> None:
    site = shapely.box(-20.0, -20.0, 20.0, 20.0)
    far = shapely.box(100.0, 100.0, 110.0, 110.0)  # no building near
    truck = Vehicle(VehicleParams(max_speed_mps=4.0), VehicleState(25.2, 0.0, 0.0))
    escape = fence_escape(far, site)
    assert escape.begin(25.2, 0.0, 0.0, 0.0) is None
    assert escape.reverse  # facing away from the site
    escape_drive(escape, truck)
    assert escape.outcome == "out"
    assert truck.state.x_m <= 20.0 + 5.0 - 0.3 + 1e-9


def test_a_fence_escape_that_cannot_move_gives_up_and_one_inside_a_building_does_not_begin() -> (
    None
):
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    escape = fence_escape(box)
    assert escape.begin(-0.45, 5.0, 0.0, 0.0) is None
    t = 0.0
    while escape.step(-0.45, 5.0, 0.0, t) is not None:  # wheels held: the pose never moves
        t += 0.02
    assert escape.outcome.startswith("no progress")
    assert 3.0 < t < 3.1
    assert (
        fence_escape(box).begin(5.0, 5.0, 0.0, 0.0) == "no way out: the pose is inside a building"
    )


def test_a_fence_escape_rides_out_a_settling_pose_and_is_out_only_once_it_stays_out() -> None:
    """After a GPS jump the pose goes 0.3 m further in for 2 s while the truck backs out (the
    filter settling), then comes out: that is progress, measured from the deepest point; a pose that
    pops out for 0.2 s and back is not out; one that stays clear for 0.5 s is."""
    box = shapely.box(0.0, 0.0, 10.0, 10.0)
    escape = fence_escape(box)
    assert escape.begin(-0.45, 5.0, 0.0, 0.0) is None  # 0.05 m in (the limit is 0.5 m)
    t, x = 0.0, -0.45
    while t < 2.0:  # settling: 0.3 m further in
        assert escape.step(x, 5.0, 0.0, t) is not None
        t, x = t + 0.02, -0.45 + 0.3 * t / 2.0
    while x > -0.82:  # then out at 0.3 m/s (at 3 s, 0.05 m in: no better than it began)
        assert escape.step(x, 5.0, 0.0, t) is not None, escape.outcome
        t, x = t + 0.02, x - 0.3 * 0.02
    assert t > 3.5
    assert escape.step(x, 5.0, 0.0, t) is not None  # clear, though not yet for long enough
    assert escape.step(-0.6, 5.0, 0.0, t) is not None  # popped back in
    for _ in range(24):  # clear again, < 0.5 s
        t += 0.02
        assert escape.step(-0.9, 5.0, 0.0, t) is not None
    while escape.step(-0.9, 5.0, 0.0, t) is not None:
        t += 0.02
    assert escape.outcome == "out"
    assert escape.deepest_m == pytest.approx(0.35, abs=0.01)


# --------------------------------------------------------------------------- failsafe table


def inputs(**changes: object) -> FailsafeInputs:
    base: dict[str, object] = {
        "drivers": dict.fromkeys(("gps", "imu", "esc", "ptz", "camera"), ("ok", "receiving")),
        "gps_fix_alive": True,
        "ekf_health": "healthy",
        "ekf_reason": "",
        "gcs_enabled": False,
        "gcs_lost_reason": None,
        "building_distance_m": 5.0,
        "outside_site_m": 0.0,
        "clearance_m": 1.0,
        "loop_stalled_s": None,
    }
    base.update(changes)
    return FailsafeInputs(**base)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("changes", "name", "words"),
    [
        ({"gps_fix_alive": False}, "gps_lost", "no fix"),
        ({"drivers": {"gps": ("lost", "link lost: EIO")}}, "gps_lost", "EIO"),
        ({"ekf_health": "failed", "ekf_reason": "σ 30 m"}, "ekf_failed", "σ 30 m"),
        ({"drivers": {"esc": ("lost", "node 20 silent")}}, "driver_lost", "node 20 silent"),
        ({"gcs_enabled": True, "gcs_lost_reason": "no heartbeat 5 s"}, "gcs_lost", "5 s"),
        ({"building_distance_m": 0.4}, "geofence", "0.40 m from a building"),
        ({"outside_site_m": 5.5}, "geofence", "outside the site"),
        ({"loop_stalled_s": 0.31}, "loop_stall", "0.31 s"),
    ],
)
def test_each_condition_trips_with_its_reason(
    changes: dict[str, object], name: str, words: str
) -> None:
    fs = Failsafe(FailsafeSection())
    tripped = fs.evaluate(inputs(**changes), 0.0)
    assert list(tripped) == [name]
    assert words in tripped[name]


def test_resumption_waits_for_the_configured_healthy_time() -> None:
    fs = Failsafe(FailsafeSection(resume_after_s=2.0))
    assert fs.evaluate(inputs(gps_fix_alive=False), 0.0)
    assert not fs.may_resume(0.5)
    assert fs.evaluate(inputs(), 1.0) == {}
    assert not fs.may_resume(2.9)
    assert fs.may_resume(3.0)
    assert fs.events == 1
    assert {c.name for c in CONDITIONS} == {
        "gps_lost",
        "ekf_failed",
        "driver_lost",
        "gcs_lost",
        "geofence",
        "loop_stall",
    }


def test_an_unused_driver_does_not_hold_the_robot() -> None:
    fs = Failsafe(FailsafeSection(required_drivers=["gps", "imu", "esc"]))
    assert fs.evaluate(inputs(drivers={"ptz": ("lost", "unplugged")}), 0.0) == {}


# --------------------------------------------------------------------------- shots


def test_a_wide_span_gets_overlapping_shots_that_cover_it_and_a_narrow_one_one() -> None:
    wall = FacadeWall(
        0, np.array([10.0, -20.0]), np.array([10.0, 20.0]), np.array([1.0, 0.0]), 15.0
    )
    wide = Span(0, 0.0, 40.0, 0.0, 90.0, 120.0, 0.8)
    narrow = Span(0, 18.0, 22.0, 0.0, 90.0, 20.0, 0.8)
    guard = Guard(0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 15.0, (wide, narrow))
    yaw = math.radians(30.0)
    shots = plan_shots(
        guard,
        (wall,),
        x_m=0.0,
        y_m=0.0,
        yaw_rad=yaw,
        fov_h_deg=60.0,
        overlap=0.5,
        pan_limit_deg=170.0,
        mount_height_m=0.5,
    )
    wide_shots = [s for s in shots if s.span_index == 0]
    # The wide span subtends 2·atan(20/10) = 126.9°: 1 + ⌈(126.9 − 60) / 30⌉ = 4 shots.
    assert len(wide_shots) == 4
    azimuths = sorted(math.degrees(s.pan_rad + yaw) for s in wide_shots)
    assert np.allclose(np.diff(azimuths), 30.0)
    assert azimuths[0] - 30.0 <= -63.4  # both ends of the span inside a frame
    assert azimuths[-1] + 30.0 >= 63.4
    (one,) = [s for s in shots if s.span_index == 1]
    assert math.degrees(one.pan_rad) == pytest.approx(-30.0, abs=1e-9)  # straight east, yaw 30°
    assert one.tilt_rad == pytest.approx(math.radians(15.0))


def test_spans_that_just_touch_are_widened_to_share_the_joint_overlap_and_no_more() -> None:
    """GOODNESSGREEDY's spans tile a wall: on the demo's 74 m wall neighbouring guards shared
    0–1.1 m, a tree stood on a joint, and the images left half the wall unjoined. Widened,
    each side of a joint moves by half the shortfall (the two computed apart, as each guard is
    captured), so the two share exactly ``joint_overlap_m``; the wall's ends, an end with no
    span beyond it, a span inside another and a joint that already overlaps enough stay."""
    wall = FacadeWall(
        0, np.array([10.0, -20.0]), np.array([10.0, 20.0]), np.array([1.0, 0.0]), 15.0
    )
    other = FacadeWall(
        1, np.array([-10.0, 20.0]), np.array([-10.0, -20.0]), np.array([-1.0, 0.0]), 15.0
    )

    def guard(x: float, *spans: tuple[int, float, float]) -> Guard:
        return Guard(
            x,
            0.0,
            0.0,
            0.0,
            1.0,
            0.5,
            23.4,
            tuple(Span(w, a, b, 0.0, 90.0, 60.0, 0.8) for w, a, b in spans),
        )

    a = guard(0.0, (0, 0.0, 12.0), (1, 0.0, 40.0))
    b = guard(1.0, (0, 12.0, 20.0))  # touches a: shares nothing
    c = guard(2.0, (0, 19.0, 30.0))  # shares 1 m with b
    d = guard(3.0, (0, 32.0, 40.0))  # a 2 m gap to c, then the wall's end
    e = guard(4.0, (0, 22.0, 24.0))  # inside c
    tour = [a, b, c, d, e]
    walls = (wall, other)

    def widened(g: Guard) -> list[tuple[float, float]]:
        out = widen_at_joints(g, [o for o in tour if o is not g], walls, 1.5)
        return [(s.s0_m, s.s1_m) for s in out.spans]

    assert widened(a) == [(0.0, 12.75), (0.0, 40.0)]  # the wall's start stays; wall 1 alone
    assert widened(b) == [(11.25, 20.25)]
    assert widened(c) == [(18.75, 31.75)]  # 1 m shared: 0.25 m each; the gap: 3.5 m → 1.75
    assert widened(d) == [(30.25, 40.0)]  # the wall's end stays
    assert widened(e) == [(22.0, 24.0)]
    # Each joint now shares exactly 1.5 m.
    spans = [widened(g)[0] for g in (a, b, c, d)]
    assert [round(p[1] - q[0], 9) for p, q in itertools.pairwise(spans)] == [1.5] * 3
    # Enough overlap already, or 0: the guard itself.
    assert widen_at_joints(c, [b], walls, 1.0).spans == c.spans
    assert widen_at_joints(c, tour, walls, 0.0) is c


def test_a_tall_wall_close_by_gets_rows_of_tilts_up_to_its_top_and_a_far_one_one_row() -> None:
    """From 6 m a 15 m wall's top is 67.5° up: one row at the guard's tilt (23.4°, the
    goodness's φ/2) sees up to 46.8° — the lower 6.9 m (found on NE49's alley: 42 frames of a
    wall, 24 % of it covered). A second row, 20.7° higher, frames the top; from 26 m one row
    sees it all."""
    wall = FacadeWall(0, np.array([6.0, -20.0]), np.array([6.0, 20.0]), np.array([1.0, 0.0]), 15.0)
    narrow = Span(0, 18.0, 22.0, 0.0, 90.0, 20.0, 0.8)
    guard = Guard(0.0, 0.0, 0.0, 0.0, 1.0, 0.5, 23.4, (narrow,))
    kwargs = {"yaw_rad": 0.0, "fov_h_deg": 60.0, "overlap": 0.5, "pan_limit_deg": 170.0}
    shots = plan_shots(
        guard, (wall,), x_m=0.0, y_m=0.0, mount_height_m=0.5, fov_v_deg=46.8, max_rows=3, **kwargs
    )
    assert [s.row for s in shots] == [0, 1]
    assert [s.shot for s in shots] == [0, 1]
    assert all(s.n_shots == 2 for s in shots)
    tilts = [math.degrees(s.tilt_rad) for s in shots]
    assert tilts[0] == pytest.approx(23.4)
    assert tilts[1] + 23.4 == pytest.approx(math.degrees(math.atan2(14.5, 6.0)))  # top framed
    assert tilts[1] - tilts[0] <= 46.8 * 0.5 + 1e-9  # rows overlap by half a view at least
    one_row = plan_shots(guard, (wall,), x_m=0.0, y_m=0.0, mount_height_m=0.5, **kwargs)
    assert len(one_row) == 1  # no vertical field of view given: the guard's tilt only
    far = plan_shots(
        guard, (wall,), x_m=-20.0, y_m=0.0, mount_height_m=0.5, fov_v_deg=46.8, max_rows=3, **kwargs
    )
    assert [s.row for s in far] == [0]
    capped = plan_shots(
        guard,
        (wall,),
        x_m=4.0,
        y_m=0.0,
        mount_height_m=0.5,
        fov_v_deg=46.8,
        max_rows=2,
        tilt_max_deg=40.0,
        **kwargs,
    )
    # 2 m off, the span is 90° wide: two pans in each of the two rows, the top one at the limit
    assert [round(math.degrees(s.tilt_rad), 1) for s in capped] == [23.4, 23.4, 40.0, 40.0]
    # From 6 m one row sees 0.5 + 6 tan 46.8° = 6.9 m of the 15 (46 %); from 12 m 13.3 m (89 %).
    for x_m, rows in ((0.0, [0, 1]), (-6.0, [0])):
        seen = plan_shots(
            guard,
            (wall,),
            x_m=x_m,
            y_m=0.0,
            mount_height_m=0.5,
            fov_v_deg=46.8,
            max_rows=3,
            min_seen=0.66,
            **kwargs,
        )
        assert [s.row for s in seen] == rows


# --------------------------------------------------------------------------- state and systemd


def test_the_state_is_written_atomically_and_refused_for_another_scene(tmp_path: Path) -> None:
    store = StateStore(tmp_path / "state", "abc")
    assert store.load() is None
    store.save({"coverage": [1, 2]})
    assert store.load() == {"coverage": [1, 2]}
    assert [p.name for p in (tmp_path / "state").iterdir()] == ["mission.json"]  # no temporaries
    with pytest.raises(InputError, match="another building"):
        StateStore(tmp_path / "state", "other").load()
    (tmp_path / "state" / "mission.json").write_text("{half")
    with pytest.raises(InputError, match="unreadable state"):
        store.load()


def test_sd_notify_reaches_a_test_owned_socket(tmp_path: Path) -> None:
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as server:
        server.bind(str(path))
        notify = SdNotify({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "2000000"})
        assert notify.watchdog_s == 2.0
        notify.ready("armed: coverage 0.0 %")
        notify.watchdog()
        got = [server.recv(4096).decode() for _ in range(2)]
    assert got == ["READY=1\nSTATUS=armed: coverage 0.0 %", "WATCHDOG=1"]
    assert not SdNotify({}).enabled
    assert (
        SdNotify({"NOTIFY_SOCKET": "x", "WATCHDOG_USEC": "5", "WATCHDOG_PID": "1"}).watchdog_s
        is None
    )
    assert json.dumps(notify.sent)


def test_on_a_clear_straight_the_truck_reaches_its_cruise_speed() -> None:
    """The corner rule slows the truck only where it shortens the look-ahead: an early version
    capped every speed at lookahead_min / lookahead_time (1.33 m/s), and the demo's scan took
    half as long again."""
    vehicle = VehicleSection(max_speed_mps=4.0, cruise_speed_mps=3.0)
    far = shapely.box(0.0, 50.0, 10.0, 60.0)  # a building, well clear of the path
    nav = Navigator(vehicle, NavigationSection(), far, 1.0)
    nav.set_path(np.array([[0.0, 0.0], [60.0, 0.0]]), 0.0)
    cmd = nav.step(10.0, 0.0, 0.0, 1.5, 5.0)
    assert cmd.target_speed_mps == pytest.approx(3.0)
