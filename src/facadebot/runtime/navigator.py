"""Driving to a guard: a free-space path, pure pursuit on the bicycle model, a speed profile.

Pure (no asyncio, no clock): :meth:`Navigator.step` takes the pose and its time and returns
the throttle and steering to command.

- **Path** (:func:`plan_path`): the shortest path over the planner's visibility roadmap
  (:mod:`facadebot.planning.tour`: guards and the convex corners of every block grown by the
  clearance) from the pose to the guard, smoothed where the spline stays in free space. A
  pose outside the free space (GPS noise near a wall) first goes to the nearest free point.
- **Steering**: pure pursuit — the look-ahead point L = max(L_min, v·t_L) ahead along the
  path from the closest point; with α the angle to it in the vehicle frame (rear axle) and
  wheelbase b, the steering angle is δ = atan(2 b sin α / L) (Coulter 1992), clipped to the
  truck's limit and sent as δ / δ_max (positive left).
- **Corners**: pure pursuit cuts every corner by a fraction of its look-ahead (at 3 m/s,
  1.5 s of look-ahead is 4.5 m). Given the buildings, the look-ahead shrinks until the chord
  from the pose to its point keeps ``clearance_m − corner_cut_m`` from them (or as much as
  the pose and the point themselves have), and the speed with it (v ≤ L / t_L): the
  collision-checked look-ahead of regulated pure pursuit (Macenski et al. 2023).
- **Speed**: cruise, capped by √(2 a_dec · remaining) into the guard, by √(a_lat / κ) in
  curves (κ = 2 sin α / L, the arc pure pursuit drives), floored at a crawl until arrival;
  throttle = v / v_max (feedforward) + k (v − v_measured), clipped to 0 … 1 (reversing only
  to back out of a stuck place, below).
- **Arrival**: the remaining distance along the path (or straight to the goal) within the
  tolerance. **Stuck**: the remaining distance has not shrunk by ``stuck_progress_m`` in
  ``stuck_time_s`` of driving (wedged against something, wheels spinning, circling; time
  held by a failsafe or a pause, :meth:`Navigator.hold`, does not count). The threshold must
  be above the pose's noise, or a jittering estimate of a truck that stands still looks like
  progress.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from shapely.geometry import LineString, Point
from shapely.geometry.base import BaseGeometry
from shapely.ops import nearest_points

from facadebot.config.schema import NavigationSection, VehicleSection
from facadebot.errors import GiveUpError
from facadebot.planning.scene import Scene
from facadebot.planning.tour import build_roadmap, smooth_path

FloatArray = npt.NDArray[np.float64]


def plan_path(scene: Scene, start: npt.ArrayLike, goal: npt.ArrayLike) -> FloatArray:
    """(k, 2) a drivable path from ``start`` to ``goal`` through the scene's free space;
    :class:`GiveUpError` when the roadmap has none."""
    s = np.asarray(start, dtype=float).reshape(2)
    g = np.asarray(goal, dtype=float).reshape(2)
    lead: list[FloatArray] = []
    if not scene.in_free_space(s)[0]:
        nearest = nearest_points(scene.free, Point(*s))[0]
        inside = np.array([nearest.x, nearest.y])
        # Step a little further in so the roadmap's segments start inside, not on the edge.
        inward = inside - s
        norm = float(np.hypot(*inward))
        if norm > 0:
            inside = inside + inward / norm * 0.05
        lead, s = [np.asarray(start, dtype=float).reshape(2)], inside
    roadmap = build_roadmap(scene, np.array([s, g]))
    raw = roadmap.path(0, 1)
    path, _fallbacks = smooth_path(raw, scene.free)
    if lead:
        path = np.concatenate([np.array(lead), path])
    return np.asarray(path, dtype=float)


def room_behind(
    keep_out: BaseGeometry, x_m: float, y_m: float, yaw_rad: float, max_m: float, clear_m: float
) -> float:
    """How far a truck at this pose may reverse straight back (up to ``max_m``, in 0.1 m
    steps) with every point of the way at least ``clear_m`` from ``keep_out`` — blind
    reversing into a neighbour is worse than being stuck."""
    bx, by = -math.cos(yaw_rad), -math.sin(yaw_rad)
    room = 0.0
    for k in range(1, round(max_m / 0.1) + 1):
        d = 0.1 * k
        if keep_out.distance(Point(x_m + bx * d, y_m + by * d)) < clear_m:
            break
        room = d
    return room


class NavStatus(enum.StrEnum):
    DRIVING = "driving"
    ARRIVED = "arrived"
    STUCK = "stuck"
    BACKING = "backing"
    """Reversing out of a stuck place (:meth:`Navigator.back_up`)."""
    BACKED_UP = "backed up"
    """The back-up is over (its distance driven, or its time up): re-plan from here."""


@dataclass(frozen=True)
class NavCommand:
    throttle: float
    steering: float
    status: NavStatus
    target_speed_mps: float
    remaining_m: float
    cross_track_m: float


class Navigator:
    """Follows one path at a time (see the module docstring)."""

    def __init__(
        self,
        vehicle: VehicleSection,
        nav: NavigationSection,
        keep_out: BaseGeometry | None = None,
        clearance_m: float = 0.0,
    ) -> None:
        self.vehicle = vehicle
        self.nav = nav
        self.keep_out = keep_out
        """The buildings (None: look-ahead not checked against them)."""
        self.chord_clear_m = max(clearance_m - nav.corner_cut_m, 0.0)
        self._near: BaseGeometry | None = None
        """The buildings within reach of the current path's look-ahead chords."""
        self.max_steer_rad = math.radians(vehicle.max_steer_deg)
        self.path: FloatArray = np.zeros((0, 2))
        self._cum: FloatArray = np.zeros(0)
        self._progress_s = 0.0
        self._best_remaining = math.inf
        self._best_t_s: float | None = None
        self._held_since_s: float | None = None
        self._backup: tuple[FloatArray, float, float] | None = None
        """While backing up: where it began, when, and how far to go."""

    def set_path(self, path: npt.ArrayLike, t_s: float) -> None:
        pts = np.asarray(path, dtype=float).reshape(-1, 2)
        keep = np.r_[True, np.hypot(*np.diff(pts, axis=0).T) > 1e-6]
        self.path = pts[keep]
        seg = np.hypot(*np.diff(self.path, axis=0).T)
        self._cum = np.r_[0.0, np.cumsum(seg)]
        self._progress_s = 0.0
        self._best_remaining, self._best_t_s = math.inf, t_s
        self._held_since_s = None
        self._backup = None
        self._near = None
        if self.keep_out is not None and len(self.path) > 0:
            reach = self.vehicle.max_speed_mps * self.nav.lookahead_time_s
            reach = max(reach, self.nav.lookahead_min_m) + self.chord_clear_m + 1.0
            around = LineString(self.path) if len(self.path) > 1 else Point(self.path[0])
            near = self.keep_out.intersection(around.buffer(reach))
            self._near = None if near.is_empty else near

    def back_up(self, x_m: float, y_m: float, t_s: float, distance_m: float | None = None) -> None:
        """Reverse from here: the next steps drive backwards at ``backup_speed_mps`` until
        ``distance_m`` (default ``backup_m``; the caller passes less where that much room is
        not free behind) is covered or ``backup_time_s`` is up, then say
        :attr:`NavStatus.BACKED_UP` once (the caller re-plans with :meth:`set_path`)."""
        d = self.nav.backup_m if distance_m is None else min(distance_m, self.nav.backup_m)
        self._backup = (np.array([x_m, y_m]), t_s, d)

    def hold(self, t_s: float) -> None:
        """The truck is held (a failsafe, a pause, a capture): from ``t_s`` until the next
        :meth:`step`, time does not count toward stuck — a 20 s GPS outage on the way is not
        20 s without progress."""
        if self._held_since_s is None:
            self._held_since_s = t_s

    @property
    def length_m(self) -> float:
        return float(self._cum[-1]) if len(self._cum) else 0.0

    def step(
        self, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, t_s: float
    ) -> NavCommand:
        """The command for the pose at ``t_s`` (requires :meth:`set_path`)."""
        if len(self.path) == 0:
            raise GiveUpError("navigator has no path")
        if self._held_since_s is not None:
            if self._best_t_s is not None:
                self._best_t_s += max(0.0, t_s - self._held_since_s)
            if self._backup is not None:
                origin, t0, d = self._backup
                self._backup = (origin, t0 + t_s - self._held_since_s, d)
            self._held_since_s = None
        p = np.array([x_m, y_m])
        if self._backup is not None:
            return self._backing(p, yaw_rad, t_s)
        s_here, cross = self._project(p)
        self._progress_s = max(self._progress_s, s_here)
        goal = self.path[-1]
        remaining = max(self.length_m - self._progress_s, 0.0)
        straight = float(np.hypot(*(goal - p)))
        if min(remaining, straight) <= self.nav.arrival_tolerance_m:
            return NavCommand(0.0, 0.0, NavStatus.ARRIVED, 0.0, remaining, cross)
        if self._stuck(remaining, t_s):
            return NavCommand(0.0, 0.0, NavStatus.STUCK, 0.0, remaining, cross)

        wanted = max(self.nav.lookahead_min_m, abs(speed_mps) * self.nav.lookahead_time_s)
        lookahead = self._clear_lookahead(p, wanted)
        target = self._point_at(self._progress_s + lookahead) if remaining > lookahead else goal
        d = target - p
        alpha = math.atan2(d[1], d[0]) - yaw_rad
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        dist = max(float(np.hypot(*d)), 1e-3)
        curvature = 2.0 * math.sin(alpha) / dist
        steer = math.atan(self.vehicle.wheelbase_m * curvature)
        steer = float(np.clip(steer, -self.max_steer_rad, self.max_steer_rad))

        v = self.vehicle.cruise_speed_mps
        v = min(v, math.sqrt(2.0 * self.nav.decel_mps2 * remaining))
        if abs(curvature) > 1e-6:
            v = min(v, math.sqrt(self.nav.lateral_accel_mps2 / abs(curvature)))
        if abs(alpha) > math.pi / 2:  # the path is behind: turn round slowly
            v = min(v, 0.5 * self.vehicle.cruise_speed_mps)
        if lookahead < wanted and self.nav.lookahead_time_s > 0:
            v = min(v, lookahead / self.nav.lookahead_time_s)  # shortened: slower with it
        v = max(v, self.nav.min_speed_mps)
        throttle = v / self.vehicle.max_speed_mps + self.nav.speed_gain * (v - speed_mps)
        throttle = float(np.clip(throttle, 0.0, 1.0))
        return NavCommand(
            throttle, steer / self.max_steer_rad, NavStatus.DRIVING, v, remaining, cross
        )

    def _clear_lookahead(self, p: FloatArray, lookahead: float) -> float:
        """The longest look-ahead, from ``lookahead`` down in steps of a quarter (to 0.25 m),
        whose chord from ``p`` keeps ``chord_clear_m`` from the buildings — or at least what
        the pose and the point have themselves (a pose already closer must still move)."""
        if self._near is None:
            return lookahead
        here = self._near.distance(Point(*p))
        length = lookahead
        while True:
            target = self._point_at(self._progress_s + length)
            need = min(self.chord_clear_m, here, self._near.distance(Point(*target))) - 0.01
            if length <= 0.25 or self._near.distance(LineString([p, target])) >= need:
                return length
            length = max(0.25, 0.75 * length)

    def _backing(self, p: FloatArray, yaw_rad: float, t_s: float) -> NavCommand:
        """Reverse, steering so that the nose swings toward the path's next point (with the
        speed negative, the yaw rate's sign is the steering's opposite)."""
        assert self._backup is not None
        origin, t0, distance = self._backup
        moved = float(np.hypot(*(p - origin)))
        remaining = max(self.length_m - self._progress_s, 0.0)
        if moved >= distance or t_s - t0 >= self.nav.backup_time_s:
            self._backup = None
            return NavCommand(0.0, 0.0, NavStatus.BACKED_UP, 0.0, remaining, 0.0)
        toward = self._point_at(self._progress_s + self.nav.lookahead_min_m) - p
        alpha = math.atan2(toward[1], toward[0]) - yaw_rad
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        steering = float(np.clip(-alpha / (math.pi / 2), -1.0, 1.0))
        throttle = -self.nav.backup_speed_mps / self.vehicle.max_speed_mps
        speed = -self.nav.backup_speed_mps
        return NavCommand(throttle, steering, NavStatus.BACKING, speed, remaining, 0.0)

    def _stuck(self, remaining: float, t_s: float) -> bool:
        if remaining < self._best_remaining - self.nav.stuck_progress_m or self._best_t_s is None:
            self._best_remaining, self._best_t_s = remaining, t_s
        return t_s - self._best_t_s > self.nav.stuck_time_s

    def _project(self, p: FloatArray) -> tuple[float, float]:
        """(arc length of the closest path point at or after the progress so far, distance)."""
        a, b = self.path[:-1], self.path[1:]
        if len(a) == 0:
            return 0.0, float(np.hypot(*(p - self.path[0])))
        ab = b - a
        seg2 = np.maximum((ab**2).sum(axis=1), 1e-12)
        u = np.clip(((p - a) * ab).sum(axis=1) / seg2, 0.0, 1.0)
        closest = a + ab * u[:, None]
        dist = np.hypot(*(closest - p).T)
        s = self._cum[:-1] + u * np.sqrt(seg2)
        # Only look a little behind the progress so a path that doubles back is not skipped.
        dist = np.where(s >= self._progress_s - 1.0, dist, np.inf)
        k = int(np.argmin(dist))
        return float(s[k]), float(dist[k])

    def _point_at(self, s: float) -> FloatArray:
        s = float(np.clip(s, 0.0, self.length_m))
        k = int(np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self.path) - 2))
        seg = self._cum[k + 1] - self._cum[k]
        u = 0.0 if seg <= 0 else (s - self._cum[k]) / seg
        return np.asarray(self.path[k] + u * (self.path[k + 1] - self.path[k]), dtype=float)


