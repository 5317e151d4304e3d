"""The config schema: every rule and its message, unknown keys, files, the example configs."""

from __future__ import annotations

from pathlib import Path

import pytest

from facadebot.config import (
    KINDS,
    RobotConfig,
    SimConfig,
    ToolsConfig,
    WorkerConfig,
    dump_toml,
    kind_of,
    load_config,
    read_toml,
    validate_config,
)
from facadebot.errors import ConfigError, InputError

REPO = Path(__file__).resolve().parents[1]


def problems(model: type, data: dict, source: str = "robot.toml") -> list[str]:
    with pytest.raises(ConfigError) as info:
        validate_config(model, data, source=source)
    return info.value.problems


ROBOT_WORLD = {"world": {"footprints": "site.geojson"}}


@pytest.mark.parametrize(
    ("model", "data", "expected"),
    [
        (
            ToolsConfig,
            {"planning": {"d_min_m": 1.0, "d_max_m": 0.5}},
            "planning.d_max_m: must be greater than planning.d_min_m (got 0.5 <= 1.0)",
        ),
        (
            ToolsConfig,
            {"planning": {"clearance_m": 60.0}},
            "planning.clearance_m: must be less than planning.d_max_m (got 60.0 >= 50.0)",
        ),
        (
            ToolsConfig,
            {"planning": {"d_max_m": -1}},
            "planning.d_max_m: must be greater than 0.0 (got -1)",
        ),
        (
            ToolsConfig,
            {"planning": {"coverage_target": 1.5}},
            "planning.coverage_target: must be at most 1.0 (got 1.5)",
        ),
        (
            ToolsConfig,
            {"planning": {"rays_per_position": 2}},
            "planning.rays_per_position: must be at least 8 (got 2)",
        ),
        (
            ToolsConfig,
            {"camera": {"fov_h_deg": 180}},
            "camera.fov_h_deg: must be less than 180.0 (got 180)",
        ),
        (
            ToolsConfig,
            {"camera": {"fov_h_deg": "wide"}},
            "camera.fov_h_deg: must be a number (got 'wide')",
        ),
        (
            ToolsConfig,
            {"world": {"origin_lat_deg": 42.0}},
            "world.origin_lon_deg: origin_lat_deg and origin_lon_deg must be set together",
        ),
        (
            ToolsConfig,
            {"world": {"origin_lat_deg": 91.0, "origin_lon_deg": 0.0}},
            "world.origin_lat_deg: must be at most 90.0 (got 91.0)",
        ),
        (
            ToolsConfig,
            {"mosaic": {"patch_size_px": 12}},
            "mosaic.patch_size_px: must be odd (got 12)",
        ),
        (
            ToolsConfig,
            {"mosaic": {"search_radius_px": 9}},
            "mosaic.search_radius_px: must be greater than mosaic.patch_size_px (got 9 <= 11)",
        ),
        (
            SimConfig,
            {"vehicle": {"cruise_speed_mps": 3.0}},
            "vehicle.cruise_speed_mps: must not exceed vehicle.max_speed_mps (got 3.0 > 2.0)",
        ),
        (
            SimConfig,
            {"sim": {"dt_s": 0.1, "imu_rate_hz": 50.0}},
            "sim.imu_rate_hz: must be at most 1 / sim.dt_s = 10 Hz (got 50)",
        ),
        (
            SimConfig,
            {"zenoh": {"key_prefix": "facadebot/*"}},
            "zenoh.key_prefix: must be '/'-separated chunks of letters, digits, '_', '-' or '.' "
            "(got 'facadebot/*')",
        ),
        (
            SimConfig,
            {"zenoh": {"mode": "client"}},
            "zenoh.connect: client mode needs at least one endpoint to connect to",
        ),
        (
            SimConfig,
            {"zenoh": {"listen": ["127.0.0.1:7447"]}},
            "zenoh.listen: endpoints are '<proto>/<address>' (got '127.0.0.1:7447')",
        ),
        (
            WorkerConfig,
            {"shard": {"index": 2, "count": 2}},
            "shard.index: must be less than shard.count (got 2 >= 2)",
        ),
        (
            WorkerConfig,
            {"mosaic": {"registration": "orb"}},
            "mosaic.registration: must be one of 'auto', 'klt' or 'sift' (got 'orb')",
        ),
        (
            WorkerConfig,
            {"mosaic": {"ecc_refine": "yes"}},
            "mosaic.ecc_refine: must be true or false (got 'yes')",
        ),
        (RobotConfig, {}, "world: required key is missing"),
        (RobotConfig, {"world": {}}, "world.footprints: required key is missing"),
        (
            RobotConfig,
            {**ROBOT_WORLD, "devices": {"gps": {"baud": 9601}}},
            "devices.gps.baud: must be one of 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, "
            "230400, 460800, 921600 (got 9601)",
        ),
        (
            RobotConfig,
            {
                **ROBOT_WORLD,
                "devices": {"gps": {"port": "/dev/ttyS1"}, "ptz": {"port": "/dev/ttyS1"}},
            },
            "devices.ptz.port: must differ from devices.gps.port (both '/dev/ttyS1')",
        ),
        (
            RobotConfig,
            {**ROBOT_WORLD, "devices": {"can": {"interface": "pcan"}}},
            "devices.can.interface: must be one of 'socketcan', 'slcan', 'virtual' or 'udp_multicast' (got 'pcan')",
        ),
        (
            RobotConfig,
            {**ROBOT_WORLD, "devices": {"can": {"node_id": 128}}},
            "devices.can.node_id: must be at most 127 (got 128)",
        ),
        (
            RobotConfig,
            {**ROBOT_WORLD, "devices": {"can": {"bitrate": 800000}}},
            "devices.can.bitrate: must be one of 125000, 250000, 500000 or 1000000 (got 800000)",
        ),
        (
            RobotConfig,
            {**ROBOT_WORLD, "spool": {"max_bytes": 0}},
            "spool.max_bytes: must be greater than 0 (got 0)",
        ),
        (
            RobotConfig,
            {**ROBOT_WORLD, "planning": "fast"},
            "planning: must be a table (got 'fast')",
        ),
    ],
)
def test_rule_messages_name_file_key_value_and_rule(model: type, data: dict, expected: str) -> None:
    assert problems(model, data) == [f"robot.toml: {expected}"]


