"""From zenoh's threads into asyncio: a callback only hands its item off.

zenoh runs each subscriber's (and queryable's) Python callback on a thread of its own; a
callback that blocks or calls zenoh stalls the link (research/system.md: 600 queued samples
stalled it for 6.7 s). So every callback of the capture stream does one thing:
``loop.call_soon_threadsafe`` into a bounded :class:`asyncio.Queue`, which drops the *newest*
item when full and counts it. Every user of a handoff can afford that: the capture stream is
at-least-once (an unstored capture, a lost ack, a dropped query are all repeated).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")
log = logging.getLogger(__name__)


class Handoff(Generic[T]):
    """A bounded queue fed from any thread by :meth:`offer`; full → the new item is dropped."""

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        maxsize: int,
        name: str,
        *,
        on_item: Callable[[], None] | None = None,
    ) -> None:
        self.queue: asyncio.Queue[T] = asyncio.Queue(maxsize)
        self.name = name
        self.dropped = 0
        self._loop = loop
        self._on_item = on_item
        """Called on the loop after each item is queued (e.g. one Event for several queues)."""

    def offer(self, item: T) -> None:
        """Hand ``item`` to the loop (called on a zenoh thread; never blocks)."""
        # RuntimeError: the loop has closed (shutting down); nothing would read the item.
        with contextlib.suppress(RuntimeError):
            self._loop.call_soon_threadsafe(self._put, item)

    def _put(self, item: T) -> None:
        try:
            self.queue.put_nowait(item)
            if self._on_item is not None:
                self._on_item()
        except asyncio.QueueFull:
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 1000 == 0:
                log.warning(
                    "%s queue full (%d): dropped %d item(s) so far; they will be repeated",
                    self.name,
                    self.queue.maxsize,
                    self.dropped,
                )

    def drain(self, first: T, limit: int) -> list[T]:
        """``first`` and whatever else is queued now, up to ``limit`` items."""
        return [first, *self.take(limit - 1)]

    def take(self, limit: int) -> list[T]:
        """Whatever is queued now, up to ``limit`` items (without waiting)."""
        items: list[T] = []
        while len(items) < limit:
            try:
                items.append(self.queue.get_nowait())
            except asyncio.QueueEmpty:
                break
        return items
