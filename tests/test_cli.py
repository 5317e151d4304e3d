"""The facadebot command as a person uses it: help, exit codes, outputs, errors."""

from __future__ import annotations

import json
import tomllib
from collections.abc import Callable
from pathlib import Path

import matplotlib.image
import pytest

from facadebot.config import RobotConfig, validate_config

REPO = Path(__file__).resolve().parents[1]
Cli = Callable[..., "object"]


def test_every_option_of_every_command_says_what_it_does() -> None:
    import argparse

    from facadebot.cli import build_parser

    silent = []

    def walk(parser: argparse.ArgumentParser, path: str) -> None:
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    walk(sub, f"{path} {name}")
            elif not action.help:
                silent.append(f"{path} {'/'.join(action.option_strings) or action.dest}")

    walk(build_parser(), "facadebot")
    assert silent == []


@pytest.mark.parametrize(
    "command",
    [
        [],
        ["config"],
        ["config", "check"],
        ["config", "show"],
        ["config", "schema"],
        ["world"],
        ["world", "info"],
        ["world", "show"],
        ["world", "export"],
        ["world", "sample"],
    ],
)
def test_every_command_has_help_with_an_example(cli, command: list[str]) -> None:
    result = cli(*command, "--help")
    assert result.code == 0
    assert "example" in result.out
    assert "usage: facadebot" in result.out


def test_usage_errors_exit_2(cli) -> None:
    assert cli("world", "frobnicate").code == 2
    assert cli().code == 2


# --------------------------------------------------------------------------- config


def test_config_check_ok_and_json(cli) -> None:
    result = cli("config", "check", REPO / "config" / "robot.toml")
    assert result.code == 0
    assert "ok (robot config)" in result.out
    result = cli("config", "check", REPO / "config" / "worker.toml", "--json")
    assert json.loads(result.out) == {
        "file": str(REPO / "config" / "worker.toml"),
        "kind": "worker",
        "ok": True,
        "problems": [],
    }


