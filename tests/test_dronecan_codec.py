"""The DroneCAN codec, byte for byte against frames captured on real hardware."""

from __future__ import annotations

import contextlib
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facadebot.drivers.dronecan_codec import (
    DroneCanError,
    FrameDecoder,
    actuator_array_command,
    esc_raw_command,
    esc_status,
    node_status,
)
from facadebot.errors import InputError
from facadebot.messages import EscStatus, NodeStatus

from .conftest import require_data


def captured() -> list[dict]:
    doc = json.loads(require_data("logs", "can", "dronecan_vesc_frame_vectors.json").read_text())
    return [f for f in doc["frames"] if "NodeStatus" in f["decoded"]]


def test_real_node_status_frames_decode() -> None:
    frames = captured()
    assert len(frames) == 4
    decoder = FrameDecoder()
    got = [decoder.push(int(f["id"], 16), bytes.fromhex(f["data"])) for f in frames]
    assert all(isinstance(m, NodeStatus) for m in got)
    assert [(m.node_id, m.uptime_s) for m in got] == [(92, 26), (92, 27), (92, 27), (22, 28)]
    assert got[0].health == 0
    assert got[0].mode == 0
    assert got[0].vendor_status == 2


def test_node_status_encodes_to_the_captured_frame() -> None:
    frame = next(f for f in captured() if f["id"] == "0x18015516")
    assert node_status(28, node_id=22, transfer_id=0) == [
        (0x18015516, bytes.fromhex(frame["data"]))
    ]


def test_commands_round_trip_through_dronecan() -> None:
    from dronecan.transport import Frame, Transfer

    frames = esc_raw_command([1000, -200, 0], node_id=100, transfer_id=37)
    transfer = Transfer()
    transfer.from_frames([Frame(cid, data) for cid, data in frames])
    assert list(transfer.payload.cmd) == [1000, -200, 0]
    assert transfer.source_node_id == 100
    assert transfer.transfer_id == 37 % 32
    servo = actuator_array_command(3, -0.5, node_id=100, transfer_id=1)
    transfer = Transfer()
    transfer.from_frames([Frame(cid, data) for cid, data in servo])
    cmd = transfer.payload.commands[0]
    assert cmd.actuator_id == 3
    assert cmd.command_value == pytest.approx(-0.5)
    again = esc_raw_command([1000, -200, 0], node_id=100, transfer_id=37)  # from the cache
    assert again == frames
    assert again is not frames
    again.clear()  # the caller's list: the cached transfer is untouched
    assert esc_raw_command([1000, -200, 0], node_id=100, transfer_id=37) == frames
    assert esc_raw_command([1000, -200, 0], node_id=100, transfer_id=38) != frames  # tail byte
    with pytest.raises(InputError, match="±8191"):
        esc_raw_command([9000], node_id=100, transfer_id=0)
    with pytest.raises(InputError, match="−1 … 1"):
        actuator_array_command(0, 1.5, node_id=100, transfer_id=0)


def test_multi_frame_esc_status_reassembles() -> None:
    status = EscStatus(7, 20, 1, 1500, 12.5, 3.0, 300.0, 4, 20)
    frames = esc_status(status, transfer_id=3)
    assert len(frames) > 1
    decoder = FrameDecoder()
    results = [decoder.push(cid, data, 7) for cid, data in frames]
    assert results[:-1] == [None] * (len(frames) - 1)
    assert results[-1] == status


def test_broken_transfers_raise_only_the_codec_error() -> None:
    decoder = FrameDecoder()
    frames = esc_status(EscStatus(0, 20, 0, 1, 12.0, 1.0, 300.0, 0, 1), transfer_id=1)
    with pytest.raises(DroneCanError, match="start was not seen"):
        decoder.push(*frames[1])
    first = (
        frames[0][0],
        bytes([frames[0][1][0] ^ 0xFF]) + frames[0][1][1:],
    )  # a bit error in the CRC
    for cid, data in [first, *frames[1:-1]]:
        assert decoder.push(cid, data) is None
    with pytest.raises(DroneCanError, match="CRC mismatch"):
        decoder.push(*frames[-1])


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 2**29 - 1), st.binary(max_size=8))
def test_fuzz_decoder(can_id: int, data: bytes) -> None:
    decoder = FrameDecoder()
    with contextlib.suppress(DroneCanError):
        decoder.push(can_id, data)
