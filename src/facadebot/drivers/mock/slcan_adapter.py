"""A USB–CAN adapter speaking the LAWICEL / SLCAN serial protocol, on the far end of a pty.

It bridges the pty to a python-can bus (the mock DroneCAN nodes live there), so the
production driver's ``slcan`` interface runs against it byte for byte: ``Sn`` sets the
bitrate, ``O`` opens and ``C`` closes the channel (each answered with CR, an unknown command
with BEL); ``tiiildd…`` / ``Tiiiiiiiildd…`` frames go onto the bus (answered ``z`` / ``Z``)
once the channel is open; frames from the bus come back in the same form, terminated by CR.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from typing import Any

from .pty_device import PtyDevice

CR, BEL = b"\r", b"\x07"
BITRATES = {
    b"S0": 10_000,
    b"S1": 20_000,
    b"S2": 50_000,
    b"S3": 100_000,
    b"S4": 125_000,
    b"S5": 250_000,
    b"S6": 500_000,
    b"S7": 750_000,
    b"S8": 1_000_000,
}


@dataclass
class MockSlcanAdapter:
    device: PtyDevice
    bus: Any
    bitrate: int | None = None
    is_open: bool = False
    commands: list[bytes] = field(default_factory=list)
    """Every command line received (without the CR)."""
    _buffer: bytearray = field(default_factory=bytearray)

    def _answer(self, line: bytes) -> bytes:
        import can

        self.commands.append(line)
        head = line[:1]
        if line in BITRATES:
            self.bitrate = BITRATES[line]
            return CR
        if line == b"O":
            self.is_open = True
            return CR
        if line == b"C":
            self.is_open = False
            return CR
        if head in (b"t", b"T") and self.is_open:
            ext = head == b"T"
            n_id = 8 if ext else 3
            try:
                can_id = int(line[1 : 1 + n_id], 16)
                dlc = int(line[1 + n_id : 2 + n_id])
                data = bytes.fromhex(line[2 + n_id : 2 + n_id + 2 * dlc].decode())
            except ValueError:
                return BEL
            if len(data) != dlc:
                return BEL
            self.bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=ext))
            return b"Z\r" if ext else b"z\r"
        return BEL

    def _frame(self, msg: Any) -> bytes:
        if msg.is_extended_id:
            head = f"T{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"t{msg.arbitration_id:03X}{msg.dlc:d}"
        return (head + bytes(msg.data).hex().upper()).encode() + CR

    async def run(self) -> None:
        """Serve until cancelled."""
        import can

        loop = asyncio.get_running_loop()
        reader = can.AsyncBufferedReader()
        notifier = can.Notifier(self.bus, [reader], loop=loop)
        ready = asyncio.Event()
        master = self.device.master
        assert master is not None
        loop.add_reader(master, ready.set)

        async def from_bus() -> None:
            while True:
                msg = await reader.get_message()
                if self.is_open:
                    self.device.write(self._frame(msg))

        forward = asyncio.create_task(from_bus())
        try:
            while True:
                await ready.wait()
                ready.clear()
                self._buffer += self.device.read()
                while (end := self._buffer.find(CR)) >= 0:
                    line = bytes(self._buffer[:end])
                    del self._buffer[: end + 1]
                    self.device.write(self._answer(line))
        finally:
            forward.cancel()
            loop.remove_reader(master)
            notifier.stop()
