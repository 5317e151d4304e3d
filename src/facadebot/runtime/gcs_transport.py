"""The ground-station link's transport: a pymavlink connection read on the event loop.

``mavutil.mavlink_connection(url)`` opens the port (in a worker thread: opening a serial port
can block); after that every byte is read and written on the event loop, with no thread:
the socket's or tty's file descriptor is registered with ``loop.add_reader`` and read
without blocking when it is readable. Why not a reader thread: pymavlink's ``MAVLink``
object (sequence numbers, signing timestamps, parser state) is not thread-safe, and the
link writes (telemetry, replies) as often as it reads; with both on the loop thread there is
nothing to lock, and a reader wakes the loop only when data arrived (no polling timer).

**MAVLink 2 whatever the import order.** ``mavutil`` picks MAVLink 1 or 2 once, from the
``MAVLINK20`` environment variable, when it is first imported anywhere in the process, and a
MAVLink 1 framer silently ignores signatures. The link does not use that global choice: it
frames and parses with ``pymavlink.dialects.v20.all`` itself (its own ``MAVLink`` object,
writing through this transport), and checks when it opens that what it sends starts with
MAVLink 2's 0xFD — so no import order can give it MAVLink 1. Nor does it call
``mavfile.recv_msg``, whose auto-detection would replace the framer (and its signing state)
on the first v2 byte.

**Who hears us.** ``udpout:`` sends to the named address. ``udpin:`` (and ``udp:``) sends to
the peers that sent a message that was accepted — correctly signed when signing is on — at
most :data:`MAX_PEERS`, the most recently heard first; pymavlink would send to every address
that ever sent a byte. Each UDP datagram is parsed on its own: MAVLink UDP endpoints send
whole frames per datagram, and an incomplete frame left at a datagram's end is dropped
(counted as bad data) so that a stray frame header claiming 255 bytes cannot hold back the
next datagram's commands. A serial link is one byte stream, parsed continuously.

Input is handed to the link through a bounded queue (:data:`QUEUE_SIZE`); when it is full
the oldest message is dropped and counted.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import socket
import time
from typing import Any

from pymavlink.dialects.v20 import all as mavlink

from facadebot.errors import GiveUpError, InputError, RetryLaterError

log = logging.getLogger(__name__)

MAX_PEERS = 4
QUEUE_SIZE = 256
READS_PER_WAKEUP = 64
UNSIGNED_ALLOWED = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})
"""Accepted unsigned with signing on, as ArduPilot and MAVProxy do: a SiK telemetry radio
injects them unsigned. The link acts on neither. A *wrongly* signed one is still refused."""


class LinkDownError(RetryLaterError):
    """The port failed (unplugged radio, socket error); the link reopens it."""


def _kind(url: str) -> str:
    prefix = url.split(":", 1)[0]
    if prefix in ("udpin", "udp"):
        return "udpin"
    if prefix == "udpout":
        return "udpout"
    if url.startswith("/dev/") or prefix.upper().startswith("COM"):
        return "serial"
    raise InputError(
        f"gcs.url: {url!r} is not supported: use udpout:HOST:PORT, udpin:HOST:PORT or a "
        "serial device such as /dev/ttyUSB0"
    )


class Transport:
    """One open ground-station port (see the module docstring)."""

    def __init__(
        self,
        url: str,
        *,
        baud: int,
        system_id: int,
        component_id: int,
        signing_key: bytes | None,
        counts: collections.Counter[str],
    ) -> None:
        self.url = url
        self.kind = _kind(url)
        self.baud = baud
        self.system_id, self.component_id = system_id, component_id
        self.signing_key = signing_key
        self.queue: asyncio.Queue[tuple[Any, Any]] = asyncio.Queue(maxsize=QUEUE_SIZE)
        self.broken = asyncio.Event()
        self.error: str = ""
        self.conn: Any = None
        self.mav: Any = None
        self.signing: Any = None
        self.peers: collections.OrderedDict[Any, None] = collections.OrderedDict()
        self._reader: Any = None
        self._destination: tuple[str, int] | None = None
        self._fd: int | None = None
        self._badsig_seen = 0
        self.counts = counts
        """The link's counters (they outlive a reopened port): messages_in/out,
        bytes_in/out, bad_data, bad_signature, unsigned_ignored, unknown_ignored,
        dropped_in."""

    # ----------------------------------------------------------------------- open / close

    async def open(self) -> None:
        """Open the port and start reading; :class:`LinkDownError` when it cannot be opened."""
        from pymavlink import mavutil  # only to open the port (see the module docstring)

        def connect() -> Any:
            return mavutil.mavlink_connection(
                self.url,
                baud=self.baud,
                source_system=self.system_id,
                source_component=self.component_id,
                input=self.kind != "udpout",
                autoreconnect=False,
            )

        try:
            self.conn = await asyncio.to_thread(connect)
        except (OSError, ValueError) as err:
            raise LinkDownError(f"{self.url}: cannot open: {err}") from err
        except Exception as err:  # pyserial's SerialException is not an OSError
            raise LinkDownError(f"{self.url}: cannot open: {type(err).__name__}: {err}") from err
        self.signing = mavlink.MAVLinkSigning()
        if self.signing_key is not None:
            self.signing.secret_key = self.signing_key
            self.signing.sign_outgoing = True
            self.signing.allow_unsigned_callback = self._allow_unsigned
            self.signing.link_id = 0
            self.signing.timestamp = _signing_timestamp()
        self.mav = self._parser()
        self._reader = self._parser()
        probe = self.mav.heartbeat_encode(0, 0, 0, 0, 0, 3).pack(self._parser())
        if probe[0] != mavlink.PROTOCOL_MARKER_V2:
            self.close()
            raise GiveUpError(
                "the GCS link's pymavlink framer speaks MAVLink 1 (no signing); "
                "pymavlink.dialects.v20 is broken in this install"
            )
        if self.kind == "udpout":
            host, port = self.conn.destination_addr
            self._destination = (socket.gethostbyname(host), int(port))
        self._fd = self._port().fileno()
        self.broken.clear()
        self.error = ""
        asyncio.get_running_loop().add_reader(self._fd, self._readable)

    def _port(self) -> Any:
        return self.conn.port

    def _parser(self) -> Any:
        mav = mavlink.MAVLink(self, srcSystem=self.system_id, srcComponent=self.component_id)
        mav.robust_parsing = True
        mav.signing = self.signing  # one signing state: shared timestamps and stream checks
        return mav

    def close(self) -> None:
        """Stop reading and close the port (idempotent)."""
        if self._fd is not None:
            # no running loop (closed after the loop ended): nothing is registered any more
            with contextlib.suppress(RuntimeError):
                asyncio.get_running_loop().remove_reader(self._fd)
            self._fd = None
        if self.conn is not None:
            try:
                self.conn.close()
            except OSError as err:
                log.debug("closing %s: %s", self.url, err)
            self.conn = None
        self.peers.clear()

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The bound (host, port) of a UDP socket (tests connect to ``udpin:…:0``)."""
        if self.conn is None or self.kind == "serial":
            return None
        host, port = self._port().getsockname()[:2]
        return str(host), int(port)

    # ----------------------------------------------------------------------- writing

    def write(self, buf: bytes) -> None:
        """pymavlink's ``MAVLink.send`` writes here (this object is its ``file``)."""
        if self.conn is None:
            return
        port = self._port()
        sent = False
        try:
            if self.kind == "serial":
                port.write(bytes(buf))
                sent = True
            elif self.kind == "udpout":
                assert self._destination is not None
                port.sendto(buf, self._destination)
                sent = True
            else:
                for peer in self.peers:
                    port.sendto(buf, peer)
                    sent = True
        except (BlockingIOError, ConnectionRefusedError):
            # A full socket buffer drops this frame (UDP is lossy anyway); a refused port
            # is a ground station that went away: it comes back by sending again.
            return
        except Exception as err:  # pyserial's SerialException on an unplugged radio
            self._fail(f"write: {type(err).__name__}: {err}")
            return
        if sent:
            self.counts["messages_out"] += 1
            self.counts["bytes_out"] += len(buf)

    def send(self, msg: Any) -> None:
        """Frame (and sign) ``msg`` and send it; dropped when the port is not open."""
        if self.conn is not None and self.mav is not None:
            self.mav.send(msg)

    # ----------------------------------------------------------------------- reading

    def _readable(self) -> None:
        try:
            for _ in range(READS_PER_WAKEUP):
                if self.conn is None:
                    return
                if self.kind == "serial":
                    port = self._port()
                    data = port.read(max(1, port.in_waiting))
                    if not data:
                        return
                    self._parse(data, None)
                    continue
                try:
                    data, addr = self._port().recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    return
                except ConnectionRefusedError:
                    continue  # ICMP from an earlier udpout send: nobody listening (yet)
                self._parse(data, addr)
        except Exception as err:  # OSError, pyserial's SerialException
            self._fail(f"read: {type(err).__name__}: {err}")

    def _fail(self, reason: str) -> None:
        if not self.broken.is_set():
            self.error = f"{self.url}: {reason}"
            log.warning("GCS link down: %s", self.error)
            self.broken.set()
            if self._fd is not None:
                asyncio.get_running_loop().remove_reader(self._fd)
                self._fd = None

    def _parse(self, data: bytes, addr: Any) -> None:
        self.counts["bytes_in"] += len(data)
        try:
            msgs = self._reader.parse_buffer(data) or []
        except Exception as err:  # pymavlink can raise beyond MAVError on hostile bytes
            log.debug("GCS parser error from %s: %s", addr, err)
            self.counts["bad_data"] += 1
            msgs = []
            self._reader = self._parser()
        if addr is not None and self._reader.buf_len():
            # UDP: an incomplete frame at the datagram's end is junk (see the docstring)
            self.counts["bad_data"] += 1
            self._reader = self._parser()
        for msg in msgs:
            kind = msg.get_type()
            if kind == "BAD_DATA":
                # signature refusals were already counted by _allow_unsigned
                if "signature" not in str(getattr(msg, "reason", "")):
                    self.counts["bad_data"] += 1
                continue
            if msg.get_msgId() < 0 or kind.startswith("UNKNOWN"):
                # pymavlink returns unknown ids before checking the signature: never act.
                self.counts["unknown_ignored"] += 1
                continue
            signed_ok = bool(getattr(msg, "_signed", False))
            if self.signing_key is not None and not signed_ok:
                # accepted unsigned (RADIO_STATUS): not a ground station, never trusted
                self.counts["unsigned_ignored"] += 1
                continue
            self.counts["messages_in"] += 1
            if self.kind == "udpin" and addr is not None:
                self.peers[addr] = None
                self.peers.move_to_end(addr, last=False)
                while len(self.peers) > MAX_PEERS:
                    self.peers.popitem()
            if self.queue.full():
                self.queue.get_nowait()
                self.counts["dropped_in"] += 1
            self.queue.put_nowait((msg, addr))

    def _allow_unsigned(self, mav: Any, msg_id: int) -> bool:
        """pymavlink's allow-unsigned callback: called for unsigned frames and, after a
        failed check, for wrongly signed ones (its badsig_count has just grown)."""
        wrongly_signed = self.signing.badsig_count != self._badsig_seen
        self._badsig_seen = self.signing.badsig_count
        if msg_id in UNSIGNED_ALLOWED and not wrongly_signed:
            return True
        self.counts["bad_signature" if wrongly_signed else "unsigned_ignored"] += 1
        return False


def _signing_timestamp() -> int:
    """MAVLink signing time: 10 µs units since 2015-01-01 UTC (the wall clock, as the
    signing spec requires; a ground station refuses a stream more than a minute behind)."""
    epoch_2015 = 1420070400
    return int(max(time.time() - epoch_2015, 0) * 100_000)
