"""The truck's bicycle model: limits, turning radius, the ESC's timeout, collisions."""

from __future__ import annotations

import math

import pytest
from shapely.geometry import Polygon

from facadebot.drivers.mock.dronecan_nodes import MockNode
from facadebot.errors import InputError
from facadebot.sim.vehicle import Vehicle, VehicleParams, VehicleState

DT = 0.02


def drive(v: Vehicle, seconds: float, throttle: float, steering: float, t0: float = 0.0) -> float:
    t = t0
    for _ in range(round(seconds / DT)):
        t += DT
        v.step(DT, throttle, steering, t)
    return t


def test_speed_ramps_at_the_acceleration_limit_to_the_throttles_set_point() -> None:
    v = Vehicle(VehicleParams(max_speed_mps=2.0, accel_mps2=2.0), VehicleState(0.0, 0.0, 0.0))
    drive(v, 0.5, 1.0, 0.0)
    assert v.state.speed_mps == pytest.approx(1.0, abs=1e-9)
    drive(v, 2.0, 0.5, 0.0)  # back down to 1 m/s: already there
    assert v.state.speed_mps == pytest.approx(1.0)
    drive(v, 2.0, 1.0, 0.0)
    assert v.state.speed_mps == pytest.approx(2.0)
    assert v.state.y_m == pytest.approx(0.0)
    assert v.state.yaw_rad == 0.0
    # Distance: ½·2·0.5² + 1·2 + (ramp 1→2 in 0.5 s: 0.75) + 2·1.5
    assert v.state.x_m == pytest.approx(0.25 + 2.0 + 0.75 + 3.0, abs=1e-6)
    assert v.state.driven_m == pytest.approx(v.state.x_m)


def test_full_left_steering_drives_a_circle_of_the_bicycle_radius() -> None:
    p = VehicleParams(wheelbase_m=0.32, max_steer_deg=30.0, steer_rate_dps=1e6)
    v = Vehicle(p, VehicleState(0.0, 0.0, 0.0, speed_mps=1.0))
    radius = p.wheelbase_m / math.tan(math.radians(30.0))
    t = drive(v, 2 * math.pi * radius / 1.0, 0.5, 1.0)  # 0.5 × 2 m/s = 1 m/s
    assert t > 0
    assert math.hypot(v.state.x_m, v.state.y_m) < 0.01  # back where it started
    v2 = Vehicle(p, VehicleState(0.0, 0.0, 0.0, speed_mps=1.0))
    drive(v2, math.pi * radius / 1.0, 0.5, 1.0)  # half a circle: at (0, 2R), facing west
    assert v2.state.y_m == pytest.approx(2 * radius, abs=0.01)
    assert abs(v2.state.yaw_rad) == pytest.approx(math.pi, abs=0.01)
    assert v2.state.yaw_rate_radps > 0  # left is counter-clockwise


def test_the_servo_turns_at_its_rate_limit() -> None:
    v = Vehicle(
        VehicleParams(steer_rate_dps=100.0, max_steer_deg=30.0), VehicleState(0.0, 0.0, 0.0)
    )
    drive(v, 0.1, 0.0, -1.0)
    assert math.degrees(v.state.steer_rad) == pytest.approx(-10.0)
    drive(v, 1.0, 0.0, -1.0)
    assert math.degrees(v.state.steer_rad) == pytest.approx(-30.0)


def test_wheel_slip_shortens_the_distance_over_ground() -> None:
    plain = Vehicle(VehicleParams(), VehicleState(0.0, 0.0, 0.0, speed_mps=1.0))
    slipping = Vehicle(VehicleParams(wheel_slip=0.2), VehicleState(0.0, 0.0, 0.0, speed_mps=1.0))
    drive(plain, 2.0, 0.5, 0.0)
    drive(slipping, 2.0, 0.5, 0.0)
    assert slipping.state.x_m == pytest.approx(0.8 * plain.state.x_m)


def test_the_esc_nodes_own_timeout_stops_the_truck_when_commands_stop() -> None:
    esc = MockNode(bus=None, node_id=20, command_timeout_s=0.5)
    v = Vehicle(VehicleParams(), VehicleState(0.0, 0.0, 0.0))
    esc.command(0.5, now=0.0)
    t = 0.0
    for _ in range(150):  # 3 s; commands stopped at t = 0
        t += DT
        esc.check_timeout(t)
        v.step(DT, esc.output, 0.0, t)
    assert esc.timed_out.is_set()
    assert esc.output == 0.0
    assert v.state.speed_mps == 0.0
    # 0.5 s of ramping toward 1 m/s (0.25 m), then braking from there at 4 m/s² (0.125 m).
    assert v.state.x_m == pytest.approx(0.375, abs=0.03)


def test_a_building_stops_the_truck_and_the_collision_is_recorded_once() -> None:
    wall = Polygon([(5, -10), (6, -10), (6, 10), (5, 10)])
    v = Vehicle(VehicleParams(), VehicleState(0.0, 0.0, 0.0), [("way/1", wall)])
    drive(v, 10.0, 1.0, 0.0)
    assert len(v.collisions) == 1
    hit = v.collisions[0]
    assert hit.building == "way/1"
    front = v.state.x_m + 0.55 - 0.12
    assert 4.9 < front <= 5.0
    assert v.state.speed_mps == 0.0
    drive(v, 1.0, -0.5, 0.0, t0=10.0)  # backing off is allowed
    assert v.state.x_m < hit.x_m - 0.1
    assert not v.in_contact


def test_a_start_inside_a_building_is_refused() -> None:
    box = Polygon([(-1, -1), (1, -1), (1, 1), (-1, 1)])
    with pytest.raises(InputError, match="inside building b"):
        Vehicle(VehicleParams(), VehicleState(0.0, 0.0, 0.0), [("b", box)])