def test_config_check_reports_every_problem_and_exits_2(cli, tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(
        '[world]\nfootprints = "a.geojson"\n[planning]\nd_min_m = 1.0\nd_max_m = 0.5\n'
        "[devices.can]\nbitrat = 5\n"
    )
    result = cli("config", "check", path)
    assert result.code == 2
    assert (
        f"{path}: planning.d_max_m: must be greater than planning.d_min_m (got 0.5 <= 1.0)"
        in result.err
    )
    assert f"{path}: devices.can.bitrat: unknown key (did you mean 'bitrate'?)" in result.err
    result = cli("config", "check", path, "--json")
    assert result.code == 2
    assert len(json.loads(result.out)["problems"]) == 2


def test_config_check_needs_a_kind_for_odd_names(cli, tmp_path: Path) -> None:
    path = tmp_path / "truck.toml"
    path.write_text('[world]\nfootprints = "a.geojson"\n')
    assert cli("config", "check", path).code == 2
    assert cli("config", "check", path, "--kind", "robot").code == 0


def test_config_show_prints_the_effective_config(cli) -> None:
    result = cli("config", "show", REPO / "config" / "robot.toml")
    assert result.code == 0
    data = tomllib.loads(result.out)
    config = validate_config(RobotConfig, data, source="shown")
    assert config.planning.rays_per_position == 360  # a default the file does not set
    assert config.devices.can.command_rate_hz == 50.0
    shown = json.loads(cli("config", "show", REPO / "config" / "robot.toml", "--json").out)
    assert shown["devices"]["gps"]["baud"] == 9600


def test_config_schema(cli) -> None:
    schema = json.loads(cli("config", "schema", "sim").out)
    assert schema["title"] == "SimConfig"
    assert "sim" in schema["properties"]


# --------------------------------------------------------------------------- world


@pytest.fixture
def campus(cli, tmp_path: Path) -> Path:
    path = tmp_path / "campus.geojson"
    result = cli("world", "sample", "-o", path)
    assert result.code == 0
    assert path.exists()
    return path


def test_world_info_table(cli, campus: Path) -> None:
    result = cli("world", "info", campus, "--target", "Hall A")
    assert result.code == 0
    lines = result.out.splitlines()
    assert "8 buildings in 7 blocks" in lines[0]
    assert lines[1].split()[:4] == ["id", "#", "name", "perimeter"]
    target_row = next(line for line in lines if line.startswith("*"))
    assert "sample/hall-a" in target_row
    assert "18 (height tag)" in target_row
    assert any("shared with touching buildings" in line for line in lines)


def test_world_info_json(cli, campus: Path) -> None:
    info = json.loads(
        cli("world", "info", campus, "-t", "sample/hall-a", "--json", "--d-max-m", "10").out
    )
    assert info["target"]["id"] == "sample/hall-a"
    assert info["d_max_m"] == 10.0
    assert len(info["buildings"]) == 8
    assert info["blocks"] == 7
    hall = next(b for b in info["buildings"] if b["target"])
    assert set(hall) >= {
        "id",
        "name",
        "perimeter_m",
        "area_m2",
        "vertices",
        "height_m",
        "neighbours_within_d_max",
    }
    assert info["frame"]["proj"].startswith("+proj=tmerc")
    near50 = json.loads(cli("world", "info", campus, "--json").out)["buildings"][0][
        "neighbours_within_d_max"
    ]
    assert hall["neighbours_within_d_max"] < near50


def test_world_info_without_a_file_uses_the_sample_campus(cli) -> None:
    info = json.loads(cli("world", "info", "--json").out)
    assert info["file"] == "sample campus (seed 0)"
    assert len(info["buildings"]) == 8


def test_world_info_takes_settings_from_a_config(cli, campus: Path, tmp_path: Path) -> None:
    cfg = tmp_path / "tools.toml"
    cfg.write_text(
        f'[world]\nfootprints = "{campus.name}"\ntarget = "Lab C"\n[planning]\nd_max_m = 20.0\n'
    )
    info = json.loads(cli("world", "info", "--config", cfg, "--json").out)
    assert info["target"]["name"] == "Lab C"
    assert info["d_max_m"] == 20.0
    info = json.loads(cli("world", "info", "--config", cfg, "--target", "Library", "--json").out)
    assert info["target"]["name"] == "Library"


def test_world_show_writes_a_png(cli, campus: Path, tmp_path: Path) -> None:
    out = tmp_path / "fig" / "world.png"
    result = cli("world", "show", campus, "--target", "Hall A", "-o", out)
    assert result.code == 0
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    image = matplotlib.image.imread(out)
    assert image.shape[0] > 500
    assert image.shape[1] > 500
    assert image[..., :3].std() > 0.05  # not a blank canvas


def test_world_export_round_trips(cli, campus: Path, tmp_path: Path) -> None:
    out = tmp_path / "world.geojson"
    assert cli("world", "export", campus, "-t", "Hall A", "-o", out).code == 0
    doc = json.loads(out.read_text())
    assert [f["properties"]["role"] for f in doc["features"]].count("target") == 1
    again = json.loads(cli("world", "info", out, "-t", "sample/hall-a", "--json").out)
    first = json.loads(cli("world", "info", campus, "-t", "sample/hall-a", "--json").out)
    assert again["target"]["facade_length_m"] == pytest.approx(
        first["target"]["facade_length_m"], abs=0.01
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["world", "info", "missing.osm"], "missing.osm: cannot read"),
        (["world", "info", "{campus}", "-t", "l"], "matches 4 buildings"),
        (["world", "info", "{campus}", "-t", "Nowhere"], "candidates:"),
        (["world", "info", "{campus}", "--origin", "47.4"], "--origin: expected LAT,LON"),
        (
            ["world", "info", "{campus}", "--d-max-m", "0.5"],
            "command line: planning.d_max_m: must be greater than planning.d_min_m (got 0.5 <= 1.0)",
        ),
        (
            ["world", "show", "{campus}", "--config", "tools-nope.toml"],
            "tools-nope.toml: cannot read",
        ),
    ],
)
def test_world_input_errors_exit_2(cli, campus: Path, args: list[str], message: str) -> None:
    result = cli(*[a.replace("{campus}", str(campus)) for a in args])
    assert result.code == 2
    assert message in result.err
    assert result.err.startswith("facadebot: error: ")


