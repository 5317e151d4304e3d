"""``facadebot zenoh-router``: a zenoh session in router mode that robots and workers meet at.

A router relays between the sessions connected to it, so robots and workers need to know one
address (the router's) instead of each other's, and a robot on LTE reaches workers on a
site network. Delivery resumes by itself after the router restarts (research/system.md).
"""

from __future__ import annotations

import asyncio
import logging

import zenoh

from facadebot.capture.session import close_session, open_session
from facadebot.config.schema import ZenohSection
from facadebot.errors import RetryLaterError

from .notify import Notifier

log = logging.getLogger(__name__)


async def run_router(section: ZenohSection, notifier: Notifier) -> None:
    """Open a router session from ``section`` (mode must be ``router``) and hold it open
    until cancelled."""
    if section.mode != "router":
        raise ValueError(f"a router needs zenoh mode 'router' (got {section.mode!r})")
    try:
        session = await asyncio.to_thread(open_session, section)
    except zenoh.ZError as err:
        raise RetryLaterError(f"cannot open the zenoh router: {err}") from err
    try:
        status = f"zenoh router listening on {', '.join(section.listen) or '(nothing)'}"
        log.info("%s", status)
        notifier.notify(READY=1, STATUS=status)
        while True:
            # Liveness is earned: the loop turning is all a router has to prove.
            if notifier.watchdog_period_s:
                notifier.notify(WATCHDOG=1)
            await asyncio.sleep(notifier.watchdog_period_s or 3600.0)
    finally:
        notifier.notify(STOPPING=1)
        close_session(session)
