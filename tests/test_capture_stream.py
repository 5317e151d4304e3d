"""The onboard side of the capture stream: wire format, key table, image encoding, the spool
(durable, atomic, never drops a frame, crash-safe pass bookkeeping) and replay metadata."""

from __future__ import annotations

import contextlib
import json
import os
import re
import struct
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from facadebot.capture.encoding import encode_image
from facadebot.capture.keys import KEYS, KeySpace, markdown_table
from facadebot.capture.message import CaptureMeta, PassComplete
from facadebot.capture.replay import capture_templates
from facadebot.capture.spool import SEQ_BLOCK, Spool, SpoolFullError
from facadebot.capture.wire import (
    HEADER,
    CaptureFormatError,
    decode_capture,
    encode_capture,
    peek_seq,
)
from facadebot.config.schema import CameraSection
from facadebot.errors import InputError, RetryLaterError
from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence
from facadebot.worker.prediction import predicted_to_reference

from .stream_helpers import ROOT, make_meta, meta_doc, small_image, small_jpeg

# --------------------------------------------------------------------------- wire format


def test_a_capture_frame_round_trips_and_its_header_is_as_documented() -> None:
    image, meta = small_jpeg(1), make_meta(7)
    frame = encode_capture(meta, image)
    magic, version, seq, meta_len, image_len, crc = HEADER.unpack_from(frame)
    assert (magic, version, seq, image_len) == (b"FBCF", 1, 7, len(image))
    assert frame[HEADER.size : HEADER.size + meta_len] == meta.to_json()
    assert crc == zlib.crc32(frame[HEADER.size :])
    assert len(frame) == HEADER.size + meta_len + image_len
    decoded = decode_capture(frame)
    assert decoded.meta == meta
    assert decoded.image == image
    assert decoded.crc == crc
    assert peek_seq(frame) == 7


def _mutate(frame: bytes, offset: int, value: bytes) -> bytes:
    return frame[:offset] + value + frame[offset + len(value) :]


@pytest.mark.parametrize(
    ("corrupt", "reason"),
    [
        (lambda f: f[:10], "short"),
        (lambda f: b"JUNK" + f[4:], "magic"),
        (lambda f: _mutate(f, 4, b"\x02"), "version"),
        (lambda f: f + b"x", "length"),
        (lambda f: f[:-1], "length"),
        (lambda f: f[:-1] + bytes([f[-1] ^ 1]), "crc"),
        (lambda f: _mutate(f, 8, struct.pack(">Q", 8)), "seq"),
        (lambda f: _mutate(f, 8, struct.pack(">Q", 2**63)), "seq"),
    ],
)
def test_each_corruption_is_refused_with_its_reason(corrupt, reason: str) -> None:  # type: ignore[no-untyped-def]
    frame = encode_capture(make_meta(7), small_jpeg(1))
    with pytest.raises(CaptureFormatError) as info:
        decode_capture(corrupt(frame))
    assert info.value.reason == reason


def test_metadata_that_fails_validation_or_an_image_of_another_encoding_is_refused() -> None:
    meta_json = json.dumps({**meta_doc(7), "seq": -1}).encode()
    image = small_jpeg(1)
    crc = zlib.crc32(image, zlib.crc32(meta_json))
    frame = HEADER.pack(b"FBCF", 1, 7, len(meta_json), len(image), crc) + meta_json + image
    with pytest.raises(CaptureFormatError, match="seq") as info:
        decode_capture(frame)
    assert info.value.reason == "meta"
    png = encode_image(small_image(1), "png")
    with pytest.raises(ValueError, match="not jpeg"):
        encode_capture(make_meta(7), png)


@given(st.binary(max_size=400))
def test_decoding_any_bytes_returns_a_capture_or_raises_a_capture_format_error(data: bytes) -> None:
    with contextlib.suppress(CaptureFormatError):
        decode_capture(data)


@given(st.integers(0, 400), st.binary(min_size=1, max_size=8))
def test_decoding_a_frame_with_any_bytes_overwritten_never_raises_anything_else(
    offset: int, patch: bytes
) -> None:
    frame = encode_capture(make_meta(3), small_jpeg(2))
    offset = offset % len(frame)
    with contextlib.suppress(CaptureFormatError):
        decode_capture(_mutate(frame, offset, patch)[: len(frame)])


