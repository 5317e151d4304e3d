"""The Sony VISCA pan-tilt-zoom driver: commands with ACK/Completion bookkeeping and retries.

On every (re)connect it numbers the chain (AddressSet) and clears the command buffers
(IF_Clear). Each command waits for its completion within ``move_timeout_s``; a *buffer full*
reply resends it after a short backoff (up to ``retries`` times); *syntax error*, *not
executable* or *cancelled* raise :class:`PtzCommandError`, and so does a lost link — at once,
for every command still waiting on it, not after the move timeout. Angles are degrees at the
API (pan positive to the left, tilt positive up, as the camera counts), counts on the wire,
via the camera model's counts per degree from config.

A camera only speaks when spoken to, so while the link is up and nothing came for
``keepalive_s`` (a third of ``timeout_s`` by default) the driver asks for the pan-tilt
position: an idle camera that answers stays ``ok``, one that stopped answering is ``lost``
after ``timeout_s``, and :attr:`PtzDriver.last_position_deg` stays current.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Self

from facadebot.errors import RetryLaterError

from . import visca
from .base import Driver, Health, LinkError
from .serial_link import SerialLink
from .visca import Outcome, Pending, ViscaProtocolError, ViscaSession

if TYPE_CHECKING:
    from facadebot.config.schema import PtzDevice


class PtzCommandError(RetryLaterError):
    """The camera refused or failed a command, or the link to it was lost."""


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
        keepalive_s: float | None = None,
        link: Callable[[str, int], Any] = SerialLink,
        **kw: Any,
    ) -> None:
        super().__init__(**kw)
        self.port = port
        self.address = address
        self.pan_counts_per_deg = pan_counts_per_deg
        self.tilt_counts_per_deg = tilt_counts_per_deg
        self.move_timeout_s = move_timeout_s
        self.retries = retries
        self.keepalive_s = self.timeout_s / 3.0 if keepalive_s is None else keepalive_s
        self.link = link(port, baud)
        self.session = ViscaSession(camera=address)
        self._futures: dict[int, asyncio.Future[Outcome]] = {}
        self.resends = 0
        self.keepalives = 0
        """Position inquiries sent because the camera had been quiet for keepalive_s."""
        self.last_position_deg: tuple[float, float] | None = None
        """(pan_deg, tilt_deg) of the last position inquiry answered (ours or the keepalive's)."""

    @classmethod
    def from_config(cls, section: PtzDevice, **kw: Any) -> Self:
        """The driver for ``[devices.ptz]``; ``kw`` adds or overrides constructor arguments."""
        settings: dict[str, Any] = {
            "address": section.address,
            "pan_counts_per_deg": section.pan_counts_per_deg,
            "tilt_counts_per_deg": section.tilt_counts_per_deg,
            "move_timeout_s": section.move_timeout_s,
            "timeout_s": section.timeout_s,
        }
        return cls(section.port, section.baud, **{**settings, **kw})

    # ----------------------------------------------------------------------- Driver

    async def run(self, started: asyncio.Event | None = None) -> None:
        """Serve the camera and keep the idle link checked (see the module docstring)."""
        async with asyncio.TaskGroup() as tg:
            tg.create_task(super().run(started))
            tg.create_task(self._keepalive())

    async def open(self) -> None:
        self.link.open()
        self.session = ViscaSession(camera=self.address)
        self._fail_pending("the link was reopened")
        self.link.write(visca.address_set())
        self.link.write(visca.if_clear())

    async def read_some(self) -> bytes:
        data: bytes = await self.link.read()
        return data

    def close(self) -> None:
        self.link.close()
        # Nothing that was sent on this link will be answered: fail it now, not at its timeout.
        lost = f" ({self.health_reason})" if self.health == Health.LOST else ""
        self._fail_pending(f"the link closed{lost}")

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

    def _give_up(self, pending: Pending) -> None:
        self._futures.pop(id(pending), None)
        self.session.forget(pending)

    def _fail_pending(self, why: str) -> None:
        futures, self._futures = self._futures, {}
        for fut in futures.values():
            if not fut.done():
                fut.set_exception(LinkError(f"{self.port}: {why}"))

    async def _keepalive(self) -> None:
        while True:
            await asyncio.sleep(self.keepalive_s)
            age = self.stats.age_s(self.clock())
            if not self.link_up or (age is not None and age < self.keepalive_s):
                continue
            self.keepalives += 1
            # A failure needs no action here: the health conditions say it (silence → lost).
            with contextlib.suppress(PtzCommandError):
                await self.position(timeout_s=self.timeout_s)

    # ----------------------------------------------------------------------- commands

    async def command(self, name: str, data: bytes, *, timeout_s: float | None = None) -> Pending:
        """Send ``data`` and wait for its completion (resending on buffer full) within
        ``timeout_s`` (``move_timeout_s`` by default); :class:`PtzCommandError` otherwise."""
        loop = asyncio.get_running_loop()
        limit_s = self.move_timeout_s if timeout_s is None else timeout_s
        for attempt in range(self.retries + 1):
            pending = self.session.sent(name, data)
            fut: asyncio.Future[Outcome] = loop.create_future()
            self._futures[id(pending)] = fut
            try:
                self.link.write(data)
                async with asyncio.timeout(limit_s):
                    outcome = await fut
            except TimeoutError:
                self._give_up(pending)
                raise PtzCommandError(f"{name}: no completion within {limit_s:g} s") from None
            except LinkError as err:
                self._give_up(pending)
                raise PtzCommandError(f"{name}: {err}") from err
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

    async def position(self, *, timeout_s: float | None = None) -> tuple[float, float]:
        """(pan_deg, tilt_deg) from the pan-tilt position inquiry."""
        reply = await self.command(
            "pan-tilt inquiry", visca.pan_tilt_position_inquiry(self.address), timeout_s=timeout_s
        )
        pan, tilt = visca.decode_pan_tilt_position(reply.reply)
        self.last_position_deg = (pan / self.pan_counts_per_deg, tilt / self.tilt_counts_per_deg)
        return self.last_position_deg

    async def zoom_position(self) -> int:
        """The zoom position (lens counts, 0 = wide) from the zoom position inquiry."""
        reply = await self.command("zoom inquiry", visca.zoom_position_inquiry(self.address))
        return visca.decode_zoom_position(reply.reply)
