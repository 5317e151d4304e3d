"""Failsafe conditions: one table of what makes the robot hold, checked against one snapshot.

Each row of :data:`CONDITIONS` is a name, a check that returns the reason when the condition
trips (None when healthy) and a description. :class:`Failsafe` evaluates them all on every
call — the daemon calls it at the control rate *and* from the drivers' health listeners, so a
lost link is acted on in the same loop iteration — and answers two questions: is any condition
tripped now (then the command is neutral and the mission enters FAILSAFE with the reasons), and
have all of them been healthy for ``resume_after_s`` (then the mission may resume, by itself or
on the operator's word, per ``[failsafe] resume``).

The conditions and their ArduPilot Rover counterparts (FS_ACTION Hold):

- ``gps_lost``: the GPS driver lost its link, or no fix for the topic's staleness budget;
- ``ekf_failed``: the EKF's position health is *failed* (FS_EKF_ACTION);
- ``driver_lost``: a driver named in ``required_drivers`` lost its link or went silent;
- ``gcs_lost``: the ground-station link's heartbeat timed out (FS_GCS_ENABLE, when enabled);
- ``geofence``: the pose is closer to a building than the clearance (less a tolerance), or
  further outside the site — the free space around the target — than a margin (fence breach);
- ``loop_stall``: the main loop did not run for ``loop_stall_s`` (seen by a watchdog thread;
  ArduPilot's CPU failsafe, 0.2 s).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from facadebot.config.schema import FailsafeSection

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FailsafeInputs:
    """What the conditions look at, gathered by the daemon at one instant."""

    drivers: dict[str, tuple[str, str]]
    """Driver name → (health, reason)."""
    gps_fix_alive: bool
    ekf_health: str
    ekf_reason: str
    gcs_enabled: bool
    gcs_lost_reason: str | None
    """None while the ground station is heard (or the check is off)."""
    building_distance_m: float | None
    """Distance from the pose to the nearest building (None: no pose yet)."""
    outside_site_m: float
    """How far the pose is outside the site (0 inside)."""
    clearance_m: float
    loop_stalled_s: float | None
    """Duration of the last main-loop stall the watchdog saw since the previous check."""


Check = Callable[[FailsafeInputs, FailsafeSection], str | None]


@dataclass(frozen=True)
class Condition:
    name: str
    check: Check
    doc: str


def _gps_lost(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    health, reason = i.drivers.get("gps", ("ok", ""))
    if health == "lost":
        return f"GPS lost: {reason}"
    if not i.gps_fix_alive:
        return "GPS lost: no fix received within its staleness budget"
    return None


def _ekf_failed(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    if cfg.ekf_failed and i.ekf_health == "failed":
        return f"EKF failed: {i.ekf_reason}"
    return None


def _driver_lost(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    lost = [
        f"{name} lost ({i.drivers[name][1]})"
        for name in cfg.required_drivers
        if name != "gps" and i.drivers.get(name, ("ok", ""))[0] == "lost"
    ]
    return "; ".join(lost) if lost else None


def _gcs_lost(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    if i.gcs_enabled and i.gcs_lost_reason is not None:
        return f"ground station lost: {i.gcs_lost_reason}"
    return None


def _geofence(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    limit = i.clearance_m - cfg.geofence_tolerance_m
    if i.building_distance_m is not None and i.building_distance_m < limit:
        return (
            f"geofence: {i.building_distance_m:.2f} m from a building "
            f"(clearance {i.clearance_m:g} m less {cfg.geofence_tolerance_m:g} m)"
        )
    if i.outside_site_m > cfg.site_margin_m:
        return (
            f"geofence: {i.outside_site_m:.2f} m outside the site (margin {cfg.site_margin_m:g} m)"
        )
    return None


def _loop_stall(i: FailsafeInputs, cfg: FailsafeSection) -> str | None:
    if i.loop_stalled_s is not None:
        return f"main loop stalled for {i.loop_stalled_s:.2f} s (limit {cfg.loop_stall_s:g} s)"
    return None


CONDITIONS: tuple[Condition, ...] = (
    Condition("gps_lost", _gps_lost, "GPS link lost or no fix within the staleness budget"),
    Condition("ekf_failed", _ekf_failed, "EKF position health failed"),
    Condition("driver_lost", _driver_lost, "a required driver lost its link or went silent"),
    Condition("gcs_lost", _gcs_lost, "ground-station heartbeat timed out (when enabled)"),
    Condition("geofence", _geofence, "too close to a building, or outside the site"),
    Condition("loop_stall", _loop_stall, "the main loop stalled (watchdog thread)"),
)
"""Every failsafe condition (see the module docstring)."""


@dataclass
class Failsafe:
    config: FailsafeSection
    tripped: dict[str, str] = field(default_factory=dict)
    """Condition name → reason, for the conditions tripped at the last evaluation."""
    healthy_since_s: float | None = None
    events: int = 0
    """How many times a condition tripped (each rising edge)."""

    def evaluate(self, inputs: FailsafeInputs, t_s: float) -> dict[str, str]:
        """Check every condition; returns the tripped ones (name → reason)."""
        now = {}
        for cond in CONDITIONS:
            reason = cond.check(inputs, self.config)
            if reason is not None:
                now[cond.name] = reason
        for name, reason in now.items():
            if name not in self.tripped:
                self.events += 1
                log.warning("failsafe %s: %s", name, reason, extra={"failsafe": name})
        for name in self.tripped.keys() - now.keys():
            log.info("failsafe %s cleared", name, extra={"failsafe": name})
        self.tripped = now
        if now:
            self.healthy_since_s = None
        elif self.healthy_since_s is None:
            self.healthy_since_s = t_s
        return now

    def reason(self) -> str:
        return "; ".join(self.tripped.values())

    def may_resume(self, t_s: float) -> bool:
        """All conditions healthy for at least ``resume_after_s``."""
        return (
            not self.tripped
            and self.healthy_since_s is not None
            and t_s - self.healthy_since_s >= self.config.resume_after_s
        )
