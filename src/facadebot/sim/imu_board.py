"""The orientation sensor board: MAVLink on loopback UDP, its readings from the truth.

It behaves like the mock board of :mod:`facadebot.drivers.mock.mavlink_board` (and like an
ArduPilot-style sensor board): HEARTBEAT at 1 Hz; ``MAV_CMD_SET_MESSAGE_INTERVAL`` answered
with ``COMMAND_ACK`` (accepted for the streams it has, unsupported otherwise) and honoured; its
streams ATTITUDE (30) and SCALED_IMU2 (116) at ``[sim] imu_rate_hz`` and VFR_HUD (74) at
10 Hz until a client asks for other rates. The values come from the simulated truck, in the
conventions of the wire, which the production driver converts:

- ATTITUDE: NED yaw ψ_ned = π/2 − ψ (radians, wrapped to ±π) with the attitude estimate's
  noise (``attitude_noise_deg``); yawspeed in NED, −ψ̇, with the gyro's bias and noise; roll
  and pitch small noise around level;
- SCALED_IMU2, body FRD: x acceleration the truck's, y the centripetal −v·ψ̇, z −1 g (mG);
  z gyro −ψ̇ with bias and noise (mrad/s); the magnetometer's field (mgauss) at the magnetic
  heading;
- VFR_HUD: the compass heading (degrees, 0 north, clockwise, integer as on the wire) =
  true heading − ``magnetic_declination_deg`` + a fixed compass bias (seeded, σ
  ``compass_bias_deg``) + noise (``compass_noise_deg``); ground speed; throttle.

Faults: ``heartbeat = False`` stops the heartbeat only; ``silent = True`` stops everything.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

G_MPS2 = 9.80665
STREAM_IDS = (30, 116, 74)
"""ATTITUDE, SCALED_IMU2, VFR_HUD."""
MAG_HORIZONTAL_MGAUSS = 210.0
MAG_DOWN_MGAUSS = 430.0


@dataclass(frozen=True)
class BodyTruth:
    """What the board senses: ENU yaw and its rate, forward speed and acceleration."""

    yaw_rad: float
    yaw_rate_radps: float
    speed_mps: float
    accel_mps2: float
    throttle: float = 0.0


@dataclass(frozen=True)
class ImuNoise:
    attitude_deg: float = 0.3
    gyro_dps: float = 0.2
    gyro_bias_dps: float = 0.3
    compass_deg: float = 2.0
    compass_bias_deg: float = 2.0
    declination_deg: float = 0.0


def _wrap_pi(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


@dataclass
class SimImuBoard:
    """Streams to ``target`` (the daemon's ``udpin`` address) until cancelled."""

    target: tuple[str, int]
    truth: Callable[[], BodyTruth]
    rng: np.random.Generator
    noise: ImuNoise = ImuNoise()
    rate_hz: float = 50.0
    heartbeat: bool = True
    silent: bool = False
    intervals_s: dict[int, float] = field(default_factory=dict)
    sent: int = 0
    _transport: Any = None

    def __post_init__(self) -> None:
        self.intervals_s = {30: 1.0 / self.rate_hz, 116: 1.0 / self.rate_hz, 74: 0.1}
        self.gyro_bias_radps = math.radians(float(self.rng.normal(0.0, self.noise.gyro_bias_dps)))
        self.compass_bias_deg = float(self.rng.normal(0.0, self.noise.compass_bias_deg))

    def _command(self, mav: Any, msg: Any, addr: Any) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        result = mavlink.MAV_RESULT_UNSUPPORTED
        if msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and int(msg.param1) in STREAM_IDS:
            msg_id, interval_us = int(msg.param1), float(msg.param2)
            if interval_us < 0:
                self.intervals_s.pop(msg_id, None)  # −1: stop this stream
            elif interval_us == 0:  # 0: back to the default rate
                self.intervals_s[msg_id] = 0.1 if msg_id == 74 else 1.0 / self.rate_hz
            else:
                self.intervals_s[msg_id] = max(interval_us * 1e-6, 0.002)
            result = mavlink.MAV_RESULT_ACCEPTED
        if self._transport is not None and not self.silent:
            self._transport.sendto(
                mavlink.MAVLink_command_ack_message(msg.command, result).pack(mav), addr
            )

    def _message(self, mav: Any, msg_id: int, boot_ms: int) -> Any:
        from pymavlink.dialects.v20 import common as mavlink

        t = self.truth()
        n = self.noise
        gyro = (
            -t.yaw_rate_radps
            + self.gyro_bias_radps
            + math.radians(self.rng.normal(0.0, n.gyro_dps))
        )
        if msg_id == 30:
            yaw_ned = _wrap_pi(
                math.pi / 2 - t.yaw_rad + math.radians(self.rng.normal(0.0, n.attitude_deg))
            )
            roll, pitch = (math.radians(v) for v in self.rng.normal(0.0, 0.2, 2))
            return mavlink.MAVLink_attitude_message(boot_ms, roll, pitch, yaw_ned, 0.0, 0.0, gyro)
        heading_true = (90.0 - math.degrees(t.yaw_rad)) % 360.0
        magnetic = heading_true - n.declination_deg + self.compass_bias_deg
        if msg_id == 116:
            psi = math.radians(magnetic)
            return mavlink.MAVLink_scaled_imu2_message(
                boot_ms,
                round(t.accel_mps2 / G_MPS2 * 1000),
                round(-t.speed_mps * t.yaw_rate_radps / G_MPS2 * 1000),
                -1000,
                0,
                0,
                round(gyro * 1000),
                round(MAG_HORIZONTAL_MGAUSS * math.cos(psi)),
                round(-MAG_HORIZONTAL_MGAUSS * math.sin(psi)),
                round(MAG_DOWN_MGAUSS),
            )
        compass = round(magnetic + float(self.rng.normal(0.0, n.compass_deg))) % 360
        return mavlink.MAVLink_vfr_hud_message(
            0.0, t.speed_mps, compass, round(abs(t.throttle) * 100), 0.0, 0.0
        )

    async def run(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        loop = asyncio.get_running_loop()
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=154)
        mav.robust_parsing = True
        board = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                try:
                    msgs = mav.parse_buffer(data) or []
                except Exception:  # pymavlink raises its own errors on garbage: never fatal
                    return
                for msg in msgs:
                    if msg.get_type() == "COMMAND_LONG":
                        board._command(mav, msg, addr)

            def error_received(self, exc: Exception) -> None:
                pass  # ICMP port unreachable while nobody listens yet: UDP carries on

        self._transport, _ = await loop.create_datagram_endpoint(Proto, remote_addr=self.target)
        t0 = loop.time()
        next_hb = t0
        due: dict[int, float] = {}
        try:
            while True:
                now = loop.time()
                out = []
                if now >= next_hb:
                    next_hb += 1.0
                    if self.heartbeat:
                        out.append(
                            mavlink.MAVLink_heartbeat_message(
                                mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                                mavlink.MAV_AUTOPILOT_INVALID,
                                0,
                                0,
                                mavlink.MAV_STATE_ACTIVE,
                                3,
                            )
                        )
                boot_ms = int((now - t0) * 1000)
                for msg_id, interval in list(self.intervals_s.items()):
                    when = due.get(msg_id, now)
                    if now >= when:
                        due[msg_id] = max(when + interval, now - interval)
                        out.append(self._message(mav, msg_id, boot_ms))
                if not self.silent:
                    for msg in out:
                        self._transport.sendto(msg.pack(mav))
                        self.sent += 1
                wake = min([next_hb, *(due.get(i, now) for i in self.intervals_s)])
                await asyncio.sleep(max(0.001, wake - loop.time()))  # the next stream's time
        finally:
            self._transport.close()
