"""The robot settings a ground station may read and change, as MAVLink parameters.

One table, :data:`PARAMS`: MAVLink name (at most 16 characters) → a key of ``robot.toml``.
Names follow ArduPilot Rover's where the meaning is the same (CRUISE_SPEED, FS_GCS_ENABLE,
FS_GCS_TIMEOUT); the robot's own carry an ``FB_`` prefix. A new value is typed and
range-checked by the config schema itself: the changed config is validated whole by
:class:`~facadebot.config.schema.RobotConfig` (so cross-field rules such as
cruise ≤ max speed apply), and a refusal names the rule that failed.

Values travel as MAVLink's float with the C-cast encoding (MAV_PROTOCOL_CAPABILITY_PARAM_
ENCODE_C_CAST): an integer parameter is sent as the float of its value. A float is kept as
the shortest decimal that round-trips through float32, so ``param set CRUISE_SPEED 1.2``
stores 1.2, not 1.2000000476837158.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError

from facadebot.config.loader import explain
from facadebot.config.schema import RobotConfig

# MAV_PARAM_TYPE
PARAM_TYPE_INT8 = 2
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9


@dataclass(frozen=True)
class ParamSpec:
    name: str
    """MAVLink param_id (≤ 16 characters)."""
    key: str
    """Dotted key of ``robot.toml``."""
    kind: Literal["float", "int", "bool", "enum"]
    unit: str
    description: str
    choices: dict[int, str] = field(default_factory=dict)
    """``enum`` only: parameter value → config value."""

    @property
    def param_type(self) -> int:
        return {"float": PARAM_TYPE_REAL32, "int": PARAM_TYPE_INT32}.get(self.kind, PARAM_TYPE_INT8)


PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("CRUISE_SPEED", "vehicle.cruise_speed_mps", "float", "m/s", "speed in AUTO"),
    ParamSpec("FB_SPEED_MAX", "vehicle.max_speed_mps", "float", "m/s", "speed limit"),
    ParamSpec("FB_CLEARANCE", "planning.clearance_m", "float", "m", "distance kept from buildings"),
    ParamSpec(
        "FS_GCS_ENABLE", "gcs.failsafe_enabled", "bool", "", "lost GCS link triggers failsafe"
    ),
    ParamSpec("FS_GCS_TIMEOUT", "gcs.link_timeout_s", "float", "s", "no GCS heartbeat: link lost"),
    ParamSpec(
        "FS_GCS_ACTION",
        "gcs.failsafe_action",
        "enum",
        "",
        "on a lost link: 1 RTL, 2 HOLD (ArduPilot's FS_ACTION numbers)",
        {1: "rtl", 2: "hold"},
    ),
    ParamSpec("FB_MANUAL_TMO", "gcs.manual_timeout_s", "float", "s", "MANUAL: no input → neutral"),
    ParamSpec("FB_GPS_TMO", "ekf.gps_timeout_s", "float", "s", "no GPS fix: position stale"),
    ParamSpec("FB_HEADING_TMO", "ekf.heading_timeout_s", "float", "s", "no heading: heading stale"),
    ParamSpec("FB_HDOP_MAX", "ekf.hdop_max", "float", "", "fixes with a larger HDOP ignored"),
    ParamSpec(
        "FB_MIN_SATS", "ekf.min_satellites", "int", "", "fixes with fewer satellites ignored"
    ),
    ParamSpec("FB_CAN_NODE_TMO", "devices.can.node_timeout_s", "float", "s", "ESC/servo node lost"),
    ParamSpec("FB_IMU_TMO", "devices.imu.timeout_s", "float", "s", "orientation board lost"),
)
BY_NAME = {p.name: p for p in PARAMS}


def _get(config: RobotConfig, key: str) -> Any:
    value: Any = config
    for part in key.split("."):
        value = getattr(value, part)
    return value


def param_value(config: RobotConfig, spec: ParamSpec) -> float:
    """The parameter's value as PARAM_VALUE's float (C-cast encoding)."""
    value = _get(config, spec.key)
    if spec.kind == "enum":
        return float(next(k for k, v in spec.choices.items() if v == value))
    return float(value)


class ParamRefusedError(ValueError):
    """A PARAM_SET value that the schema (or the parameter's type) refuses; the message is
    the reason sent to the ground station."""


def _typed(spec: ParamSpec, value: float) -> Any:
    if not math.isfinite(value):
        raise ParamRefusedError(f"{spec.name}: must be a finite number (got {value})")
    if spec.kind == "float":
        # The shortest decimal that is the same float32: what the operator typed.
        return float(str(np.float32(value)))
    if value != round(value):
        raise ParamRefusedError(f"{spec.name}: must be a whole number (got {value:g})")
    whole = round(value)
    if spec.kind == "int":
        return whole
    if spec.kind == "bool":
        if whole not in (0, 1):
            raise ParamRefusedError(f"{spec.name}: must be 0 or 1 (got {whole})")
        return bool(whole)
    if whole not in spec.choices:
        listed = ", ".join(f"{k} {v.upper()}" for k, v in spec.choices.items())
        raise ParamRefusedError(f"{spec.name}: must be one of {listed} (got {whole})")
    return spec.choices[whole]


def with_param(config: RobotConfig, spec: ParamSpec, value: float) -> RobotConfig:
    """``config`` with one parameter changed, validated whole by the schema; raises
    :class:`ParamRefusedError` naming the rule that failed."""
    data = config.model_dump()
    *sections, leaf = spec.key.split(".")
    table = data
    for part in sections:
        table = table[part]
    table[leaf] = _typed(spec, value)
    try:
        return RobotConfig.model_validate(data)
    except ValidationError as err:
        problems = "; ".join(explain(RobotConfig, err.errors()))
        raise ParamRefusedError(f"{spec.name}: {problems}") from err