def fence_breach(
    keep_out: BaseGeometry,
    site: BaseGeometry,
    p: npt.ArrayLike,
    limit_m: float,
    site_margin_m: float,
) -> tuple[float, FloatArray | None]:
    """How far ``p`` is inside the geofence's breach (> 0: breached, as the failsafe's
    ``geofence`` condition judges it; ≤ 0: that far clear of it), and the unit vector out of
    it — away from the nearest building, or toward the site where that is the deeper breach
    (None where it is not defined: inside a building)."""
    xy = np.asarray(p, dtype=float).reshape(2)
    pt = Point(*xy)
    building = limit_m - keep_out.distance(pt)
    outside = site.distance(pt) - site_margin_m
    if building >= outside:
        q = nearest_points(keep_out, pt)[0]
        v = xy - np.array([q.x, q.y])
    else:
        q = nearest_points(site, pt)[0]
        v = np.array([q.x, q.y]) - xy
    n = float(np.hypot(*v))
    return float(max(building, outside)), (None if n < 1e-6 else v / n)


OUT_HOLD_S = 0.5
"""A fence escape is out once the pose has been clear for this long."""
PROGRESS_S, PROGRESS_M = 3.0, 0.1
"""A fence escape that has not come this far back from its deepest point in this long stops."""


@dataclass
class FenceEscape:
    """Driving out of a geofence breach (``[failsafe] fence_recovery = "back_away"``): at
    ``backup_speed_mps``, in reverse when the truck faces into the breach, else forward —
    steering so that the direction of travel turns toward the way out (away
    from the nearest building, or back toward the site), until the pose is
    ``fence_recovery_margin_m`` clear of the fence and has stayed so for :data:`OUT_HOLD_S`
    (a pose that settles after a GPS jump swings back and forth across the limit); it gives up
    (the caller holds) when that takes longer than ``fence_recovery_time_s`` or has not gained
    0.1 m in the 3 s since it was deepest in (a pose settling after a GPS jump may first go
    further in while the truck backs out).

    Pure: :meth:`begin` looks at the pose, :meth:`step` returns each command."""

    keep_out: BaseGeometry
    site: BaseGeometry
    limit_m: float
    site_margin_m: float
    margin_m: float
    time_s: float
    speed_mps: float
    max_speed_mps: float
    reverse: bool = False
    t0_s: float = 0.0
    depth0_m: float = 0.0
    outcome: str = ""
    """Why the escape ended: ``out`` or the reason it gave up (empty while it runs)."""
    out_since_s: float | None = None
    """When the pose last came ``margin_m`` clear (None: it is not)."""
    deepest_m: float = 0.0
    deepest_t_s: float = 0.0
    """How far in the pose has been at most, and when."""

    def breach(self, p: FloatArray) -> tuple[float, FloatArray | None]:
        return fence_breach(self.keep_out, self.site, p, self.limit_m, self.site_margin_m)

    def begin(self, x_m: float, y_m: float, yaw_rad: float, t_s: float) -> str | None:
        """Choose forward or reverse; returns why there is no way out (None: there is)."""
        p = np.array([x_m, y_m])
        depth, n = self.breach(p)
        if n is None:
            return "no way out: the pose is inside a building"
        ahead = np.array([math.cos(yaw_rad), math.sin(yaw_rad)])
        # Reverse only when the truck faces into the breach; alongside it, forward turns out.
        self.reverse = float(ahead @ n) < -0.2
        way = -ahead if self.reverse else ahead
        self.t0_s, self.depth0_m = t_s, depth
        self.deepest_m, self.deepest_t_s = depth, t_s
        gained = [depth - self.breach(p + way * d)[0] for d in (0.25, 0.5)]
        if min(gained) <= 0.0 and abs(float(ahead @ n)) > 0.2:
            return "no way out: straight ahead and straight back both lead further in"
        return None

    def step(
        self, x_m: float, y_m: float, yaw_rad: float, t_s: float
    ) -> tuple[float, float] | None:
        """(throttle, steering) toward the way out, or None once it is over (see
        :attr:`outcome`)."""
        p = np.array([x_m, y_m])
        depth, n = self.breach(p)
        if depth > -self.margin_m:
            self.out_since_s = None
        elif self.out_since_s is None:
            self.out_since_s = t_s
        if self.out_since_s is not None and t_s - self.out_since_s >= OUT_HOLD_S:
            self.outcome = "out"
            return None
        elapsed = t_s - self.t0_s
        if elapsed > self.time_s:
            self.outcome = f"not out after {self.time_s:g} s ({depth:+.2f} m)"
            return None
        if depth > self.deepest_m:
            self.deepest_m, self.deepest_t_s = depth, t_s
        stalled = t_s - self.deepest_t_s
        if stalled > PROGRESS_S and depth > self.deepest_m - PROGRESS_M:
            self.outcome = (
                f"no progress in {stalled:.1f} s ({depth:+.2f} m, began {self.depth0_m:+.2f} m, "
                f"deepest {self.deepest_m:+.2f} m)"
            )
            return None
        if n is None:
            self.outcome = "no way out: the pose is inside a building"
            return None
        travel = yaw_rad + (math.pi if self.reverse else 0.0)
        beta = math.atan2(n[1], n[0]) - travel
        beta = math.atan2(math.sin(beta), math.cos(beta))
        # Reversing, the direction of travel turns opposite to the steering.
        steering = float(np.clip((-beta if self.reverse else beta) / (math.pi / 2), -1.0, 1.0))
        throttle = self.speed_mps / self.max_speed_mps
        return (-throttle if self.reverse else throttle), steering
