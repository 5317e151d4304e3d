"""systemd's notification protocol, from the daemon: READY, STATUS, WATCHDOG, STOPPING.

A datagram to ``$NOTIFY_SOCKET`` (a path, or an abstract name with a leading ``@``), UTF-8
(systemd 252 ignores a STATUS that is not UTF-8 clean). Without ``NOTIFY_SOCKET`` (not under
systemd) every call does nothing. The watchdog interval comes from ``WATCHDOG_USEC`` when
``WATCHDOG_PID`` is ours (or unset); the daemon pings at half of it, and only while its
supervisor is healthy — liveness is earned, never sent by a bare timer.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class SdNotify:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address = "\0" + address[1:] if address.startswith("@") else address
        self.sent: list[str] = []
        self.failures = 0
        usec = env.get("WATCHDOG_USEC")
        pid = env.get("WATCHDOG_PID")
        self.watchdog_s: float | None = None
        if usec and (pid is None or pid == str(os.getpid())):
            try:
                self.watchdog_s = int(usec) * 1e-6
            except ValueError:
                log.warning("WATCHDOG_USEC=%r is not a number; watchdog pings off", usec)
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) if self.address else None
        if self._sock is not None:
            # Never wait on systemd: a full receive queue drops the message (counted) rather
            # than stalling the robot's loop (a unix datagram queue holds ~10 by default).
            self._sock.setblocking(False)

    @property
    def enabled(self) -> bool:
        return self._sock is not None

    def send(self, *fields: str) -> None:
        if self._sock is None:
            return
        message = "\n".join(fields)
        try:
            self._sock.sendto(message.encode("utf-8"), self.address)
            self.sent.append(message)
            del self.sent[:-100]
        except OSError as err:
            self.failures += 1
            if self.failures == 1 or self.failures % 100 == 0:
                log.warning(
                    "sd_notify to %r failed (%d so far): %s", self.address, self.failures, err
                )

    def ready(self, status: str) -> None:
        self.send("READY=1", f"STATUS={status}")

    def status(self, status: str) -> None:
        self.send(f"STATUS={status}")

    def watchdog(self) -> None:
        self.send("WATCHDOG=1")

    def stopping(self, status: str) -> None:
        self.send("STOPPING=1", f"STATUS={status}")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
