"""sd_notify: READY=1, STATUS=, WATCHDOG=1, STOPPING=1 to systemd, on a plain datagram socket.

``$NOTIFY_SOCKET`` names a Unix datagram socket (a path, or ``@name`` in the abstract
namespace). Messages are ``KEY=value`` lines encoded as UTF-8 ourselves: the sdnotify package
encodes latin-1 and drops other characters, and systemd ignores a STATUS that is not UTF-8
(research/system.md). The watchdog interval is ``$WATCHDOG_USEC`` when ``$WATCHDOG_PID`` is
unset or ours; the worker pings at half of it, only from the code that checked its health.
Without ``$NOTIFY_SOCKET`` (not under systemd) every call does nothing. Sending never
blocks: when the receiver's queue is full the message is dropped and counted (a missed
WATCHDOG=1 is sent again on the next tick).
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Mapping

log = logging.getLogger(__name__)


class Notifier:
    """Sends sd_notify messages to ``address`` (None: nowhere)."""

    def __init__(self, address: str | None, *, watchdog_usec: int | None = None) -> None:
        self.address = address
        self.watchdog_usec = watchdog_usec
        self._sock: socket.socket | None = None
        self._warned = False
        self.dropped = 0
        """Messages not sent because the receiver's queue was full."""
        if address:
            # Non-blocking: a reader that stops reading (a full datagram queue, 10 messages by
            # default) must not stall the event loop that sends; the message is dropped.
            self._sock = socket.socket(
                socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC | socket.SOCK_NONBLOCK
            )

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> Notifier:
        """The notifier systemd's environment describes."""
        env = os.environ if environ is None else environ
        usec: int | None = None
        pid = env.get("WATCHDOG_PID")
        if env.get("WATCHDOG_USEC") and (not pid or pid == str(os.getpid())):
            try:
                usec = int(env["WATCHDOG_USEC"])
            except ValueError:
                log.warning("WATCHDOG_USEC=%r is not a number; no watchdog", env["WATCHDOG_USEC"])
        return cls(env.get("NOTIFY_SOCKET") or None, watchdog_usec=usec)

    @property
    def watchdog_period_s(self) -> float | None:
        """How often to send WATCHDOG=1 (half the interval), or None without a watchdog."""
        return None if not self.watchdog_usec else self.watchdog_usec / 2e6

    def notify(self, **fields: str | int) -> bool:
        """Send ``KEY=value`` lines (``notify(READY=1, STATUS="…")``); False if not sent."""
        if self._sock is None or self.address is None:
            return False
        text = "\n".join(f"{k}={str(v).replace(chr(10), ' ')}" for k, v in fields.items())
        target = "\0" + self.address[1:] if self.address.startswith("@") else self.address
        try:
            self._sock.sendto(text.encode("utf-8"), target)
        except BlockingIOError:
            self.dropped += 1
            return False
        except OSError as err:
            if not self._warned:
                log.warning("sd_notify to %s failed: %s", self.address, err)
                self._warned = True
            return False
        return True

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
