"""The Sony VISCA pan-tilt-zoom driver: commands with ACK/Completion bookkeeping and retries.

On every (re)connect it numbers the chain (AddressSet) and clears the command buffers
(IF_Clear). Each command waits for its completion within ``move_timeout_s``; a *buffer full*
reply resends it after a short backoff (up to ``retries`` times); *syntax error*, *not
executable* or *cancelled* raise :class:`PtzCommandError`. Angles are degrees at the API
(pan positive to the left, tilt positive up, as the camera counts), counts on the wire, via
the camera model's counts per degree from config.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Any

from facadebot.errors import RetryLaterError

from . import visca
from .base import Driver, LinkError
from .serial_link import SerialLink
from .visca import Outcome, Pending, ViscaProtocolError, ViscaSession


class PtzCommandError(RetryLaterError):
    """The camera refused or failed a command."""


class PtzDriver(Driver):
    name = "ptz"

    def __init__(
        self,
        port: str,
        baud: int = 9600,
        *,
        address: int = 1,
        pan_counts_per_deg: float = 14.4,
        tilt_counts_per_deg: float = 14.4,
        move_timeout_s: float = 30.0,
        retries: int = 6,
        link: Callable[[str, int], Any] = SerialLink,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.address = address
        self.pan_counts_per_deg = pan_counts_per_deg
        self.tilt_counts_per_deg = tilt_counts_per_deg
        self.move_timeout_s = move_timeout_s
        self.retries = retries
        self.link = link(port, baud)
        self.session = ViscaSession(camera=address)
        self._futures: dict[int, asyncio.Future[Outcome]] = {}
        self.resends = 0

    async def open(self) -> None:
        self.link.open()
        self.session = ViscaSession(camera=self.address)
        for fut in self._futures.values():
            if not fut.done():
                fut.set_exception(LinkError("the link was reopened"))
        self._futures.clear()
        self.link.write(visca.address_set())
        self.link.write(visca.if_clear())

    async def read_some(self) -> bytes:
        data: bytes = await self.link.read()
        return data

    def close(self) -> None:
        self.link.close()

    def decode(self, data: bytes) -> None:
        try:
            done = self.session.received(data)
        except ViscaProtocolError as err:
            self.rejected(1, str(err))
            return
        self.accepted()
        for pending, outcome in done:
            fut = self._futures.pop(id(pending), None)
            if fut is not None and not fut.done():
                fut.set_result(outcome)

    async def command(self, name: str, data: bytes) -> Pending:
        """Send ``data`` and wait for its completion (resending on buffer full)."""
        loop = asyncio.get_running_loop()
        for attempt in range(self.retries + 1):
            pending = self.session.sent(name, data)
            fut: asyncio.Future[Outcome] = loop.create_future()
            self._futures[id(pending)] = fut
            self.link.write(data)
            try:
                async with asyncio.timeout(self.move_timeout_s):
                    outcome = await fut
            except TimeoutError:
                self._futures.pop(id(pending), None)
                raise PtzCommandError(
                    f"{name}: no completion within {self.move_timeout_s:g} s"
                ) from None
            if outcome == Outcome.SUCCEEDED:
                return pending
            if outcome == Outcome.RESEND:
                self.resends += 1
                await asyncio.sleep(0.02 * 2**attempt)  # give a socket time to free up
                continue
            raise PtzCommandError(
                f"{name}: the camera answered {pending.error.value if pending.error else 'an error'}"
            )
        raise PtzCommandError(f"{name}: command buffer still full after {self.retries} resends")

    async def move_to(self, pan_deg: float, tilt_deg: float, speed: float = 1.0) -> None:
        vp, vt = max(1, round(0x18 * speed)), max(1, round(0x17 * speed))
        await self.command(
            "pan-tilt absolute",
            visca.pan_tilt_absolute(
                self.address,
                round(pan_deg * self.pan_counts_per_deg),
                round(tilt_deg * self.tilt_counts_per_deg),
                vp,
                vt,
            ),
        )

    async def home(self) -> None:
        await self.command("pan-tilt home", visca.pan_tilt_home(self.address))

    async def stop(self) -> None:
        await self.command("pan-tilt stop", visca.pan_tilt_stop(self.address))

    async def zoom_to(self, position: int) -> None:
        await self.command("zoom direct", visca.zoom_direct(self.address, position))

    async def position(self) -> tuple[float, float]:
        """(pan_deg, tilt_deg) from the pan-tilt position inquiry."""
        reply = await self.command(
            "pan-tilt inquiry", visca.pan_tilt_position_inquiry(self.address)
        )
        pan, tilt = visca.decode_pan_tilt_position(reply.reply)
        return pan / self.pan_counts_per_deg, tilt / self.tilt_counts_per_deg

    async def zoom_position(self) -> int:
        """The zoom position (lens counts, 0 = wide) from the zoom position inquiry."""
        reply = await self.command("zoom inquiry", visca.zoom_position_inquiry(self.address))
        return visca.decode_zoom_position(reply.reply)
