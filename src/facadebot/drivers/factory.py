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

    def named(self) -> dict[str, GpsDriver | PtzDriver | EscDriver | ImuDriver | CameraDriver]:
        """Driver by its name in ``[failsafe] required_drivers`` (gps, imu, esc, ptz, camera)."""
        return {
            "gps": self.gps,
            "imu": self.imu,
            "esc": self.esc,
            "ptz": self.ptz,
            "camera": self.camera,
        }


def drivers_from_config(devices: DevicesSection) -> RobotDrivers:
    """One driver per device section, with the section's settings (nothing is opened yet)."""
    gps, ptz, can, imu, video = devices.gps, devices.ptz, devices.can, devices.imu, devices.video
    return RobotDrivers(
        gps=GpsDriver(gps.port, gps.baud, timeout_s=gps.timeout_s),
        ptz=PtzDriver(
            ptz.port,
            ptz.baud,
            address=ptz.address,
            pan_counts_per_deg=ptz.pan_counts_per_deg,
            tilt_counts_per_deg=ptz.tilt_counts_per_deg,
            move_timeout_s=ptz.move_timeout_s,
            timeout_s=ptz.timeout_s,
        ),
        esc=EscDriver(
            interface=can.interface,
            channel=can.channel,
            bitrate=can.bitrate,
            node_id=can.node_id,
            esc_index=can.esc_index,
            servo_actuator_id=can.servo_actuator_id,
            command_rate_hz=can.command_rate_hz,
            node_timeout_s=can.node_timeout_s,
            hop_limit=can.hop_limit,
        ),
        imu=ImuDriver(imu.url, timeout_s=imu.timeout_s),
        camera=CameraDriver(video.source),
    )