def test_unknown_keys_are_errors_with_a_suggestion() -> None:
    found = problems(ToolsConfig, {"planning": {"d_mx_m": 3}, "camra": {}, "world": {"xyz": 1}})
    assert "robot.toml: planning.d_mx_m: unknown key (did you mean 'd_max_m'?)" in found
    assert "robot.toml: camra: unknown key (did you mean 'camera'?)" in found
    assert any(
        p.startswith("robot.toml: world.xyz: unknown key (known keys: footprints, target")
        for p in found
    )
    assert len(found) == 3


def test_all_problems_of_a_file_are_reported_together() -> None:
    found = problems(ToolsConfig, {"planning": {"d_max_m": "far"}, "camera": {"width_px": 1}})
    assert len(found) == 2


def test_defaults_fill_every_field() -> None:
    tools = ToolsConfig()
    assert (tools.planning.d_min_m, tools.planning.d_max_m) == (1.0, 50.0)
    assert (tools.camera.fov_h_deg, tools.camera.fov_v_deg) == (60.0, 30.0)
    assert tools.world.default_height_m == 15.0
    assert tools.planning.bucket_width_m == 2.0
    assert tools.planning.coverage_target == 0.99


def test_configs_are_frozen() -> None:
    tools = ToolsConfig()
    with pytest.raises(ValueError, match="frozen"):
        tools.planning.d_max_m = 3.0  # type: ignore[misc]


def test_relative_paths_resolve_against_the_file(tmp_path: Path) -> None:
    (tmp_path / "etc").mkdir()
    cfg = tmp_path / "etc" / "robot.toml"
    cfg.write_text('[world]\nfootprints = "maps/site.geojson"\n[spool]\ndir = "/abs/spool"\n')
    robot = load_config(cfg)
    assert isinstance(robot, RobotConfig)
    assert robot.world.footprints == tmp_path / "etc" / "maps" / "site.geojson"
    assert robot.spool.dir == Path("/abs/spool")


def test_kind_comes_from_the_file_name_or_is_asked_for(tmp_path: Path) -> None:
    assert kind_of(Path("sim-lab.toml")) == "sim"
    assert kind_of(Path("/x/worker_2.toml")) == "worker"
    with pytest.raises(ConfigError, match=r"mine\.toml: cannot tell which config .* --kind"):
        kind_of(Path("mine.toml"))
    path = tmp_path / "mine.toml"
    path.write_text("[shard]\ncount = 2\n")
    worker = load_config(path, "worker")
    assert isinstance(worker, WorkerConfig)
    assert worker.shard.count == 2


def test_toml_syntax_errors_give_line_and_column(tmp_path: Path) -> None:
    path = tmp_path / "sim.toml"
    path.write_text("[sim]\nseed = 1\ndt_s = \n")
    with pytest.raises(ConfigError, match=r"sim\.toml: invalid TOML: .*line 3, column 8"):
        load_config(path)


def test_unreadable_files_are_input_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"nope\.toml: cannot read"):
        read_toml(tmp_path / "nope.toml")
    (tmp_path / "bin.toml").write_bytes(b"a = '\xff\xfe'\n")
    with pytest.raises(ConfigError, match="not UTF-8"):
        read_toml(tmp_path / "bin.toml")
    assert issubclass(ConfigError, InputError)


@pytest.mark.parametrize("path", sorted((REPO / "config").glob("*.toml")), ids=lambda p: p.name)
def test_example_configs_validate_and_round_trip(path: Path) -> None:
    config = load_config(path)
    assert isinstance(config, KINDS[kind_of(path)])
    again = validate_config(
        type(config), __import__("tomllib").loads(dump_toml(config)), source="dump"
    )
    assert again == config


def test_every_kind_has_an_example_config() -> None:
    assert {kind_of(p) for p in (REPO / "config").glob("*.toml")} == set(KINDS)


def test_types_are_strict_but_integers_are_numbers() -> None:
    assert ToolsConfig.model_validate({"planning": {"d_max_m": 40}}).planning.d_max_m == 40.0
    assert problems(ToolsConfig, {"planning": {"d_max_m": "40"}}) == [
        "robot.toml: planning.d_max_m: must be a number (got '40')"
    ]
    assert problems(ToolsConfig, {"planning": {"rays_per_position": 360.5}}) == [
        "robot.toml: planning.rays_per_position: must be an integer (got 360.5)"
    ]
