"""Capture metadata: round trip, and every malformation refused with its place named."""

from __future__ import annotations

import contextlib
import json
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from facadebot.camera_geometry import Intrinsics
from facadebot.capture.message import SCHEMA_VERSION, CaptureMeta, CaptureMetaError


def sample_meta(**changes: Any) -> dict[str, Any]:
    k = Intrinsics.from_fov(60.0, 46.8, 640, 480)
    doc: dict[str, Any] = {
        "schema": SCHEMA_VERSION,
        "robot_id": "truck-1",
        "seq": 41,
        "wall": {"id": 2, "start_m": [10.0, -20.0], "end_m": [10.0, 20.0], "height_m": 15.0},
        "span_m": [4.0, 16.0],
        "guard_id": 3,
        "shot": 1,
        "t_mono_ns": 123_456_789,
        "t_utc_s": 1_797_000_000.25,
        "pose": {
            "x_m": 1.5,
            "y_m": -2.0,
            "yaw_rad": 0.3,
            "covariance": [[0.04, 0.0, 0.0], [0.0, 0.04, 0.0], [0.0, 0.0, 0.001]],
            "lat_deg": 42.36,
            "lon_deg": -71.09,
        },
        "ptz": {"pan_deg": 35.0, "tilt_deg": 15.0, "zoom": 0},
        "camera": {**k.to_dict(), "mount_height_m": 0.5, "mount_forward_m": 0.0},
        "encoding": "jpeg",
    }
    doc.update(changes)
    return doc


def test_metadata_round_trips_through_json() -> None:
    meta = CaptureMeta.from_json(json.dumps(sample_meta()))
    assert meta.seq == 41
    assert meta.wall.start_m == (10.0, -20.0)
    assert meta.camera.intrinsics().width == 640
    again = CaptureMeta.from_json(meta.to_json())
    assert again == meta
    assert json.loads(meta.to_json())["schema"] == SCHEMA_VERSION


@pytest.mark.parametrize(
    ("changes", "where"),
    [
        ({"schema": 2}, "schema"),
        ({"seq": -1}, "seq"),
        ({"seq": "41"}, "seq"),
        ({"robot_id": "a/b"}, "robot_id"),
        ({"encoding": "bmp"}, "encoding"),
        ({"extra": 1}, "extra"),
        ({"span_m": [1.0]}, "span_m"),
        ({"wall": {"id": 2, "start_m": [0, 0], "end_m": [1, 1]}}, "wall.height_m"),
    ],
)
def test_malformed_metadata_is_refused_naming_the_field(
    changes: dict[str, Any], where: str
) -> None:
    with pytest.raises(CaptureMetaError, match=rf"capture metadata: {where}\b"):
        CaptureMeta.from_json(json.dumps(sample_meta(**changes)))


def test_a_missing_field_and_a_non_finite_pose_are_refused() -> None:
    doc = sample_meta()
    del doc["pose"]
    with pytest.raises(CaptureMetaError, match="pose"):
        CaptureMeta.from_json(json.dumps(doc))
    doc = sample_meta()
    doc["pose"]["x_m"] = float("nan")
    with pytest.raises(CaptureMetaError, match=r"pose\.x_m"):
        CaptureMeta.from_json(json.dumps(doc))


@given(st.binary(max_size=300))
def test_any_bytes_are_parsed_or_refused_with_a_capture_meta_error(data: bytes) -> None:
    with contextlib.suppress(CaptureMetaError):
        CaptureMeta.from_json(data)