# --------------------------------------------------------------------------- keys


def test_the_key_table_builds_parses_and_namespaces_every_key() -> None:
    keys = KeySpace("site/a")
    assert keys.key("capture", robot="truck-1") == "site/a/truck-1/capture"
    assert keys.key("capture") == "site/a/*/capture"
    assert keys.key("worker_alive") == "site/a/worker/*/alive"
    assert keys.key("wall_status", robot="r", wall=4) == "site/a/r/wall/4/status"
    assert keys.parse("capture", "site/a/truck-1/capture") == {"robot": "truck-1"}
    assert keys.parse("capture", "site/b/truck-1/capture") is None
    assert keys.parse("mosaic", "site/a/r/mosaic/12") == {"robot": "r", "wall": "12"}
    with pytest.raises(ValueError, match="key chunk"):
        keys.key("capture", robot="a/b")
    names = {k.name for k in KEYS}
    assert {"capture", "pass", "ack", "worker_status", "mosaic", "state"} <= names


def test_the_readme_key_table_is_the_registry() -> None:
    readme = (ROOT / "README.md").read_text()
    assert markdown_table() in readme


# --------------------------------------------------------------------------- encoding


def test_jpeg_and_png_encodings_decode_back_to_the_image() -> None:
    image = small_image(5)
    png = encode_image(image, "png")
    assert np.array_equal(cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR), image)
    smooth = cv2.GaussianBlur(small_image(5, 320, 240), (0, 0), 4)
    high = encode_image(smooth, "jpeg", jpeg_quality=95)
    low = encode_image(smooth, "jpeg", jpeg_quality=20)
    decoded = cv2.imdecode(np.frombuffer(high, np.uint8), cv2.IMREAD_COLOR)
    assert len(low) < len(high)
    assert np.abs(decoded.astype(int) - smooth).mean() < 3
    for bad in (np.zeros((4, 4), np.float32), np.zeros((0, 4, 3), np.uint8)):
        with pytest.raises(ValueError, match="uint8"):
            encode_image(bad, "jpeg")
    with pytest.raises(ValueError, match="jpeg_quality"):
        encode_image(image, "jpeg", jpeg_quality=0)


# --------------------------------------------------------------------------- spool


def open_spool(path: Path, **kw: int) -> Spool:
    limits = {"max_bytes": 10**9, "min_free_bytes": 0, "first_seq": 0, **kw}
    return Spool(path, robot_id="truck-1", **limits)


def spool_capture(spool: Spool, wall: int = 2, seed: int = 0) -> int:
    seq = spool.next_seq()
    spool.write(small_jpeg(seed), make_meta(seq, wall=wall))
    return seq


def test_sequence_numbers_are_never_reused_across_reopens_and_a_new_spool_starts_at_the_clock(
    tmp_path: Path,
) -> None:
    with open_spool(tmp_path / "s") as spool:
        first = [spool.next_seq() for _ in range(3)]
    assert first == [0, 1, 2]
    with open_spool(tmp_path / "s") as spool:
        again = spool.next_seq()
    # The block reserved durably before 0..2 were handed out is skipped, never repeated.
    assert again >= SEQ_BLOCK > max(first)
    now_ms = time.time_ns() // 1_000_000
    with Spool(tmp_path / "fresh", robot_id="truck-1", max_bytes=10**9, min_free_bytes=0) as fresh:
        assert abs(fresh.next_seq() - now_ms) < 60_000


def test_a_written_frame_is_one_durable_wire_file_and_leaves_only_when_acknowledged(
    tmp_path: Path,
) -> None:
    with open_spool(tmp_path) as spool:
        seqs = [spool_capture(spool, seed=s) for s in range(3)]
        pending = spool.pending()
        assert [e.seq for e in pending] == seqs
        assert decode_capture(spool.read(pending[0]) or b"").meta.seq == seqs[0]
        assert not list(tmp_path.glob("frames/*.tmp"))
        assert spool.ack([seqs[1], 999]) == 1
        assert [e.seq for e in spool.pending()] == [seqs[0], seqs[2]]
        assert spool.stats().frames == 2
    with open_spool(tmp_path) as spool:  # what was not acknowledged survives a restart
        assert [e.seq for e in spool.pending()] == [seqs[0], seqs[2]]


