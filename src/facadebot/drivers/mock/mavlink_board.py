"""A MAVLink sensor board on loopback UDP: heartbeat, attitude, IMU and heading from a pose.

It answers MAV_CMD_SET_MESSAGE_INTERVAL with COMMAND_ACK and then streams at the requested
intervals; the pose (yaw in NED degrees and the yaw rate) is whatever the test sets.
"""

from __future__ import annotations

import asyncio
import math
from dataclasses import dataclass, field
from typing import Any


@dataclass
class MockMavlinkBoard:
    target: tuple[str, int]
    yaw_ned_deg: float = 90.0
    yaw_rate_dps: float = 10.0
    heartbeat: bool = True
    intervals_us: dict[int, int] = field(default_factory=dict)
    commands: list[Any] = field(default_factory=list)
    _transport: Any = None

    async def run(self) -> None:
        from pymavlink.dialects.v20 import common as mavlink

        loop = asyncio.get_running_loop()
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        board = self

        class Proto(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                for msg in mav.parse_buffer(data) or []:
                    if (
                        msg.get_type() == "COMMAND_LONG"
                        and msg.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL
                    ):
                        board.commands.append(msg)
                        board.intervals_us[int(msg.param1)] = int(msg.param2)
                        board._transport.sendto(
                            mavlink.MAVLink_command_ack_message(msg.command, 0).pack(mav), addr
                        )

        self._transport, _ = await loop.create_datagram_endpoint(Proto, remote_addr=self.target)
        t0 = loop.time()
        next_hb = t0
        last: dict[int, float] = {}
        try:
            while True:
                now = loop.time()
                out = []
                if self.heartbeat and now >= next_hb:
                    next_hb += 1.0
                    out.append(mavlink.MAVLink_heartbeat_message(18, 0, 0, 0, 4, 3))
                boot_ms = int((now - t0) * 1000)
                yaw = math.radians(self.yaw_ned_deg)
                rate = math.radians(self.yaw_rate_dps)
                for msg_id, interval in self.intervals_us.items():
                    if now - last.get(msg_id, -1e9) >= interval * 1e-6:
                        last[msg_id] = now
                        if msg_id == 30:
                            out.append(
                                mavlink.MAVLink_attitude_message(
                                    boot_ms, 0.01, -0.02, yaw, 0.0, 0.0, rate
                                )
                            )
                        elif msg_id == 116:
                            out.append(
                                mavlink.MAVLink_scaled_imu2_message(
                                    boot_ms, 0, 0, -1000, 0, 0, round(rate * 1000), 0, 0, 0
                                )
                            )
                        elif msg_id == 74:
                            out.append(
                                mavlink.MAVLink_vfr_hud_message(
                                    0.0, 0.0, round(self.yaw_ned_deg) % 360, 0, 0.0, 0.0
                                )
                            )
                for msg in out:
                    self._transport.sendto(msg.pack(mav))
                await asyncio.sleep(0.005)  # the board's output period
        finally:
            self._transport.close()
