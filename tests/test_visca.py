"""The VISCA codec, byte for byte, and its socket bookkeeping on a real-world conversation."""

from __future__ import annotations

import contextlib
import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from facadebot.drivers import visca
from facadebot.drivers.visca import (
    Outcome,
    ReplyKind,
    ViscaProtocolError,
    ViscaSession,
    decode_reply,
)

from .conftest import require_data


def hx(text: str) -> bytes:
    return bytes.fromhex(text)


def vectors() -> dict:
    return json.loads(
        require_data("logs", "visca", "companion_ptzoptics_visca_vectors.json").read_text()
    )


def test_commands_byte_for_byte() -> None:
    assert visca.pan_tilt_home(1) == hx(vectors()["named_messages"]["PanTiltHomeBytes"])
    assert visca.address_set() == hx("88 30 01 FF")
    assert visca.if_clear() == hx("88 01 00 01 FF")
    assert visca.pan_tilt_absolute(1, pan=-1, tilt=0x0123, pan_speed=0x10, tilt_speed=0x0A) == hx(
        "81 01 06 02 10 0A 0F 0F 0F 0F 00 01 02 03 FF"
    )
    assert visca.pan_tilt_relative(2, pan=0x0AB1, tilt=-2) == hx(
        "82 01 06 03 18 17 00 0A 0B 01 0F 0F 0F 0E FF"
    )
    assert visca.pan_tilt_stop(1) == hx("81 01 06 01 01 01 03 03 FF")
    assert visca.zoom_direct(1, 0x4000) == hx("81 01 04 47 04 00 00 00 FF")
    assert visca.pan_tilt_position_inquiry(1) == hx("81 09 06 12 FF")
    assert visca.zoom_position_inquiry(1) == hx("81 09 04 47 FF")
    with pytest.raises(visca.InputError, match="address must be 1–7"):
        visca.pan_tilt_home(8)


def test_inquiry_answers_decode() -> None:
    reply = decode_reply(hx("90 50 0F 0F 0E 0C 00 00 01 02 FF"), 1)
    assert reply.kind == ReplyKind.COMPLETION
    assert reply.socket == 0
    assert visca.decode_pan_tilt_position(reply.data) == (-0x14, 0x12)
    assert visca.decode_zoom_position(hx("04 00 00 00")) == 0x4000


@pytest.mark.parametrize("text", ["FF 42", "A0 42 FF", "80 42 FF", "42 17"])
def test_bad_replies_are_protocol_errors(text: str) -> None:
    assert text in vectors()["bad_replies_expected_fatal"]
    session = ViscaSession()
    with pytest.raises(ViscaProtocolError):
        session.received(hx(text) + (b"\xff" * 70 if not text.endswith("FF") else b""))


def test_real_world_two_socket_conversation() -> None:
    """bitfocus/companion-module-ptzoptics-visca's button-mashing transcript, replayed."""
    session = ViscaSession(camera=1)
    by_name = {}
    for step in vectors()["conversation"]:
        if step["dir"] == "host_to_camera":
            by_name[step["note"]] = session.sent(step["note"], hx(step["hex"]))
        elif step["dir"] == "camera_to_host":
            for pending, outcome in session.received(hx(step["hex"])):
                pending.outcome = outcome  # type: ignore[attr-defined]
        else:
            assert getattr(by_name[step["command"]], "outcome", None) == Outcome(step["result"]), (
                step
            )
    assert session.network_changes == 4
    assert not session.awaiting_ack
    assert not session.running


def test_buffer_full_is_handed_back_for_resending() -> None:
    session = ViscaSession()
    cmd = session.sent("home", visca.pan_tilt_home(1))
    assert session.received(hx("90 60 03 FF")) == [(cmd, Outcome.RESEND)]
    syntax = session.sent("home", visca.pan_tilt_home(1))
    assert session.received(hx("90 60 02 FF")) == [(syntax, Outcome.FAILED)]
    inquiry = session.sent("where", visca.pan_tilt_position_inquiry(1))
    done = session.received(hx("90 50 00 00 00 01 00 00 00 02 FF"))
    assert done == [(inquiry, Outcome.SUCCEEDED)]
    assert visca.decode_pan_tilt_position(inquiry.reply) == (1, 2)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80))
def test_fuzz_only_protocol_errors_escape(data: bytes) -> None:
    session = ViscaSession()
    session.sent("home", visca.pan_tilt_home(1))
    with contextlib.suppress(ViscaProtocolError):
        session.received(data)