def test_writes_that_break_a_limit_raise_spool_full_and_drop_nothing(tmp_path: Path) -> None:
    frame_bytes = len(encode_capture(make_meta(0), small_jpeg(0)))
    with open_spool(tmp_path, max_bytes=int(frame_bytes * 2.5)) as spool:
        seqs = [spool_capture(spool, seed=0), spool_capture(spool, seed=0)]
        with pytest.raises(SpoolFullError, match="full") as info:
            spool_capture(spool, seed=0)
        assert isinstance(info.value, RetryLaterError)
        assert [e.seq for e in spool.pending()] == seqs  # nothing stored was dropped
        assert spool.stats().full is not None
        spool.ack([seqs[0]])
        assert spool.stats().full is None
        spool_capture(spool, seed=0)
    st = os.statvfs(tmp_path)
    free = st.f_bavail * st.f_frsize
    with open_spool(tmp_path / "disk", min_free_bytes=free * 2) as spool:
        with pytest.raises(SpoolFullError, match="min_free_bytes"):
            spool_capture(spool)
        assert spool.pending() == []


def test_a_capture_must_be_the_spools_robot_and_an_issued_seq(tmp_path: Path) -> None:
    with open_spool(tmp_path) as spool:
        with pytest.raises(ValueError, match="not issued"):
            spool.write(small_jpeg(0), make_meta(5))
        seq = spool.next_seq()
        with pytest.raises(ValueError, match="robot"):
            spool.write(small_jpeg(0), make_meta(seq, robot="other"))
        spool.write(small_jpeg(0), make_meta(seq))
        with pytest.raises(ValueError, match="not issued"):  # the same seq twice
            spool.write(small_jpeg(0), make_meta(seq))


def test_a_second_process_cannot_open_a_spool_in_use(tmp_path: Path) -> None:
    with open_spool(tmp_path), pytest.raises(InputError, match="in use"):
        open_spool(tmp_path)
    open_spool(tmp_path).close()  # released by close


def test_a_pass_lists_the_walls_frames_since_its_last_pass_and_is_resent_until_acknowledged(
    tmp_path: Path,
) -> None:
    with open_spool(tmp_path) as spool:
        wall2 = [spool_capture(spool, wall=2) for _ in range(3)]
        other = spool_capture(spool, wall=5)
        entry = spool.mark_pass_complete(2, t_utc_s=1.0)
        assert entry.kind == "pass"
        event = PassComplete.from_json(spool.read(entry) or b"")
        assert event.frames == tuple(wall2)
        assert event.wall_id == 2
        assert event.robot_id == "truck-1"
        later = spool_capture(spool, wall=2)
        assert [e.seq for e in spool.pending()] == [*wall2, other, entry.seq, later]
    with open_spool(tmp_path) as spool:
        assert entry.seq in {e.seq for e in spool.pending()}
        spool.ack([entry.seq])
        second = spool.mark_pass_complete(2)
        assert PassComplete.from_json(spool.read(second) or b"").frames == (later,)
        # The acknowledged pass is kept (as .acked) while its frames are still spooled …
        assert len(list(tmp_path.glob("passes/*.acked"))) == 1
        spool.ack(wall2)
        assert not list(tmp_path.glob("passes/*.acked"))  # … and goes with the last of them


def test_crash_states_of_the_pass_bookkeeping_are_repaired_on_open(tmp_path: Path) -> None:
    with open_spool(tmp_path) as spool:
        a, b = spool_capture(spool), spool_capture(spool)
    # A crash between a frame's rename and its ledger line: the line is missing.
    (tmp_path / "walls" / "2.seqs").write_text(f"{a}\n")
    with open_spool(tmp_path) as spool:
        entry = spool.mark_pass_complete(2)
        assert PassComplete.from_json(spool.read(entry) or b"").frames == (a, b)
    # A crash after a pass file was made durable but before its ledger was removed.
    (tmp_path / "walls" / "2.seqs").write_text(f"{a}\n{b}\n")
    with open_spool(tmp_path) as spool:
        c = spool_capture(spool)
        assert PassComplete.from_json(spool.read(spool.mark_pass_complete(2)) or b"").frames == (c,)
    # A torn last line and a leftover temporary file.
    (tmp_path / "walls" / "2.seqs").write_text("12")
    (tmp_path / "frames" / "00000000000000000099.cap.tmp").write_bytes(b"half")
    with open_spool(tmp_path) as spool:
        assert not list(tmp_path.glob("frames/*.tmp"))
        d = spool_capture(spool)  # appended after the repaired ledger, not onto the torn line
    with open_spool(tmp_path) as spool:
        assert PassComplete.from_json(spool.read(spool.mark_pass_complete(2)) or b"").frames == (d,)


