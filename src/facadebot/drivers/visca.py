"""Sony VISCA codec: commands as bytes, replies framed and decoded, and socket bookkeeping.

Pure: no port, no clock. Messages are ``header … FF``. Host → camera headers are 0x80 | a
(a = camera address 1–7; 0x88 broadcasts); camera → host headers are (a + 8) << 4, e.g. 0x90
from camera 1. Replies:

| bytes | meaning |
| --- | --- |
| y0 4z FF | ACK: the command is running in socket z (1 or 2) |
| y0 5z [data] FF | Completion of socket z (an inquiry answers with y0 50 data FF, without ACK) |
| y0 6z 41 FF | command not executable |
| y0 6z 04 FF / y0 6z 05 FF | command cancelled / no such socket |
| y0 60 02 FF / y0 60 03 FF | syntax error / command buffer full (both socket 0) |
| X0 38 FF | network change (a camera joined or left the chain); informational |

:class:`ViscaSession` keeps the bookkeeping the camera implies: an ACK, a syntax or buffer-full
error, or a not-executable error goes to the oldest command still waiting for its ACK; a
completion goes to the command running in its socket; an inquiry's answer to the oldest
inquiry waiting. A buffer-full command is handed back for resending. Anything that breaks
the framing or the header rules raises :class:`ViscaProtocolError` (the only error the
decoder raises).
"""

from __future__ import annotations

import enum
from collections import deque
from dataclasses import dataclass, field

from facadebot.errors import InputError

TERMINATOR = 0xFF


class ViscaProtocolError(InputError):
    """Bytes that are not a valid VISCA reply from the expected camera."""


def nibbles(value: int, count: int = 4) -> bytes:
    """A signed 16-bit value as VISCA's one-nibble-per-byte encoding (most significant first)."""
    v = value & 0xFFFF
    return bytes((v >> (4 * (count - 1 - k))) & 0x0F for k in range(count))


def from_nibbles(data: bytes, signed: bool = True) -> int:
    v = 0
    for b in data:
        v = (v << 4) | (b & 0x0F)
    if signed and v >= 0x8000:
        v -= 0x10000
    return v


# --------------------------------------------------------------------------- commands


def address_set() -> bytes:
    """Broadcast: number the cameras on the chain from 1."""
    return bytes([0x88, 0x30, 0x01, TERMINATOR])


def if_clear() -> bytes:
    """Broadcast: clear every camera's command buffers."""
    return bytes([0x88, 0x01, 0x00, 0x01, TERMINATOR])


def _header(address: int) -> int:
    if not 1 <= address <= 7:
        raise InputError(f"VISCA camera address must be 1–7 (got {address})")
    return 0x80 | address


def pan_tilt_absolute(
    address: int, pan: int, tilt: int, pan_speed: int = 0x18, tilt_speed: int = 0x17
) -> bytes:
    """Move to absolute pan/tilt counts at the given speeds (pan 1–0x18, tilt 1–0x17)."""
    return bytes(
        [
            _header(address),
            0x01,
            0x06,
            0x02,
            _speed(pan_speed, 0x18),
            _speed(tilt_speed, 0x17),
            *nibbles(pan),
            *nibbles(tilt),
            TERMINATOR,
        ]
    )


def pan_tilt_relative(
    address: int, pan: int, tilt: int, pan_speed: int = 0x18, tilt_speed: int = 0x17
) -> bytes:
    return bytes(
        [
            _header(address),
            0x01,
            0x06,
            0x03,
            _speed(pan_speed, 0x18),
            _speed(tilt_speed, 0x17),
            *nibbles(pan),
            *nibbles(tilt),
            TERMINATOR,
        ]
    )


def pan_tilt_stop(address: int, pan_speed: int = 0x01, tilt_speed: int = 0x01) -> bytes:
    return bytes(
        [
            _header(address),
            0x01,
            0x06,
            0x01,
            _speed(pan_speed, 0x18),
            _speed(tilt_speed, 0x17),
            0x03,
            0x03,
            TERMINATOR,
        ]
    )


def pan_tilt_home(address: int) -> bytes:
    return bytes([_header(address), 0x01, 0x06, 0x04, TERMINATOR])


