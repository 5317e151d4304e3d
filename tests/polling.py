"""Waiting for a condition that nothing signals, with a deadline.

Most waits in the tests are handshakes (an event the driver sets, a queue it fills). A few
conditions have no event to await — the kernel handing datagrams to the loop, a mock device's
state, a health reason that changes within the same health — and those are polled here, with
a deadline, never with a bare sleep.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable


async def until(
    condition: Callable[[], bool], *, timeout_s: float = 5.0, poll_s: float = 0.005
) -> None:
    """Return once ``condition()`` holds; TimeoutError after ``timeout_s``."""
    async with asyncio.timeout(timeout_s):
        while not condition():  # noqa: ASYNC110 - nothing to await: see the module docstring
            await asyncio.sleep(poll_s)