def test_log_json_gives_json_lines(cli, campus: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.geojson"
    doc = json.loads(campus.read_text())
    doc["features"].append(
        {"type": "Feature", "properties": {}, "geometry": {"type": "Point", "coordinates": [8, 47]}}
    )
    bad.write_text(json.dumps(doc))
    result = cli("--log-json", "-v", "world", "info", bad, "--json")
    assert result.code == 0
    records = [json.loads(line) for line in result.err.splitlines()]
    assert any("geometry is Point" in r["msg"] for r in records)


# --------------------------------------------------------------------------- plan


def test_plan_writes_every_output(cli, campus: Path, tmp_path: Path) -> None:
    out = tmp_path / "plan"
    result = cli("plan", campus, "--target", "Hall A", "-o", out, "--figures")
    assert result.code == 0, result.err
    assert "greedy plan for Hall A" in result.out
    plan = json.loads((out / "plan.json").read_text())
    assert plan["coverage"]["fraction"] >= 0.99
    assert plan["method"] == "greedy"
    assert plan["world"]["frame"]["origin_lat_deg"] == pytest.approx(47.408, abs=0.01)
    guard = plan["guards"][0]
    assert {"x_m", "y_m", "lat", "lon", "spans", "tilt_deg", "goodness"} <= set(guard)
    assert {"wall_id", "s0_m", "s1_m", "yaw_deg", "bearing_deg", "width_deg"} <= set(
        guard["spans"][0]
    )
    assert len(plan["path"]["local_m"]) == len(plan["path"]["lonlat"]) > 10
    bucket = plan["buckets"][0]
    assert {"perimeter_start_m", "perimeter_end_m", "wall", "goodness", "threshold"} <= set(bucket)
    assert plan["tour"]["two_opt_m"] <= plan["tour"]["mst_walk_m"]

    geo = json.loads((out / "plan.geojson").read_text())
    roles = [f["properties"]["role"] for f in geo["features"]]
    assert roles.count("guard") == len(plan["guards"])
    assert roles.count("path") == 1
    assert roles.count("bucket") == len(plan["buckets"])
    assert roles.count("target") == 1

    qgc = json.loads((out / "plan.plan").read_text())
    assert qgc["fileType"] == "Plan"
    assert qgc["version"] == 1
    assert qgc["groundStation"] == "QGroundControl"
    mission = qgc["mission"]
    assert mission["version"] == 2
    assert mission["vehicleType"] == 10
    assert mission["firmwareType"] == 3
    items = mission["items"]
    assert [it["doJumpId"] for it in items] == list(range(1, len(items) + 1))
    assert all(it["type"] == "SimpleItem" and len(it["params"]) == 7 for it in items)
    # A waypoint held at its guard for every wall span the guard captures (then its ROI and
    # photo: tests/test_cli_usability.py checks those against QGroundControl's loader).
    holds = [it for it in items if it["command"] == 16 and it["params"][0] > 0]
    assert len(holds) == sum(len(g["spans"]) for g in plan["guards"])
    assert holds[0]["params"][4] == pytest.approx(plan["guards"][0]["lat"], abs=1e-8)
    assert holds[0]["params"][5] == pytest.approx(plan["guards"][0]["lon"], abs=1e-8)
    assert mission["plannedHomePosition"][:2] == pytest.approx(plan["path"]["lonlat"][0][::-1])

    for name in (
        "plan.png",
        "goodness_visibility.png",
        "goodness_foreshortening.png",
        "goodness_framing.png",
        "goodness_combined.png",
    ):
        assert (out / name).read_bytes()[:4] == b"\x89PNG"


def test_plan_particle_json(cli, campus: Path, tmp_path: Path) -> None:
    result = cli(
        "plan",
        campus,
        "-t",
        "Hall A",
        "--method",
        "particle",
        "--start",
        "0,60",
        "-o",
        tmp_path / "p",
        "--json",
    )
    assert result.code == 0, result.err
    brief = json.loads(result.out)
    assert brief["method"] == "particle"
    assert brief["coverage"]["fraction"] >= 0.97
    plan = json.loads((tmp_path / "p" / "plan.json").read_text())
    assert plan["start_m"] == [0.0, 60.0]
    assert plan["particle_step_ms"]["steps"] > 5


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["-t", "Nowhere"], "no building named or identified 'Nowhere'"),
        (
            ["-t", "Hall A", "--d-min-m", "60"],
            "command line: planning.d_max_m: must be greater than planning.d_min_m (got 50.0 <= 60.0)",
        ),
        (
            ["-t", "Hall A", "--fov-h-deg", "200"],
            "command line: camera.fov_h_deg: must be less than 180.0 (got 200.0)",
        ),
        (
            ["-t", "Hall A", "--fov-v-deg", "0"],
            "command line: camera.fov_v_deg: must be greater than 0.0 (got 0.0)",
        ),
        (
            ["-t", "Hall A", "--d-min-m", "0.1", "--d-max-m", "0.51"],
            "no free candidate position within d_max = 0.51 m",
        ),
        (
            ["-t", "Hall A", "--method", "particle", "--start", "0,0"],
            "start position (0.0, 0.0) m is not in free space",
        ),
        (["-t", "Hall A", "--start", "here"], "--start: expected X,Y in local metres"),
    ],
)
def test_plan_input_errors_exit_2(
    cli, campus: Path, tmp_path: Path, args: list[str], message: str
) -> None:
    result = cli("plan", campus, "-o", tmp_path / "out", *args)
    assert result.code == 2
    assert message in result.err