def zoom_direct(address: int, position: int) -> bytes:
    if not 0 <= position <= 0xFFFF:
        raise InputError(f"zoom position must be 0–0xFFFF (got {position})")
    return bytes([_header(address), 0x01, 0x04, 0x47, *nibbles(position), TERMINATOR])


def pan_tilt_position_inquiry(address: int) -> bytes:
    return bytes([_header(address), 0x09, 0x06, 0x12, TERMINATOR])


def zoom_position_inquiry(address: int) -> bytes:
    return bytes([_header(address), 0x09, 0x04, 0x47, TERMINATOR])


def _speed(value: int, top: int) -> int:
    if not 1 <= value <= top:
        raise InputError(f"VISCA speed must be 1–{top:#x} (got {value})")
    return value


def decode_pan_tilt_position(data: bytes) -> tuple[int, int]:
    """(pan, tilt) counts from a pan-tilt inquiry answer's 8 data bytes."""
    if len(data) != 8:
        raise ViscaProtocolError(f"pan-tilt position needs 8 data bytes (got {len(data)})")
    return from_nibbles(data[:4]), from_nibbles(data[4:])


def decode_zoom_position(data: bytes) -> int:
    if len(data) != 4:
        raise ViscaProtocolError(f"zoom position needs 4 data bytes (got {len(data)})")
    return from_nibbles(data, signed=False)


# --------------------------------------------------------------------------- replies


class ReplyKind(enum.StrEnum):
    ACK = "ack"
    COMPLETION = "completion"
    NOT_EXECUTABLE = "not executable"
    CANCELLED = "cancelled"
    NO_SOCKET = "no socket"
    SYNTAX_ERROR = "syntax error"
    BUFFER_FULL = "buffer full"
    NETWORK_CHANGE = "network change"
    ADDRESS_SET = "address set"
    BROADCAST = "broadcast"


@dataclass(frozen=True)
class Reply:
    kind: ReplyKind
    socket: int = 0
    data: bytes = b""
    sender: int = 0


ERRORS = {
    0x41: ReplyKind.NOT_EXECUTABLE,
    0x04: ReplyKind.CANCELLED,
    0x05: ReplyKind.NO_SOCKET,
    0x02: ReplyKind.SYNTAX_ERROR,
    0x03: ReplyKind.BUFFER_FULL,
}


def decode_reply(frame: bytes, camera: int) -> Reply:
    """One ``… FF`` frame from camera ``camera``; :class:`ViscaProtocolError` if it is not one."""
    if len(frame) < 3 or frame[-1] != TERMINATOR or TERMINATOR in frame[:-1]:
        raise ViscaProtocolError(f"not a VISCA frame: {frame.hex(' ')}")
    header, body = frame[0], frame[1:-1]
    if header & 0x80 == 0 or (header & 0x0F != 0 and header != 0x88):
        raise ViscaProtocolError(f"bad reply header {header:#04x} in {frame.hex(' ')}")
    if body == bytes([0x38]):
        return Reply(ReplyKind.NETWORK_CHANGE, sender=(header >> 4) - 8)
    if header == 0x88:  # a broadcast coming back round the chain: AddressSet (88 30 n FF), IF_Clear
        return Reply(
            ReplyKind.ADDRESS_SET if body[:1] == bytes([0x30]) else ReplyKind.BROADCAST,
            data=bytes(body),
        )
    sender = (header >> 4) - 8
    if sender != camera:
        raise ViscaProtocolError(
            f"reply from camera {sender}, expected camera {camera}: {frame.hex(' ')}"
        )
    code, socket = body[0] >> 4, body[0] & 0x0F
    if code == 0x4 and len(body) == 1:
        return Reply(ReplyKind.ACK, socket, sender=sender)
    if code == 0x5:
        return Reply(ReplyKind.COMPLETION, socket, bytes(body[1:]), sender)
    if code == 0x6 and len(body) == 2 and body[1] in ERRORS:
        return Reply(ERRORS[body[1]], socket, sender=sender)
    raise ViscaProtocolError(f"unknown VISCA reply {frame.hex(' ')}")


