"""Typed configuration of every facadebot process: the schema and its TOML loader."""

from .loader import dump_toml, kind_of, load_config, read_toml, validate_config
from .schema import (
    KINDS,
    CameraSection,
    EkfSection,
    MosaicSection,
    PlanningSection,
    RobotConfig,
    Section,
    SimConfig,
    ToolsConfig,
    VehicleSection,
    WorkerConfig,
    WorldSection,
)

__all__ = [
    "KINDS",
    "CameraSection",
    "EkfSection",
    "MosaicSection",
    "PlanningSection",
    "RobotConfig",
    "Section",
    "SimConfig",
    "ToolsConfig",
    "VehicleSection",
    "WorkerConfig",
    "WorldSection",
    "dump_toml",
    "kind_of",
    "load_config",
    "read_toml",
    "validate_config",
]
