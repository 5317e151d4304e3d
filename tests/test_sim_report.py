"""The mission scorer's truth: which pose took a frame, and how far the mosaic put it."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from facadebot.camera_geometry import camera_pose, wall_to_image
from facadebot.sim.report import Truth, registration_errors, true_camera
from facadebot.world import FacadeWall
from tests.stream_helpers import make_meta

MS = 1_000_000


def state(t_ms: int, pan_deg: float) -> dict[str, Any]:
    return {
        "type": "state",
        "t_s": t_ms / 1000,
        "mono_ns": t_ms * MS,
        "x_m": 10.0,
        "y_m": 0.0,
        "yaw_deg": 90.0,
        "lat": 0.0,
        "lon": 0.0,
        "driven_m": 0.0,
        "pan_deg": pan_deg,
        "tilt_deg": 8.0,
    }


def frame(t_ms: int, sent_ms: int, pan_deg: float) -> dict[str, Any]:
    return {
        "type": "frame",
        "t_s": t_ms / 1000,
        "mono_ns": t_ms * MS,
        "sent_ns": sent_ms * MS,
        "x_m": 10.0,
        "y_m": 0.0,
        "yaw_deg": 90.0,
        "pan_deg": pan_deg,
        "tilt_deg": 8.0,
        "zoom": 0,
    }


def write_log(path: Path, rows: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return path


def test_a_frame_is_scored_from_the_pose_it_was_rendered_at(tmp_path: Path) -> None:
    # The head starts a 100°/s move at 1.02 s; the 10 Hz states see it only at 1.1 s. A frame
    # rendered at 1.0 s (still) and received at 1.06 s is the still view; the states
    # interpolated at its receipt say the head had already turned 6° (what the demo's last
    # frame of every burst was scored from).
    rows = [state(t, 0.0) for t in range(0, 1001, 100)]
    rows += [state(1100, 8.0), state(1200, 18.0)]
    rows += [frame(t, t + 40, 0.0) for t in range(0, 1001, 100)]
    rows += [frame(1100, 1140, 8.0), {"type": "event", "event": "x", "t_s": 0.5}]
    truth = Truth.read(write_log(tmp_path / "truth.jsonl", rows))
    assert len(truth.frame_sent_ns) == 12
    assert len(truth.events) == 1
    assert math.degrees(truth.at(1060 * MS)["pan_rad"]) == pytest.approx(4.8)
    assert math.degrees(truth.frame_at(1060 * MS)["pan_rad"]) == 0.0
    assert math.degrees(truth.frame_at(1150 * MS)["pan_rad"]) == pytest.approx(8.0)
    # before the first frame was sent (and in a log without frame lines): the states
    assert truth.frame_at(20 * MS) == truth.at(20 * MS)
    old = Truth.read(write_log(tmp_path / "old.jsonl", [r for r in rows if r["type"] != "frame"]))
    assert old.frame_at(1060 * MS) == old.at(1060 * MS)
    meta = make_meta(1).model_copy(update={"t_mono_ns": 1060 * MS})
    pose, t_s = true_camera(truth, meta)
    assert t_s == 1.0
    assert np.allclose(
        pose.rotation,
        camera_pose(10.0, 0.0, math.pi / 2, 0.0, math.radians(8.0), mount_height_m=0.5).rotation,
    )


def test_registration_errors_measure_each_frame_against_the_true_cameras(tmp_path: Path) -> None:
    wall = FacadeWall(0, np.array([0.0, 10.0]), np.array([20.0, 10.0]), np.array([0.0, -1.0]), 9.0)
    # the reference still at pan 0; the other frame 4° to the left, 0.3 s later
    rows = [state(t, 0.0 if t < 500 else 4.0) for t in range(0, 1001, 100)]
    rows += [frame(100, 150, 0.0), frame(600, 650, 4.0)]
    truth = Truth.read(write_log(tmp_path / "truth.jsonl", rows))
    ref, other = make_meta(1), make_meta(2)
    ref = ref.model_copy(update={"t_mono_ns": 160 * MS})
    other = other.model_copy(update={"t_mono_ns": 660 * MS})

    def to_pixels(meta: Any) -> np.ndarray:
        pose, _t = true_camera(truth, meta)
        return wall_to_image(meta.camera.intrinsics(), pose, wall.start, wall.end)

    ref_to_canvas = np.array([[2.0, 0.0, 100.0], [0.0, 2.0, 80.0], [0.0, 0.0, 1.0]])
    true_h = ref_to_canvas @ to_pixels(ref) @ np.linalg.inv(to_pixels(other))
    shifted = true_h @ np.array([[1.0, 0.0, 3.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])

    def summary(other_to_canvas: np.ndarray) -> dict[str, Any]:
        return {
            "reference": {"file": "a.jpg", "index": 0},
            "frames": [
                {"file": "a.jpg", "to_canvas": ref_to_canvas.tolist()},
                {"file": "b.jpg", "to_canvas": (other_to_canvas / other_to_canvas[2, 2]).tolist()},
            ],
        }

    by_file = {"a.jpg": ref, "b.jpg": other}
    right = registration_errors(summary(true_h), by_file, truth, wall)
    assert right == pytest.approx([0.0, 0.0], abs=1e-6)
    off = registration_errors(summary(shifted), by_file, truth, wall)
    assert off == pytest.approx([0.0, 3.0], abs=1e-6)
    # a frame that sees none of the wall (turned away from it) is not scored
    away = make_meta(3).model_copy(update={"t_mono_ns": 20 * MS})
    rows.append(frame(10, 15, 180.0))
    truth = Truth.read(write_log(tmp_path / "truth.jsonl", rows))
    doc = summary(true_h)
    doc["frames"].append({"file": "c.jpg", "to_canvas": np.eye(3).tolist()})
    assert len(registration_errors(doc, {**by_file, "c.jpg": away}, truth, wall)) == 2


def test_a_mosaic_darker_than_the_truth_is_scored_again_after_one_gain_per_channel() -> None:
    """Auto-exposure sets the wall's brightness: a mosaic that is the truth at 78 % (and a
    little noise) scores below 20 dB absolute, above 35 dB after the gains, which say 1/0.78."""
    from facadebot.mosaic.quality import psnr
    from facadebot.sim.report import exposure_matched

    rng = np.random.default_rng(5)
    truth = rng.integers(40, 220, (60, 80, 3)).astype(np.uint8)
    dark = np.clip(truth * np.array([0.78, 0.8, 0.76]) + rng.normal(0, 1.0, truth.shape), 0, 255)
    dark = dark.astype(np.uint8)
    mask = np.ones(truth.shape[:2], bool)
    assert psnr(dark, truth, mask) < 20.0
    matched, gains = exposure_matched(dark, truth, mask)
    assert gains == pytest.approx([1 / 0.78, 1 / 0.8, 1 / 0.76], rel=0.01)
    assert psnr(matched, truth, mask) > 35.0
    same, unit = exposure_matched(truth, truth, mask)
    assert unit == pytest.approx([1.0, 1.0, 1.0])
    assert np.array_equal(same, truth)
