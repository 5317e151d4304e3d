"""What a newcomer trips over (issue 18): arguments as written in the README, examples that run
on a fresh clone, one-line errors, output paths and folders, progress only on a terminal, log
levels, and stderr that carries only our own lines."""

from __future__ import annotations

import fcntl
import json
import os
import pty
import shutil
import struct
import subprocess
import sys
import termios
from pathlib import Path

import cv2
import numpy as np
import pytest

from facadebot.cli import build_parser, log_level

from .conftest import require_data

REPO = Path(__file__).resolve().parents[1]
FACADEBOT = [sys.executable, "-m", "facadebot.cli"]


@pytest.fixture(scope="module")
def sequence_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small rendered sequence (seven frames) made once for the module."""
    from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence

    out = tmp_path_factory.mktemp("seq")
    write_sequence(render_sequence(SequenceSpec(seed=2, n_frames=7)), out)
    return out


def run(*args: str | Path, stderr_tty: bool = False, timeout: float = 120) -> tuple[int, str, str]:
    """``facadebot ARGS`` in its own process (its real stderr: what a terminal would show);
    with ``stderr_tty`` its stderr is the slave end of a pseudo-terminal."""
    argv = [*FACADEBOT, *map(str, args)]
    env = {**os.environ, "COLUMNS": "100"}
    if not stderr_tty:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)
        return proc.returncode, proc.stdout, proc.stderr
    master, slave = pty.openpty()
    # A terminal has a size (a bare pty says 0 × 0, and tqdm would draw a bar 0 wide).
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 120, 0, 0))
    try:
        child = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=slave, env=env)
        os.close(slave)
        chunks = []
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:  # EIO: the child closed its end
                break
            if not data:
                break
            chunks.append(data)
        out = child.stdout.read().decode() if child.stdout else ""
        code = child.wait(timeout=timeout)
    finally:
        os.close(master)
    return code, out, b"".join(chunks).decode("utf-8", "replace")


# --------------------------------------------------------------------------- arguments


@pytest.mark.parametrize(
    ("argv", "dest", "value"),
    [
        (["plan", "-o", "x", "--start", "-40,-60"], "start", "-40,-60"),
        (["world", "info", "--origin", "-33.9,151.2"], "origin", "-33.9,151.2"),
        (["world", "info", "--origin", "-33.9,-70.6"], "origin", "-33.9,-70.6"),
        (
            ["ekf", "replay", "x.bag", "-o", "o", "--imu-mount-ypr-deg", "-90,0,90"],
            "imu_mount_ypr_deg",
            "-90,0,90",
        ),
        (
            ["ekf", "replay", "x.bag", "-o", "o", "--heading-offset-deg", "-114.7"],
            "heading_offset_deg",
            -114.7,
        ),
        (["plan", "-o", "x", "--start", "-1e1,-.5"], "start", "-1e1,-.5"),
    ],
)
def test_negative_numbers_and_pairs_are_values_as_written(
    argv: list[str], dest: str, value: object
) -> None:
    assert getattr(build_parser().parse_args(argv), dest) == value


def test_an_unknown_option_is_still_an_error_in_one_line(cli) -> None:
    result = cli("plan", "-o", "x", "--start")
    assert result.code == 2
    assert result.err.strip().count("\n") == 0
    assert "argument --start: expected one argument" in result.err


def test_a_bad_choice_is_one_line_not_the_whole_usage(cli) -> None:
    result = cli("plan", "--method", "nonsense", "-o", "x")
    assert result.code == 2
    lines = result.err.strip().splitlines()
    assert lines == [
        "facadebot plan: error: argument --method: invalid choice: 'nonsense' "
        "(choose from 'greedy', 'particle') (see facadebot plan --help)"
    ]


def test_the_readme_particle_example_runs_as_written(cli, tmp_path: Path) -> None:
    mit = require_data("footprints", "mit_kendall_tech_square.osm")
    out = tmp_path / "draper"
    result = cli(
        "plan", mit, "--target", "29716669", "--method", "particle", "--start", "-40,-60",
        "-o", out, "--json",
    )  # fmt: skip
    assert result.code == 0, result.err
    assert json.loads((out / "plan.json").read_text())["start_m"] == [-40.0, -60.0]


def test_the_readme_config_examples_run_on_a_fresh_clone(cli, tmp_path: Path) -> None:
    # config/tools.toml names no file that only `make demo` makes.
    text = (REPO / "config" / "tools.toml").read_text()
    assert "out/" not in text
    info = cli("world", "info", "--config", REPO / "config" / "tools.toml", "--json")
    assert info.code == 0, info.err
    assert json.loads(info.out)["target"]["name"] == "Hall A"
    plan = cli("plan", "--config", REPO / "config" / "tools.toml", "-o", tmp_path / "p", "--json")
    assert plan.code == 0, plan.err
    assert json.loads(plan.out)["coverage"]["fraction"] >= 0.99


def test_plan_takes_the_only_building_of_a_file(cli, tmp_path: Path) -> None:
    from facadebot.world.sample import sample_world

    campus = sample_world()
    one = {**campus, "features": [f for f in campus["features"] if f["id"] == "sample/hall-a"]}
    path = tmp_path / "one.geojson"
    path.write_text(json.dumps(one))
    result = cli("plan", path, "-o", tmp_path / "out", "--json")
    assert result.code == 0, result.err
    assert json.loads(result.out)["target"] == "sample/hall-a"


# --------------------------------------------------------------------------- output paths


@pytest.mark.parametrize(
    ("name", "message"),
    [
        ("/proc/x.png", "cannot write the figure"),
        ("/proc/facadebot-test/w.png", "cannot create its folder"),
        ("w.txt", "the world figure is written as .png"),
        ("{folder}", "is a folder; give a file name"),
    ],
)
def test_world_show_output_problems_are_one_line_exit_2(
    cli, tmp_path: Path, name: str, message: str
) -> None:
    folder = tmp_path / "seq"
    folder.mkdir()
    target = name.replace("{folder}", str(folder))
    result = cli("world", "show", "-o", tmp_path / target if not target.startswith("/") else target)
    assert result.code == 2
    assert message in result.err
    assert "Traceback" not in result.err
    assert result.err.strip().count("\n") == 0
    assert list(folder.iterdir()) == []  # nothing written beside it


def test_world_show_says_the_file_it_wrote(cli, tmp_path: Path) -> None:
    out = tmp_path / "w.png"
    result = cli("world", "show", "-o", out)
    assert result.code == 0
    assert result.out.strip() == f"wrote {out}"
    assert out.read_bytes()[:4] == b"\x89PNG"


def test_a_failed_image_write_is_an_error_not_wrote(cli, tmp_path: Path, sequence_dir) -> None:
    from facadebot.errors import InputError
    from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence

    blocked = tmp_path / "seq"
    blocked.mkdir()
    (blocked / "frames").write_text("a file where the frames folder would go")
    with pytest.raises(InputError, match="frames: cannot create the folder"):
        write_sequence(render_sequence(SequenceSpec(seed=1, n_frames=2)), blocked)
    out = tmp_path / "mosaic"
    (out / "mad.png").mkdir(parents=True)  # cv2.imwrite cannot write over a folder
    result = cli("mosaic", sequence_dir / "frames", "-o", out)
    assert result.code == 2
    assert "mad.png: cannot write the image" in result.err
    assert "wrote" not in result.out


def test_rerunning_a_command_leaves_only_this_runs_files(cli, tmp_path: Path) -> None:
    out = tmp_path / "plan"
    assert cli("plan", "-t", "Hall A", "-o", out, "--figures").code == 0
    assert len(list(out.glob("goodness_*.png"))) == 4
    (out / "my_notes.txt").write_text("mine")
    assert cli("plan", "-t", "Hall A", "-o", out).code == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "my_notes.txt",
        "plan.geojson",
        "plan.json",
        "plan.plan",
        "plan.png",
    ]
    seq = tmp_path / "seq"
    assert cli("sim", "sequence", "-o", seq, "--frames", "5").code == 0
    assert cli("sim", "sequence", "-o", seq, "--frames", "3").code == 0
    assert sorted(p.name for p in (seq / "frames").iterdir()) == [
        "frame_000.png",
        "frame_001.png",
        "frame_002.png",
        "frames.json",
    ]
    assert len(list((seq / "masks").iterdir())) == 3


def test_a_mission_is_not_run_over_one_still_running_nor_replaced_for_a_typo(
    cli, tmp_path: Path
) -> None:
    """A re-run of ``sim mission`` replaces the last mission's outputs (its sim/, store/,
    logs/: the daemon would resume the old state) — but not while a simulator holds that
    folder's lock (the error says who), nor on a typo in the scenario, config, world, target
    or start."""
    from facadebot.sim.devices import lock_folder

    out = tmp_path / "mission"
    (out / "store").mkdir(parents=True)
    (out / "store" / "frame.jpg").write_bytes(b"x")
    (out / "sim").mkdir()
    with lock_folder(out / "sim"):
        result = cli("sim", "mission", "--target", "Hall A", "-o", out)
    assert result.code == 2
    assert "another simulator is running there (pid " in result.err
    assert (out / "store" / "frame.jpg").exists()
    for bad, message in (
        (("--scenario", "nominl"), "unknown scenario 'nominl'"),
        (("--config", tmp_path / "none.toml"), "none.toml"),
        ((tmp_path / "none.geojson",), "none.geojson: no such footprint file"),
        (("--target", "Hall Z"), "Hall Z"),
        (("--start", "1,2"), "--start: expected X,Y,YAW"),
    ):  # a typo is refused before the last mission is replaced
        result = cli("sim", "mission", "--target", "Hall A", *bad, "-o", out)
        assert (result.code, message in result.err) == (2, True), result.err
    assert (out / "store" / "frame.jpg").exists()


def test_a_scored_mission_fails_on_its_outcome_a_lost_capture_or_too_little_coverage(
    cli, tmp_path: Path
) -> None:
    """``sim mission``'s exit status 1, with the reasons: the scan not complete, a capture
    lost, or less of the facade covered than ``--min-coverage`` (0: not checked)."""
    from facadebot.cli.sim_cmd import DEFAULT_MIN_COVERAGE, mission_failures

    def report(outcome: str = "complete", lost: int = 0, overall: float = 1.0) -> dict:
        return {"outcome": outcome, "captures": {"lost": lost}, "coverage": {"overall": overall}}

    assert mission_failures(report(), DEFAULT_MIN_COVERAGE) == []
    assert mission_failures(report(overall=0.95), 0.95) == []
    assert mission_failures(report(overall=0.931), 0.95) == [
        "93.1 % of the coverable facade captured, below --min-coverage 95 %"
    ]
    assert mission_failures(report(overall=0.2), 0.0) == []
    assert mission_failures(report("interrupted", lost=2, overall=0.4), 0.95) == [
        "the mission ended 'interrupted', not 'complete'",
        "2 capture(s) lost",
        "40.0 % of the coverable facade captured, below --min-coverage 95 %",
    ]
    for bad in ("1.5", "-0.1", "nan"):
        result = cli("sim", "mission", "--min-coverage", bad, "-o", tmp_path / "m")
        assert result.code == 2, result.err
        assert "--min-coverage must be a fraction in [0, 1]" in result.err
    assert not (tmp_path / "m").exists()  # refused before anything is written


def test_sim_devices_run_again_replaces_the_daemon_s_state_and_spool_not_while_one_runs(
    cli, tmp_path: Path
) -> None:
    """The daemon started on ``sim devices``' robot.toml keeps its mission in OUT/state: run
    again into the same OUT, the simulator must not leave the finished mission there for the
    next daemon to resume — unless a simulator still runs there (its lock)."""
    from facadebot.sim.devices import lock_can_bus, lock_folder

    from .host_traffic import TEST_CAN_GROUPS, TEST_CAN_PORTS

    out = tmp_path / "sim"
    for name in ("state/mission.json", "spool/000001.msg", "notes.txt"):
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("{}")
    bus = ("--can-channel", TEST_CAN_GROUPS[0], "--can-port", str(TEST_CAN_PORTS[0]))
    with lock_folder(out):
        result = cli("sim", "devices", *bus, "-o", out)
    assert result.code == 2
    assert "another simulator is running there (pid " in result.err
    assert (out / "state" / "mission.json").exists()
    assert (out / "spool" / "000001.msg").exists()
    # With the bus held by another simulator this run stops before any device starts — after
    # its output folder was prepared: the daemon's folders gone, anything else kept.
    with lock_can_bus(TEST_CAN_GROUPS[0], TEST_CAN_PORTS[0]):
        result = cli("sim", "devices", *bus, "-o", out)
    assert result.code == 2, result.err  # a clear error, not a traceback
    assert "is in use by another simulator" in result.err
    assert "Traceback" not in result.err
    assert not (out / "state").exists()
    assert not (out / "spool").exists()
    assert (out / "notes.txt").exists()


def test_an_output_folder_s_owned_subfolders_are_replaced_and_nothing_else(
    tmp_path: Path,
) -> None:
    from facadebot.cli.common import output_dir

    out = tmp_path / "run"
    (out / "store" / "deep").mkdir(parents=True)
    (out / "store" / "deep" / "a.jpg").write_bytes(b"x")
    (out / "logs").mkdir()
    (out / "mine").mkdir()
    (out / "mission.json").write_text("{}")
    (out / "notes.txt").write_text("mine")
    assert output_dir(out, ("mission.json",), ("store", "logs", "sim")) == out
    assert sorted(p.name for p in out.iterdir()) == ["mine", "notes.txt"]


def test_an_origin_far_from_the_buildings_is_warned_about(cli) -> None:
    mit = require_data("footprints", "mit_kendall_tech_square.osm")
    far = cli("world", "info", mit, "-t", "Draper Lab", "--origin", "-33.9,151.2", "--json")
    assert far.code == 0
    assert "16239 km from the buildings: lengths there are +15.3 % off" in far.err
    assert "594.5 m, against 515.6 m" in far.err
    assert json.loads(far.out)["target"]["facade_length_m"] == pytest.approx(594.5, abs=0.1)
    near = cli("world", "info", mit, "-t", "Draper Lab", "--origin", "42.3616,-71.0930")
    assert near.code == 0
    assert "km from the buildings" not in near.err


# --------------------------------------------------------------------------- mosaic input


def test_mosaic_glob_keeps_other_images_out_and_says_which_were_used(
    cli, tmp_path: Path, sequence_dir: Path
) -> None:
    folder = tmp_path / "frames"
    shutil.copytree(sequence_dir / "frames", folder)
    (folder / "frames.json").unlink()
    shutil.copy(sequence_dir / "clean_reference.png", folder / "ref_background_liu2020.png")
    result = cli("mosaic", folder, "--glob", "frame_*.png", "-o", tmp_path / "m", "--json")
    assert result.code == 0, result.err
    files = json.loads(result.out)["files"]
    assert files == [f"frame_{k:03d}.png" for k in range(7)]
    text = cli(
        "mosaic", folder, "--glob", "frame_00[0-4].png", "--every", "2", "-o", tmp_path / "n"
    )
    assert text.code == 0, text.err
    assert "frames used: frame_000.png, frame_002.png, frame_004.png" in text.out
    none = cli("mosaic", folder, "--glob", "*.jpg", "-o", tmp_path / "o")
    assert none.code == 2
    assert "matches '*.jpg'" in none.err


def test_mosaic_reads_a_video_every_nth_frame(cli, tmp_path: Path, sequence_dir: Path) -> None:
    video = tmp_path / "walk.mp4"
    frames = [cv2.imread(str(p)) for p in sorted((sequence_dir / "frames").glob("*.png"))]
    h, w = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    assert writer.isOpened(), "this OpenCV build writes no mp4v"
    for frame in frames:
        for _ in range(2):  # each rendered frame twice: --every 2 gets the seven back
            writer.write(frame)
    writer.release()
    result = cli("mosaic", video, "--every", "2", "-o", tmp_path / "m", "--json")
    assert result.code == 0, result.err
    summary = json.loads(result.out)
    assert summary["files"] == [f"walk.mp4#{k}" for k in range(0, 14, 2)]
    saved = json.loads((tmp_path / "m" / "mosaic.json").read_text())
    assert [f["meta"]["video_frame"] for f in saved["frames"]] == list(range(0, 14, 2))
    wrong = cli("mosaic", video, "--glob", "*.png", "-o", tmp_path / "x")
    assert (wrong.code, "the input is a video" in wrong.err) == (2, True)


def test_mad_png_carries_its_scale(cli, tmp_path: Path, sequence_dir: Path) -> None:
    from facadebot.mosaic.outputs import SCALE_STRIP_PX

    out = tmp_path / "m"
    assert cli("mosaic", sequence_dir / "frames", "-o", out).code == 0
    summary = json.loads((out / "mosaic.json").read_text())
    mad = cv2.imread(str(out / "mad.png"))
    median = cv2.imread(str(out / "median.png"))
    assert mad.shape[0] == median.shape[0] + SCALE_STRIP_PX == summary["canvas"]["height"] + 28
    assert mad.shape[1] == median.shape[1]
    assert summary["mad_png"]["full_scale"] > 0
    strip = mad[-SCALE_STRIP_PX:]
    assert (strip == 255).mean() > 0.5  # a white strip with a colour ramp and its labels
    assert len(np.unique(strip[8, 4:100].reshape(-1, 3), axis=0)) > 20


# --------------------------------------------------------------------------- progress and logs


def test_progress_shows_on_a_terminal_only_and_never_with_json(
    tmp_path: Path, sequence_dir: Path
) -> None:
    code, _, tty = run("mosaic", sequence_dir / "frames", "-o", tmp_path / "a", stderr_tty=True)
    assert code == 0
    for stage in ("reading frames", "registration", "median", "inpainting"):
        assert f"mosaic: {stage}" in tty
    code, out, tty_json = run(
        "mosaic", sequence_dir / "frames", "-o", tmp_path / "b", "--json", stderr_tty=True
    )
    assert code == 0
    assert "mosaic: registration" not in tty_json
    assert json.loads(out)["files"]
    code, _, piped = run("mosaic", sequence_dir / "frames", "-o", tmp_path / "c")
    assert code == 0
    assert "mosaic: registration" not in piped


def test_log_levels_q_v_vv() -> None:
    import logging

    assert [log_level(True, 0), log_level(False, 0), log_level(False, 1), log_level(False, 2)] == [
        logging.ERROR,
        logging.WARNING,
        logging.INFO,
        logging.DEBUG,
    ]


def test_q_hides_warnings_v_adds_stages_vv_stays_ours(tmp_path: Path, sequence_dir: Path) -> None:
    frames = sequence_dir / "frames"
    _, _, default = run("mosaic", frames, "-o", tmp_path / "a")
    assert "WARNING" in default  # this sequence rebuilds more than 5 % in stage 2
    code, _, quiet = run("-q", "mosaic", frames, "-o", tmp_path / "b")
    assert (code, quiet) == (0, "")
    _, _, verbose = run("-v", "plan", "-t", "Hall A", "-o", tmp_path / "p")
    assert "INFO facadebot.cli: plan: candidates done in" in verbose
    _, _, debug = run("-vv", "plan", "-t", "Hall A", "-o", tmp_path / "q")
    assert "DEBUG" not in debug or all(
        " facadebot." in line for line in debug.splitlines() if " DEBUG " in line
    )
    assert "matplotlib" not in debug
    assert "font_manager" not in debug


def test_log_json_stays_json_when_c_libraries_complain(tmp_path: Path, sequence_dir: Path) -> None:
    folder = tmp_path / "frames"
    shutil.copytree(sequence_dir / "frames", folder)
    (folder / "frames.json").unlink()
    png = (folder / "frame_003.png").read_bytes()
    (folder / "frame_003.png").write_bytes(png[: len(png) // 3])  # libpng: "Read Error"
    (folder / "frame_005.png").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR\x00")
    code, out, err = run("--log-json", "-v", "mosaic", folder, "-o", tmp_path / "m")
    assert code == 0
    lines = err.splitlines()
    records = [json.loads(line) for line in lines]  # every line of stderr is one of ours
    skipped = [r["msg"] for r in records if "unreadable or corrupt image" in r["msg"]]
    assert len(skipped) == 2
    native = [r["msg"] for r in records if r["logger"] == "facadebot.native"]
    assert any("libpng" in m or "IHDR" in m or "Read Error" in m for m in native)
    random_bin = tmp_path / "random.bin"
    random_bin.write_bytes(np.random.default_rng(0).integers(0, 256, 100_000, np.uint8).tobytes())
    code, out, err = run("--log-json", "ekf", "replay", random_bin, "-o", tmp_path / "e")
    assert code == 2
    assert out == ""
    records = [json.loads(line) for line in err.splitlines()]
    assert [r["level"] for r in records] == ["ERROR"]  # pymavlink's thousands of lines: gone
    assert records[0]["msg"].startswith(f"{random_bin}: no GPS, ATT")
    assert "not a DataFlash log" in records[0]["msg"]
    assert records[0]["exit_code"] == 2


# --------------------------------------------------------------------------- ekf on the console


def test_the_readme_ekf_example_says_what_its_summary_knows(cli, tmp_path: Path) -> None:
    from facadebot.cli.ekf_cmd import sigma_series
    from facadebot.config import EkfSection
    from facadebot.estimation.log_readers import read_log
    from facadebot.estimation.replay import replay

    bag = require_data("logs", "ekf", "robot_localization_test1.bag")
    out = tmp_path / "bag1"
    result = cli(
        "ekf", "replay", bag, "--imu-mount-ypr-deg", "-90,0,90", "--sensors", "heading,wheel",
        "-o", out,
    )  # fmt: skip
    assert result.code == 0, result.err
    assert "health: failed 100 % of the run (no GPS position fix yet)" in result.out
    assert "note: no GPS fused (--sensors leaves GPS out)" in result.out
    assert "the heading source is +114.7° off the GPS course" in result.out
    assert "--heading-offset-deg=114.7" in result.out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["health"] == [
        {"status": "failed", "share": 1.0, "reasons": ["no GPS position fix yet"]}
    ]
    # The σ panel: without GPS, the drift on a linear scale, from 0 — not a line at 1000 m.
    log = read_log(bag, imu_mount_ypr_deg=(-90.0, 0.0, 90.0))
    res = replay(log, EkfSection(), sensors={"heading", "wheel"})
    label, sigma, log_scale = sigma_series(res)
    assert (log_scale, sigma[0]) == (False, 0.0)
    assert 5.0 < float(sigma.max()) < 20.0
    assert "σ₀ = 1000 m" in label
    # With the suggested offset and GPS, the note goes: the heading agrees with the course.
    fused = cli("ekf", "replay", bag, "--imu-mount-ypr-deg", "-90,0,90",
                "--heading-offset-deg", "114.7", "-o", tmp_path / "gps")  # fmt: skip
    assert fused.code == 0, fused.err
    assert "off the GPS course" not in fused.out
    assert "no GPS fused" not in fused.out


# --------------------------------------------------------------------------- figures and exports


def test_the_target_never_has_a_colour_of_the_coverage_scale() -> None:
    from matplotlib.colors import to_rgb

    from facadebot.planning.figures import NEIGHBOUR, TARGET, coverage_rgba

    target = np.array(to_rgb(TARGET))
    scale = np.array([coverage_rgba(f)[:3] for f in np.linspace(0.0, 1.0, 101)])
    assert np.linalg.norm(scale - target, axis=1).min() > 0.4
    assert np.linalg.norm(np.array(to_rgb(NEIGHBOUR)) - target) > 0.4


def qgc_load_problems(plan: dict) -> list[str]:
    """QGroundControl's own load rules (PlanMasterController, MissionController
    ``_loadJsonMissionFileV2``, ``MissionItem::load``, ``SimpleMissionItem::load``, JsonHelper),
    written out: what it would refuse, one line each."""
    problems = []
    num = (int, float)
    if plan.get("fileType") != "Plan" or plan.get("version") != 1:
        problems.append("fileType must be Plan, version 1")
    if not isinstance(plan.get("groundStation"), str):
        problems.append("groundStation missing")
    for key in ("mission", "geoFence", "rallyPoints"):
        if not isinstance(plan.get(key), dict):
            problems.append(f"{key} must be an object")
    mission = plan.get("mission", {})
    if mission.get("version") != 2:
        problems.append("mission version must be 2")
    home = mission.get("plannedHomePosition")
    if not (isinstance(home, list) and len(home) == 3 and all(isinstance(v, num) for v in home)):
        problems.append("plannedHomePosition must be [lat, lon, alt]")
    if not isinstance(mission.get("firmwareType"), num):
        problems.append("firmwareType required")
    for key in ("vehicleType", "cruiseSpeed", "hoverSpeed", "globalPlanAltitudeMode"):
        if key in mission and not isinstance(mission[key], num):
            problems.append(f"{key} must be a number")
    items = mission.get("items")
    if not isinstance(items, list) or not items:
        return [*problems, "items must be a non-empty list"]
    for k, item in enumerate(items):
        where = f"items[{k}]"
        if item.get("type") != "SimpleItem":
            problems.append(f"{where}: type must be SimpleItem")
        for key in ("frame", "command"):
            if not isinstance(item.get(key), int):
                problems.append(f"{where}: {key} must be a number")
        if not isinstance(item.get("autoContinue"), bool):
            problems.append(f"{where}: autoContinue must be a bool")
        params = item.get("params")
        if not (isinstance(params, list) and len(params) == 7):
            problems.append(f"{where}: params must hold 7 values")
            continue
        if not all(p is None or isinstance(p, num) for p in params):
            problems.append(f"{where}: params must be numbers or null")
        alt = [key in item for key in ("AltitudeMode", "Altitude", "AMSLAltAboveTerrain")]
        if any(alt) and not all(alt):
            problems.append(f"{where}: the three altitude keys go together")
    ids = [item.get("doJumpId") for item in items]
    if len(set(ids)) != len(ids):
        problems.append("doJumpId must be unique")
    return problems


def test_the_qgc_plan_loads_and_points_the_camera_at_every_span(cli, tmp_path: Path) -> None:
    from facadebot.planning import export

    out = tmp_path / "p"
    assert cli("plan", "-t", "Hall A", "-o", out).code == 0
    qgc = json.loads((out / "plan.plan").read_text())
    plan = json.loads((out / "plan.json").read_text())
    assert qgc_load_problems(qgc) == []
    assert qgc_load_problems({**qgc, "version": 2}) == ["fileType must be Plan, version 1"]
    items = qgc["mission"]["items"]
    commands = [it["command"] for it in items]
    spans = [(g, s) for g in plan["guards"] for s in g["spans"]]
    assert commands.count(export.MAV_CMD_DO_SET_ROI_LOCATION) == len(spans)
    assert commands.count(export.MAV_CMD_IMAGE_START_CAPTURE) == len(spans)
    assert commands.count(export.MAV_CMD_CONDITION_DELAY) == len(spans)
    rois = [k for k, c in enumerate(commands) if c == export.MAV_CMD_DO_SET_ROI_LOCATION]
    walls = {w["id"]: w for w in plan["walls"]}
    for k, (guard, span) in zip(rois, spans, strict=True):
        # Each ROI follows a waypoint held at its guard, and is followed by the settle delay
        # and the photo; its location is the span's centre on its wall.
        hold = items[k - 1]
        assert hold["command"] == export.MAV_CMD_NAV_WAYPOINT
        assert hold["params"][0] > 0
        assert hold["params"][4:6] == pytest.approx([guard["lat"], guard["lon"]], abs=1e-8)
        assert [items[k + 1]["command"], items[k + 2]["command"]] == [
            export.MAV_CMD_CONDITION_DELAY,
            export.MAV_CMD_IMAGE_START_CAPTURE,
        ]
        assert items[k + 2]["params"][2] == 1  # one image
        wall = walls[span["wall_id"]]
        start, end = np.array(wall["start_m"]), np.array(wall["end_m"])
        centre = start + (end - start) / wall["length_m"] * (span["s0_m"] + span["s1_m"]) / 2
        lon, lat = np.array(wall["lonlat"][0]) + (
            np.array(wall["lonlat"][1]) - wall["lonlat"][0]
        ) * (np.linalg.norm(centre - start) / wall["length_m"])
        assert items[k]["params"][4:6] == pytest.approx([lat, lon], abs=2e-7)
        assert items[k]["frame"] == export.MAV_FRAME_GLOBAL_RELATIVE_ALT
        assert 0 < items[k]["params"][6] <= wall["height_m"]
    assert commands[-1] == export.MAV_CMD_DO_SET_ROI_NONE
    arrivals = [
        it for it in items if it["command"] == export.MAV_CMD_NAV_WAYPOINT and it["params"][0] == 0
    ]
    assert len(arrivals) > len(plan["guards"])  # the path's own waypoints, thinned


def test_radial_distortion_samples_where_k1_says() -> None:
    """The renderer's ``--distortion-k1``: output pixel at normalised x samples the undistorted
    image at x·(1 + k1·r²) — checked on a ramp whose grey level is its column."""
    from facadebot.sim.sequence import SequenceSpec, _distort, render_sequence

    ramp = np.tile(np.arange(256, dtype=np.uint8), (160, 1))
    ramp = np.dstack([ramp] * 3)
    f, k1 = 150.0, -0.2
    k = np.array([[f, 0, 128.0], [0, f, 80.0], [0, 0, 1.0]])
    out = _distort(ramp, k, k1)
    for x in (20, 60, 128, 200, 240):
        xn = (x - 128.0) / f
        expected = xn * (1 + k1 * xn * xn) * f + 128.0
        assert out[80, x, 0] == pytest.approx(expected, abs=1.0)
    seq = render_sequence(SequenceSpec(seed=3, n_frames=2, distortion_k1=-0.2))
    assert seq.frames[0].shape == (240, 360, 3)