# --------------------------------------------------------------------------- ekf


def test_ekf_replay_writes_track_and_summary(cli, tmp_path: Path) -> None:
    from .conftest import require_data

    log = require_data("logs", "nmea", "nmea-rtk.log")
    out = tmp_path / "ekf"
    result = cli("ekf", "replay", log, "-o", out, "--json")
    assert result.code == 0, result.err
    summary = json.loads(result.out)
    assert summary["format"] == "nmea"
    assert summary["measurements"]["gps"]["accepted"] > 100
    assert summary["health_changes"][0]["status"] in ("degraded", "healthy")
    rows = (out / "track.csv").read_text().splitlines()
    assert rows[0] == "t_s,x_m,y_m,yaw_rad,speed_mps,lat,lon,cov_xx_m2,cov_xy_m2,cov_yy_m2"
    assert len(rows) > 20
    first = rows[1].split(",")
    assert float(first[5]) == pytest.approx(41.575, abs=0.01)
    assert float(first[6]) == pytest.approx(-93.75, abs=0.01)
    geo = json.loads((out / "track.geojson").read_text())
    assert [f["properties"]["role"] for f in geo["features"]] == ["estimate", "gps"]
    assert (out / "track.png").read_bytes()[:4] == b"\x89PNG"
    assert (
        json.loads((out / "summary.json").read_text())["fused_messages"]
        == summary["fused_messages"]
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.bag"], "missing.bag: no such file"),
        (["{garbage}"], "not a log facadebot can read"),
        (["{garbage}", "--sensors", "gps,sonar"], "not a log facadebot can read"),
        (["{nmea}", "--sensors", "gps,sonar"], "unknown sensors ['sonar']"),
        (
            ["{nmea}", "--imu-mount-ypr-deg", "1,2"],
            "imu_mount_ypr_deg: List should have at least 3 items",
        ),
        (["{nmea}", "--motion", "hover"], None),
    ],
)
def test_ekf_replay_input_errors_exit_2(
    cli, tmp_path: Path, args: list[str], message: str | None
) -> None:
    from .conftest import require_data

    garbage = tmp_path / "junk.bin2"
    garbage.write_bytes(b"\x01\x02 not a log")
    nmea = require_data("logs", "nmea", "nmea-rtk.log")
    argv = [a.replace("{garbage}", str(garbage)).replace("{nmea}", str(nmea)) for a in args]
    result = cli("ekf", "replay", *argv, "-o", tmp_path / "out")
    assert result.code == 2
    if message is not None:
        assert message in result.err