@dataclass
class ViscaFramer:
    """Cuts a reply stream at the FF terminators."""

    buffer: bytearray = field(default_factory=bytearray)

    def feed(self, data: bytes) -> list[bytes]:
        self.buffer += data
        frames: list[bytes] = []
        while True:
            end = self.buffer.find(bytes([TERMINATOR]))
            if end < 0:
                if len(self.buffer) > 64:
                    bad = bytes(self.buffer)
                    self.buffer.clear()
                    raise ViscaProtocolError(
                        f"no terminator in {len(bad)} bytes: {bad[:16].hex(' ')} …"
                    )
                return frames
            frames.append(bytes(self.buffer[: end + 1]))
            del self.buffer[: end + 1]


# --------------------------------------------------------------------------- bookkeeping


class Outcome(enum.StrEnum):
    SUCCEEDED = "succeeded"
    FAILED = "failed"
    RESEND = "resend"


@dataclass
class Pending:
    name: str
    data: bytes
    inquiry: bool
    socket: int | None = None
    reply: bytes = b""
    error: ReplyKind | None = None


@dataclass
class ViscaSession:
    """Which reply belongs to which command (see the module docstring)."""

    camera: int = 1
    awaiting_ack: deque[Pending] = field(default_factory=deque)
    running: dict[int, Pending] = field(default_factory=dict)
    framer: ViscaFramer = field(default_factory=ViscaFramer)
    network_changes: int = 0

    def sent(self, name: str, data: bytes) -> Pending:
        """Record that ``data`` went to the camera; an inquiry is recognised by its 09 byte."""
        pending = Pending(name, data, inquiry=len(data) > 1 and data[1] == 0x09)
        self.awaiting_ack.append(pending)
        return pending

    def forget(self, pending: Pending) -> None:
        """Stop waiting for the ACK or answer of ``pending`` (its caller gave up on it), so a
        camera that never answered it does not shift every later reply onto the wrong command.
        A command already running keeps its socket: the camera's completion for it will come."""
        for k, p in enumerate(self.awaiting_ack):
            if p is pending:
                del self.awaiting_ack[k]
                return

    def received(self, data: bytes) -> list[tuple[Pending, Outcome]]:
        """Feed reply bytes; returns the commands that finished (or must be resent), in order."""
        done: list[tuple[Pending, Outcome]] = []
        for frame in self.framer.feed(data):
            reply = decode_reply(frame, self.camera)
            done.extend(self._apply(reply))
        return done

    def _oldest(self, inquiry: bool | None = None) -> Pending | None:
        for p in self.awaiting_ack:
            if inquiry is None or p.inquiry == inquiry:
                return p
        return None

    def _apply(self, reply: Reply) -> list[tuple[Pending, Outcome]]:
        if reply.kind in (ReplyKind.NETWORK_CHANGE, ReplyKind.ADDRESS_SET, ReplyKind.BROADCAST):
            self.network_changes += reply.kind == ReplyKind.NETWORK_CHANGE
            return []
        if reply.kind == ReplyKind.ACK:
            p = self._oldest(inquiry=False)
            if p is None:
                raise ViscaProtocolError(
                    f"ACK for socket {reply.socket} but no command is waiting for one"
                )
            self.awaiting_ack.remove(p)
            p.socket = reply.socket
            self.running[reply.socket] = p
            return []
        if reply.kind == ReplyKind.COMPLETION:
            if reply.socket == 0:  # an inquiry's answer
                p = self._oldest(inquiry=True)
                if p is None:
                    raise ViscaProtocolError("inquiry answer but no inquiry is waiting")
                self.awaiting_ack.remove(p)
                p.reply = reply.data
                return [(p, Outcome.SUCCEEDED)]
            p = self.running.pop(reply.socket, None)
            if p is None:
                raise ViscaProtocolError(
                    f"completion for socket {reply.socket}, where nothing runs"
                )
            return [(p, Outcome.SUCCEEDED)]
        # errors: they take the place of the ACK of the oldest command waiting for one
        p = self._oldest()
        if p is None:
            p = self.running.pop(reply.socket, None)
            if p is None:
                raise ViscaProtocolError(
                    f"{reply.kind.value} for socket {reply.socket}, but nothing is waiting"
                )
        else:
            self.awaiting_ack.remove(p)
        p.error = reply.kind
        return [(p, Outcome.RESEND if reply.kind == ReplyKind.BUFFER_FULL else Outcome.FAILED)]
