"""A VISCA pan-tilt-zoom camera on the far end of a pty: two sockets, finite speed.

It answers as the protocol says: AddressSet and IF_Clear broadcasts, ACK then Completion for
pan-tilt moves (absolute, relative, home, stop) and zoom direct, *buffer full* when both
sockets are busy, *syntax error* for anything it does not know, and the pan-tilt and zoom
position inquiries at once. Moves take time: pan and tilt advance by ``counts_per_s × speed
byte / 0x18`` per second, so completions arrive when the head gets there. A camera that is
not ``powered`` answers nothing, and what is sent to it meanwhile is lost.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field

from ..visca import TERMINATOR, ViscaFramer, from_nibbles, nibbles
from .pty_device import PtyDevice


@dataclass
class Move:
    socket: int
    pan: int
    tilt: int
    pan_speed: float
    tilt_speed: float


@dataclass
class MockViscaCamera:
    device: PtyDevice
    address: int = 1
    counts_per_s: float = 2000.0
    pan: float = 0.0
    tilt: float = 0.0
    zoom: int = 0
    powered: bool = True
    moves: dict[int, Move] = field(default_factory=dict)
    received: list[bytes] = field(default_factory=list)
    framer: ViscaFramer = field(default_factory=ViscaFramer)

    def _reply(self, *body: int) -> None:
        self.device.write(bytes([(self.address + 8) << 4, *body, TERMINATOR]))

    def handle(self, frame: bytes) -> None:
        self.received.append(frame)
        if frame == bytes([0x88, 0x30, 0x01, TERMINATOR]):
            self.device.write(bytes([0x88, 0x30, self.address + 1, TERMINATOR]))
            return
        if frame == bytes([0x88, 0x01, 0x00, 0x01, TERMINATOR]):
            self.moves.clear()
            self.device.write(frame)
            return
        if frame[0] != 0x80 | self.address:
            return  # for another camera on the chain
        body = frame[1:-1]
        if body[:3] == bytes([0x09, 0x06, 0x12]):
            self._reply(0x50, *nibbles(round(self.pan)), *nibbles(round(self.tilt)))
            return
        if body[:3] == bytes([0x09, 0x04, 0x47]):
            self._reply(0x50, *nibbles(self.zoom))
            return
        target = self._target(body)
        if target is None:
            self._reply(0x60, 0x02)
            return
        free = [s for s in (1, 2) if s not in self.moves]
        if not free:
            self._reply(0x60, 0x03)
            return
        socket = free[0]
        self._reply(0x40 | socket)
        pan, tilt, vp, vt = target
        if (pan, tilt) == (round(self.pan), round(self.tilt)) or body[:3] == bytes(
            [0x01, 0x04, 0x47]
        ):
            self._reply(0x50 | socket)
            return
        self.moves[socket] = Move(socket, pan, tilt, vp, vt)

    def _target(self, body: bytes) -> tuple[int, int, float, float] | None:
        here = (round(self.pan), round(self.tilt))
        if body[:3] in (bytes([0x01, 0x06, 0x02]), bytes([0x01, 0x06, 0x03])) and len(body) == 13:
            vp, vt = body[3] / 0x18, body[4] / 0x17
            pan, tilt = from_nibbles(body[5:9]), from_nibbles(body[9:13])
            if body[2] == 0x03:
                pan, tilt = here[0] + pan, here[1] + tilt
            return pan, tilt, vp, vt
        if body == bytes([0x01, 0x06, 0x04]):
            return 0, 0, 1.0, 1.0
        if body[:3] == bytes([0x01, 0x06, 0x01]) and len(body) == 7:
            self.moves.clear()
            return here[0], here[1], 1.0, 1.0
        if body[:3] == bytes([0x01, 0x04, 0x47]) and len(body) == 7:
            self.zoom = from_nibbles(body[3:7], signed=False)
            return here[0], here[1], 1.0, 1.0
        return None

    def step(self, dt: float) -> None:
        """Advance every move by ``dt`` seconds and send the completions that are due."""
        for socket, m in list(self.moves.items()):
            self.pan = _toward(self.pan, m.pan, self.counts_per_s * m.pan_speed * dt)
            self.tilt = _toward(self.tilt, m.tilt, self.counts_per_s * m.tilt_speed * dt)
            if round(self.pan) == m.pan and round(self.tilt) == m.tilt:
                del self.moves[socket]
                self._reply(0x50 | socket)

    async def run(self, dt: float = 0.01) -> None:
        """Serve until cancelled: read commands, answer, move."""
        while True:
            data = self.device.read()
            if not self.powered:
                self.framer.buffer.clear()  # switched off: the bytes sent to it are gone
                await asyncio.sleep(dt)
                continue
            for frame in self.framer.feed(data):
                self.handle(frame)
            self.step(dt)
            await asyncio.sleep(dt)  # the simulated head's control period


def _toward(value: float, target: float, step: float) -> float:
    if abs(target - value) <= step:
        return float(target)
    return value + step if target > value else value - step
