"""The truck: a kinematic bicycle driven by its ESC and steering servo outputs.

State (local ENU, the rear axle's centre, as everywhere in facadebot): ``x_m, y_m``,
``yaw_rad`` (0 east, counter-clockwise), forward ``speed_mps`` of the wheels' contact, the
front wheels' ``steer_rad`` (positive left), and the odometer ``driven_m``.

Inputs each step, as the mock DroneCAN nodes hold them: ``throttle`` in −1 … 1 (the ESC's
output: a speed set-point ``throttle × max_speed_mps``, negative is reverse) and ``steering``
in −1 … 1 (the servo's output: ``steering × max_steer`` positive *left*, i.e. counter-clockwise
when driving forward). The model, over a step dt:

- the steering angle moves toward its set-point at most ``steer_rate_dps`` (a servo's speed);
- the speed moves toward its set-point at most ``accel_mps2`` (``brake_mps2`` when slowing);
- optional wheel slip: the ground speed is the wheels' × (1 − ``wheel_slip``);
- the pose integrates ẋ = v cos ψ, ẏ = v sin ψ, ψ̇ = v tan δ / L at the step's mid-point yaw;
- the body, a ``body_length_m × body_width_m`` rectangle starting ``rear_overhang_m`` behind
  the rear axle, may not enter a building: a step that would end inside one is refused, the
  truck stops where it was and a :class:`Collision` is recorded — once per contact: creeping
  on into the same wall is the same contact until the body has been 5 cm clear of it.

Pure and clock-free: the caller passes dt.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import shapely
from shapely.geometry import Point, Polygon

from facadebot.errors import InputError

CONTACT_M = 0.05
"""A collision lasts until the body is this far clear of the building again."""


@dataclass(frozen=True)
class VehicleParams:
    wheelbase_m: float = 0.32
    max_steer_deg: float = 30.0
    max_speed_mps: float = 2.0
    accel_mps2: float = 2.0
    brake_mps2: float = 4.0
    steer_rate_dps: float = 300.0
    wheel_slip: float = 0.0
    body_length_m: float = 0.55
    body_width_m: float = 0.30
    rear_overhang_m: float = 0.12

    def __post_init__(self) -> None:
        if not 0.0 <= self.wheel_slip < 1.0:
            raise InputError(f"wheel_slip must be in [0, 1) (got {self.wheel_slip})")
        for name in ("wheelbase_m", "max_steer_deg", "max_speed_mps", "accel_mps2", "brake_mps2"):
            if not getattr(self, name) > 0:
                raise InputError(f"{name} must be positive (got {getattr(self, name)})")


@dataclass
class VehicleState:
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float = 0.0
    steer_rad: float = 0.0
    driven_m: float = 0.0
    yaw_rate_radps: float = 0.0
    accel_mps2: float = 0.0


@dataclass(frozen=True)
class Collision:
    t_s: float
    x_m: float
    y_m: float
    building: str
    """The ident of the building hit."""


@dataclass
class Vehicle:
    params: VehicleParams
    state: VehicleState
    obstacles: Sequence[tuple[str, Polygon]] = ()
    """(building ident, footprint) the body may not enter."""
    collisions: list[Collision] = field(default_factory=list)
    in_contact: bool = False

    def __post_init__(self) -> None:
        self._tree = shapely.STRtree([poly for _, poly in self.obstacles])
        hit = self.hits(self.state.x_m, self.state.y_m, self.state.yaw_rad)
        if hit is not None:
            raise InputError(
                f"the truck's start ({self.state.x_m:.2f}, {self.state.y_m:.2f}) is inside "
                f"building {hit}"
            )

    def body(self, x: float, y: float, yaw: float) -> Polygon:
        """The body's outline at a pose."""
        p = self.params
        c, s = math.cos(yaw), math.sin(yaw)
        back, front, half = (
            -p.rear_overhang_m,
            p.body_length_m - p.rear_overhang_m,
            p.body_width_m / 2,
        )
        pts = [(back, -half), (front, -half), (front, half), (back, half)]
        return Polygon([(x + c * a - s * b, y + s * a + c * b) for a, b in pts])

    def hits(self, x: float, y: float, yaw: float) -> str | None:
        """The ident of a building the body would be in at this pose, else ``None``."""
        if not self.obstacles:
            return None
        found = self._tree.query(self.body(x, y, yaw), predicate="intersects")
        return self.obstacles[int(found[0])][0] if len(found) else None

    def clearance_m(self) -> float:
        """How far the pose (the rear axle's centre) is from the nearest building (inf: none)."""
        if not self.obstacles:
            return math.inf
        here = Point(self.state.x_m, self.state.y_m)
        nearest = self._tree.nearest(here)
        return float(here.distance(self.obstacles[int(nearest)][1]))

    def step(self, dt_s: float, throttle: float, steering: float, t_s: float) -> Collision | None:
        """Advance by ``dt_s`` under the given ESC and servo outputs (see the module docstring);
        the collision this step began, if any."""
        p, st = self.params, self.state
        throttle = min(1.0, max(-1.0, throttle))
        steering = min(1.0, max(-1.0, steering))
        max_steer = math.radians(p.max_steer_deg)
        steer_target = steering * max_steer
        max_turn = math.radians(p.steer_rate_dps) * dt_s
        st.steer_rad += min(max_turn, max(-max_turn, steer_target - st.steer_rad))
        v_target = throttle * p.max_speed_mps
        slowing = abs(v_target) < abs(st.speed_mps) or v_target * st.speed_mps < 0
        limit = (p.brake_mps2 if slowing else p.accel_mps2) * dt_s
        v_old = st.speed_mps
        st.speed_mps += min(limit, max(-limit, v_target - st.speed_mps))
        st.accel_mps2 = (st.speed_mps - v_old) / dt_s
        ground = 0.5 * (v_old + st.speed_mps) * (1.0 - p.wheel_slip)
        yaw_rate = ground * math.tan(st.steer_rad) / p.wheelbase_m
        mid = st.yaw_rad + 0.5 * yaw_rate * dt_s
        x = st.x_m + ground * math.cos(mid) * dt_s
        y = st.y_m + ground * math.sin(mid) * dt_s
        yaw = math.atan2(
            math.sin(st.yaw_rad + yaw_rate * dt_s), math.cos(st.yaw_rad + yaw_rate * dt_s)
        )
        hit = self.hits(x, y, yaw) if ground != 0.0 else None
        if hit is not None:
            st.speed_mps = 0.0
            st.accel_mps2 = 0.0
            st.yaw_rate_radps = 0.0
            if self.in_contact:
                return None
            self.in_contact = True
            collision = Collision(t_s, st.x_m, st.y_m, hit)
            self.collisions.append(collision)
            return collision
        if self.in_contact:  # still touching until 5 cm clear: creeping on is one contact
            near = self._tree.query(self.body(x, y, yaw).buffer(CONTACT_M), predicate="intersects")
            self.in_contact = bool(len(near))
        st.driven_m += abs(ground) * dt_s
        st.x_m, st.y_m, st.yaw_rad, st.yaw_rate_radps = x, y, yaw, yaw_rate
        return None
