"""The robot's drivers, built from the ``[devices]`` sections of its typed config."""

from __future__ import annotations

from dataclasses import dataclass

from facadebot.config.schema import DevicesSection

from .esc import EscDriver
from .gps import GpsDriver
from .imu import ImuDriver
from .ptz import PtzDriver
from .video import CameraDriver


@dataclass
class RobotDrivers:
    gps: GpsDriver
    ptz: PtzDriver
    esc: EscDriver
    imu: ImuDriver
    camera: CameraDriver

    def all(self) -> list[GpsDriver | PtzDriver | EscDriver | ImuDriver | CameraDriver]:
        return [self.gps, self.ptz, self.esc, self.imu, self.camera]


def drivers_from_config(devices: DevicesSection) -> RobotDrivers:
    """One driver per device section, with the section's settings (nothing is opened yet);
    each driver's ``from_config`` reads its section (the probes use the same)."""
    return RobotDrivers(
        gps=GpsDriver.from_config(devices.gps),
        ptz=PtzDriver.from_config(devices.ptz),
        esc=EscDriver.from_config(devices.can),
        imu=ImuDriver.from_config(devices.imu),
        camera=CameraDriver.from_config(devices.video),
    )