def test_the_frames_in_the_spool_survive_a_writer_killed_mid_write(tmp_path: Path) -> None:
    """A write is a temporary file until its rename: the spool never shows a torn frame."""
    with open_spool(tmp_path) as spool:
        seq = spool_capture(spool)
    frame = (tmp_path / "frames" / f"{seq:020d}.cap").read_bytes()
    (tmp_path / "frames" / f"{seq + 1:020d}.cap.tmp").write_bytes(frame[: len(frame) // 2])
    with open_spool(tmp_path) as spool:
        assert [e.seq for e in spool.pending()] == [seq]
        assert decode_capture(spool.read(spool.pending()[0]) or b"").meta.seq == seq


# --------------------------------------------------------------------------- replay


def test_a_rendered_sequence_replays_with_metadata_that_predicts_its_true_homographies(
    tmp_path: Path,
) -> None:
    seq = render_sequence(SequenceSpec(width=120, height=80, n_frames=5, seed=2))
    write_sequence(seq, tmp_path)
    doc = json.loads((tmp_path / "frames" / "frames.json").read_text())
    images = [(tmp_path / "frames" / e["file"]).read_bytes() for e in doc["frames"]]
    templates = capture_templates(doc, images, robot_id="r", wall_id=4, camera=CameraSection())
    metas = [
        CaptureMeta.from_json(json.dumps({**t, "seq": i, "t_mono_ns": 0, "t_utc_s": 0.0}))
        for i, t in enumerate(templates)
    ]
    assert {m.wall.id for m in metas} == {4}
    assert {m.encoding for m in metas} == {"png"}
    predicted = predicted_to_reference(metas, seq.reference)
    for h, truth in zip(predicted, seq.to_reference, strict=True):
        assert h is not None
        assert np.allclose(h, truth, atol=1e-8)


def test_a_plain_folder_replays_with_unknown_geometry_and_a_worker_folder_with_its_own(
    tmp_path: Path,
) -> None:
    images = [small_jpeg(s) for s in range(2)]
    plain = capture_templates(None, images, robot_id="r", wall_id=1, camera=CameraSection())
    assert all(t["geometry"] == "unknown" for t in plain)
    meta = CaptureMeta.from_json(json.dumps({**plain[0], "seq": 1, "t_mono_ns": 0, "t_utc_s": 0.0}))
    assert meta.camera.width == 64
    assert b'"geometry":"unknown"' in meta.to_json()
    assert b"geometry" not in make_meta(1).to_json()  # the default is left out (v1 bytes)
    captured = {
        "frames": [
            {"file": "a.jpg", "capture": meta_doc(9)},
            {"file": "b.jpg", "capture": meta_doc(10)},
        ]
    }
    again = capture_templates(captured, images, robot_id="r2", wall_id=6, camera=CameraSection())
    assert [t["robot_id"] for t in again] == ["r2", "r2"]
    assert again[0]["wall"]["id"] == 6
    assert again[0]["pose"] == meta_doc(9)["pose"]
    with pytest.raises(ValueError, match="neither JPEG nor PNG"):
        capture_templates(None, [b"GIF89a"], robot_id="r", wall_id=1, camera=CameraSection())
    with pytest.raises(ValueError, match="lists 2 frames for 1"):
        capture_templates(captured, images[:1], robot_id="r", wall_id=1, camera=CameraSection())


def test_frame_names_in_the_spool_are_zero_padded_sequence_numbers(tmp_path: Path) -> None:
    with open_spool(tmp_path) as spool:
        spool_capture(spool)
    names = [p.name for p in (tmp_path / "frames").iterdir()]
    assert all(re.fullmatch(r"\d{20}\.cap", n) for n in names)
