"""The wire (and spool) format of one capture: a framed payload, versioned.

One self-contained byte string carries the image and its :class:`CaptureMeta`::

    offset  size  field
    0       4     magic b"FBCF" (facadebot capture frame)
    4       1     format version (FORMAT_VERSION = 1)
    5       3     zero
    8       8     seq, unsigned big-endian (the same as the metadata's, readable before it)
    16      4     meta_len: bytes of metadata JSON (UTF-8), ≤ 64 KiB
    20      4     image_len: bytes of the image (JPEG or PNG), ≤ 256 MiB
    24      4     CRC-32 (zlib) of metadata JSON + image
    28      …     metadata JSON, then the image; nothing after it

Why one framed payload rather than image payload + metadata attachment: the same bytes are
the spool's file (one file per capture, so image and metadata become durable together with a
single rename, and the publisher sends the file as read, without re-encoding), they pass
through any zenoh API (put, reply) or none (a file copied by hand), and the CRC covers the
whole path from the robot's disk to the worker's, which TCP's checksum does not. The seq in
the header lets a receiver name the frame it rejects even when its metadata is unreadable.

The format version changes when the header does; the metadata has its own ``schema``
version (:mod:`facadebot.capture.message`). :func:`decode_capture` accepts only what
:func:`encode_capture` writes and raises :class:`CaptureFormatError` (with a short ``reason``
to count by) for anything else; it never raises anything else, whatever the bytes.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass

from .message import CaptureMeta, CaptureMetaError, MessageError

MAGIC = b"FBCF"
FORMAT_VERSION = 1
HEADER = struct.Struct(">4sB3xQIII")
MAX_META_BYTES = 64 * 1024
MAX_IMAGE_BYTES = 256 * 1024 * 1024
JPEG_MAGIC = b"\xff\xd8\xff"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class CaptureFormatError(MessageError):
    """Bytes that are not a capture frame of a known version; ``reason`` is a short tag
    (``short``, ``magic``, ``version``, ``length``, ``crc``, ``meta``, ``seq``, ``image``)."""

    def __init__(self, reason: str, message: str, seq: int | None = None) -> None:
        self.reason = reason
        self.seq = seq
        super().__init__(message)


@dataclass(frozen=True)
class Capture:
    """A decoded capture frame."""

    meta: CaptureMeta
    image: bytes
    crc: int


def image_encoding(image: bytes) -> str | None:
    """``jpeg`` or ``png`` from the image's leading bytes, else None."""
    if image.startswith(JPEG_MAGIC):
        return "jpeg"
    if image.startswith(PNG_MAGIC):
        return "png"
    return None


def encode_capture(meta: CaptureMeta, image: bytes) -> bytes:
    """The frame of ``image`` with ``meta``; ValueError when they disagree or are too big."""
    if image_encoding(image) != meta.encoding:
        raise ValueError(f"capture {meta.seq}: the image is not {meta.encoding}")
    if meta.seq >= 2**63:
        raise ValueError(f"capture {meta.seq}: seq does not fit the frame header")
    meta_json = meta.to_json()
    if len(meta_json) > MAX_META_BYTES or len(image) > MAX_IMAGE_BYTES:
        raise ValueError(f"capture {meta.seq}: metadata or image too large for a frame")
    crc = zlib.crc32(image, zlib.crc32(meta_json))
    header = HEADER.pack(MAGIC, FORMAT_VERSION, meta.seq, len(meta_json), len(image), crc)
    return header + meta_json + image


def peek_seq(data: bytes) -> int | None:
    """The header's seq, if ``data`` starts with a version-1 header, without checking more."""
    if len(data) < HEADER.size or data[:4] != MAGIC or data[4] != FORMAT_VERSION:
        return None
    seq: int = HEADER.unpack_from(data)[2]
    return seq


def decode_capture(data: bytes | memoryview) -> Capture:
    """The capture in ``data``, checked; :class:`CaptureFormatError` otherwise."""
    view = memoryview(data)
    if len(view) < HEADER.size:
        raise CaptureFormatError("short", f"{len(view)} bytes: shorter than a frame header")
    magic, version, seq, meta_len, image_len, crc = HEADER.unpack_from(view)
    if magic != MAGIC:
        raise CaptureFormatError("magic", f"not a capture frame (starts {bytes(view[:4])!r})")
    if version != FORMAT_VERSION:
        raise CaptureFormatError(
            "version", f"capture frame format {version}, this build reads {FORMAT_VERSION}"
        )
    if seq >= 2**63:
        raise CaptureFormatError("seq", f"capture seq {seq} out of range (≥ 2⁶³)")
    if meta_len > MAX_META_BYTES or image_len > MAX_IMAGE_BYTES:
        raise CaptureFormatError("length", f"capture {seq}: sections too large", seq)
    if HEADER.size + meta_len + image_len != len(view):
        raise CaptureFormatError(
            "length",
            f"capture {seq}: header says {HEADER.size + meta_len + image_len} bytes, "
            f"got {len(view)}",
            seq,
        )
    body = view[HEADER.size :]
    if zlib.crc32(body) != crc:
        raise CaptureFormatError("crc", f"capture {seq}: CRC mismatch (corrupted)", seq)
    try:
        meta = CaptureMeta.from_json(bytes(body[:meta_len]))
    except CaptureMetaError as err:
        raise CaptureFormatError("meta", f"capture {seq}: {err}", seq) from None
    if meta.seq != seq:
        raise CaptureFormatError("seq", f"capture {seq}: the metadata says seq {meta.seq}", seq)
    image = bytes(body[meta_len:])
    if image_encoding(image) != meta.encoding:
        raise CaptureFormatError("image", f"capture {seq}: the image is not {meta.encoding}", seq)
    return Capture(meta, image, crc)
