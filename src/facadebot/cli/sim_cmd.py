"""``facadebot sim``: simulated data — rendered facade sequences with ground truth — and the
simulated truck's devices (``sim devices``)."""

from __future__ import annotations

import argparse
import signal
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from facadebot.errors import InputError

from .common import EXIT_OK, HelpFormatter, output_dir

SEQUENCE_FILES = (
    "frames/frame_*.png",
    "frames/frames.json",
    "masks/mask_*.png",
    "clean_reference.png",
)
"""What ``sim sequence`` writes into its folder (removed before a new run: a shorter sequence
must not leave the last run's frames behind)."""


def register(commands: Any) -> None:
    sim = commands.add_parser(
        "sim",
        help="simulated data",
        formatter_class=HelpFormatter,
        description="Simulated data for tests and demos.",
        epilog="example:\n  facadebot sim sequence -o out/seq --texture facade.jpg --seed 3",
    )
    sub = sim.add_subparsers(dest="sim_command", metavar="SUBCOMMAND", required=True)
    seq = sub.add_parser(
        "sequence",
        help="render a facade sequence with occluders and ground truth",
        formatter_class=HelpFormatter,
        description="Render a camera translating along a textured wall with a near tree, a far tree and a sign "
        "(optionally a walking person), with the true poses, homographies and occluder masks.",
        epilog="example:\n  facadebot sim sequence -o out/seq --frames 17 --seed 1 --person",
    )
    seq.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="output folder (frames/, masks/, clean_reference.png)",
    )
    seq.add_argument(
        "--texture", type=Path, help="a facade photo for the wall (default: a procedural facade)"
    )
    seq.add_argument(
        "--seed", type=int, default=0, help="random seed: occluder placement, noise, exposure"
    )
    seq.add_argument("--frames", type=int, default=17, help="number of frames along the wall")
    seq.add_argument("--width", type=int, default=360, help="frame width, px")
    seq.add_argument("--height", type=int, default=240, help="frame height, px")
    seq.add_argument("--noise", type=float, default=2.0, help="Gaussian noise σ, grey levels")
    seq.add_argument(
        "--distortion-k1", type=float, default=0.0, help="radial distortion k1 (negative: barrel)"
    )
    seq.add_argument("--person", action="store_true", help="add a walking person")
    seq.add_argument(
        "--setback-m",
        type=float,
        default=0.0,
        help="an opening in the wall onto a recessed bay this many metres behind it (parallax "
        "that is part of the building, not an occluder; 0: none)",
    )
    seq.set_defaults(run=_sequence)
    _register_devices(sub)
    _register_mission(sub)


def _sequence(args: argparse.Namespace) -> int:
    import cv2

    from facadebot.sim.sequence import SequenceSpec, render_sequence, write_sequence

    texture = None
    if args.texture is not None:
        texture = cv2.imread(str(args.texture), cv2.IMREAD_COLOR)
        if texture is None:
            raise InputError(f"{args.texture}: unreadable or not an image")
    spec = SequenceSpec(
        width=args.width,
        height=args.height,
        n_frames=args.frames,
        noise_sigma=args.noise,
        distortion_k1=args.distortion_k1,
        person=args.person,
        setback_m=args.setback_m,
        seed=args.seed,
    )
    seq = render_sequence(spec, texture)
    out = output_dir(args.output, SEQUENCE_FILES)
    write_sequence(seq, out)
    print(
        f"wrote {len(seq.frames)} frames to {out}/frames (frames.json with the true poses and homographies), "
        f"occluder masks to {out}/masks, the clean facade to {out}/clean_reference.png"
    )
    return EXIT_OK


SCENARIO_NAMES = (
    "clean, nominal, person, gps_dropout, gps_pull, esc_silent, worker_restart, link_down"
)
"""For the help text (facadebot.sim.scenarios.SCENARIOS is the table; not imported here so
that every other command starts without the simulator's imports)."""


def _register_devices(sub: Any) -> None:
    dev = sub.add_parser(
        "devices",
        help="run the simulated truck's devices (GPS, PTZ, CAN, IMU, camera) on real transports",
        formatter_class=HelpFormatter,
        description="Build the world in 3-D and start the simulated truck with every device it\n"
        "carries, on the transports the real ones use: the GPS (NMEA) and the PTZ head (VISCA)\n"
        "on ptys, the ESC and steering servo (DroneCAN) on a udp_multicast CAN bus with TTL 0,\n"
        "the orientation board (MAVLink) on loopback UDP, the camera as MJPEG over HTTP on\n"
        "127.0.0.1. Then write OUT/devices.json (every endpoint) and OUT/robot.toml (a robot\n"
        "config for the onboard daemon), print how to point each probe at its device, and run\n"
        "until Ctrl-C or SIGTERM. OUT/truth.jsonl logs the truth; OUT/control.sock takes faults\n"
        'as JSON lines: {"fault": "gps_unplug"}, {"fault": "gps_dropout", "duration_s": 20},\n'
        '{"clear": "all"}, {"state": true}, {"watch": true}. A re-run into the same OUT starts\n'
        "afresh: the daemon's OUT/state and OUT/spool (robot.toml points there) are removed —\n"
        "a daemon would resume the finished mission — unless a simulator still runs there.",
        epilog="examples:\n  facadebot sim devices -o out/sim\n"
        "  facadebot sim devices map.osm --target 29716669 --scenario person -o out/sim\n"
        "  facadebot sim devices --config config/sim.toml --start=-20,-40,90 -o out/sim --json\n"
        "  FACADEBOT_TIME_SCALE=2 facadebot sim devices --speed 2 -o out/sim   # and then:\n"
        "  FACADEBOT_TIME_SCALE=2 facadebot onboard --config out/sim/robot.toml",
    )
    dev.add_argument(
        "world", type=Path, nargs="?", help="footprint file (default: the sample campus)"
    )
    dev.add_argument("-t", "--target", help="target building: OSM id, #index or name")
    dev.add_argument("--config", type=Path, help="a sim config (sim.toml)")
    dev.add_argument("--scenario", help=f"occluders and scheduled faults: {SCENARIO_NAMES}")
    dev.add_argument("--seed", type=int, help="seeds textures, occluders and sensor noise")
    dev.add_argument(
        "--start",
        metavar="X,Y,YAW",
        help="the truck's start: local metres and ENU degrees (negative values as --start=-5,3,90); "
        "default: in front of the target's longest wall",
    )
    dev.add_argument(
        "--speed",
        type=float,
        metavar="X",
        help="simulated seconds per real second ([sim] realtime_factor); other than 1 this "
        "process, and the daemon you point at it, must run with FACADEBOT_TIME_SCALE=X",
    )
    dev.add_argument("--can-channel", help="the udp_multicast group of the CAN bus")
    dev.add_argument(
        "--can-port",
        type=int,
        help="its UDP port (what keeps it apart from other buses on this host)",
    )
    dev.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    dev.add_argument("--json", action="store_true", help="print the manifest as one JSON line")
    dev.set_defaults(run=_devices)


def _devices(args: argparse.Namespace) -> int:
    import json

    from facadebot import timebase
    from facadebot.config import SimConfig, load_config, validate_config
    from facadebot.sim.devices import Simulator, check_clock, run_until_signalled
    from facadebot.sim.manifest import probe_commands, write_atomic
    from facadebot.sim.scenarios import scenario
    from facadebot.sim.scene import SceneParams, build_scene
    from facadebot.sim.site import check_start, default_start, parse_start, sim_world

    config = SimConfig() if args.config is None else load_config(args.config, "sim")
    assert isinstance(config, SimConfig)
    overrides = {
        k: v
        for k, v in (
            ("seed", args.seed),
            ("scenario", args.scenario),
            ("can_channel", args.can_channel),
            ("can_port", args.can_port),
            ("realtime_factor", args.speed),
        )
        if v is not None
    }
    if overrides:
        data = config.model_dump(mode="json", exclude_none=True)
        data["sim"].update(overrides)
        config = validate_config(SimConfig, data, source="command line")
    check_clock(config.sim.realtime_factor)  # before the world is built
    try:
        chosen = scenario(config.sim.scenario)
    except InputError as err:
        where = "--scenario" if args.scenario is not None else f"{args.config}: sim.scenario"
        raise InputError(f"{where}: {err}") from err
    world = sim_world(args.world or config.world.footprints, config.world, args.target)
    # A re-run replaces the last run's daemon state and spool (DEVICES_DIRS): a daemon started
    # on the new robot.toml would resume the finished mission. Not while a simulator runs here.
    _refuse_if_running(args.output)
    out = output_dir(args.output, (), DEVICES_DIRS).resolve()  # absolute for children
    world_file = out / "world.geojson"
    write_atomic(world_file, json.dumps(world.to_geojson()) + "\n")
    # The daemon and the scorer read that file: the scene is built from it too, so that every
    # wall, building and occluder of the simulation is theirs to the last bit.
    read_back = config.world.model_copy(
        update={
            "origin_lat_deg": world.frame.origin_lat_deg,
            "origin_lon_deg": world.frame.origin_lon_deg,
        }
    )
    world = sim_world(world_file, read_back, world.target.ident)
    sim = config.sim
    from facadebot.world import facade_walls

    start = parse_start(args.start) if args.start else default_start(world, facade_walls(world))
    check_start(world, start)
    scene = build_scene(
        world,
        chosen,
        SceneParams.from_section(sim),
        keep_clear=(start[:2],),
    )
    simulator = Simulator(scene, config, out, start, chosen, world_file)

    def ready(devices: dict[str, object]) -> None:
        probes = probe_commands(devices)
        if args.json:
            print(
                json.dumps({"ready": True, "devices": devices, "probes": dict(probes)}), flush=True
            )
            return
        target = world.target
        print(
            f"facadebot sim devices: ready — {target.label}, scenario {chosen.name}, seed {sim.seed}\n"
            f"  manifest      {out / 'devices.json'}\n"
            f"  robot config  {out / 'robot.toml'}   (facadebot config check {out / 'robot.toml'})\n"
            f"  truth log     {out / 'truth.jsonl'}\n"
            f"  control       {out / 'control.sock'}   (JSON lines: "
            '{"fault": "gps_unplug"}, {"clear": "all"}, {"state": true})\n'
            "point each probe at its device:"
        )
        for name, command in probes:
            print(f"  {name:<7} {command}")
        clock = timebase.process()
        if not clock.real:
            env = " ".join(f"{k}={v}" for k, v in clock.environ().items())
            print(
                f"simulated time at {clock.scale:g}× real time: run the daemon on the same "
                f"clock:\n  {env} facadebot onboard --config {out / 'robot.toml'}"
            )
        print("Ctrl-C (or SIGTERM) stops the simulator.", flush=True)

    summary = run_until_signalled(simulator, ready)
    if args.json:
        print(json.dumps({"stopped": True, "summary": summary}), flush=True)
    else:
        print(
            f"stopped after {summary['t_s']:.1f} s: {summary['frames']} frames "
            f"({summary['render_ms']} ms each), {summary['driven_m']} m driven, "
            f"{summary['collisions']} collision(s)"
        )
    return EXIT_OK


def _register_mission(sub: Any) -> None:
    m = sub.add_parser(
        "mission",
        help="the whole mission in simulation: devices, router, worker and the onboard daemon",
        formatter_class=HelpFormatter,
        description="Start the simulator (facadebot sim devices), a zenoh router, the mosaic worker\n"
        "and the unmodified onboard daemon as separate processes; drive the scan until it is\n"
        "complete and every wall is mosaicked (acting on the scenario's harness events: the\n"
        "worker killed, the link down); stop them all; score the run against the truth and\n"
        "write OUT/mission.json, OUT/track.csv and OUT/report.html (open it in a browser).\n"
        "Every process's log is in OUT/logs.\n\n"
        "--speed X (or [sim] realtime_factor) runs simulated time X times faster than real time:\n"
        "the simulator and the daemon are started on the same scaled clock (FACADEBOT_TIME_SCALE),\n"
        "so the daemon's periods and timeouts all shrink together; what the machine cannot keep\n"
        "up with is counted in mission.json's clock (the factor achieved, physics steps dropped,\n"
        "camera frames skipped, each process's share of a core). --timeout is simulated seconds.\n\n"
        "Exit status: 0 when the scan completed, no capture was lost and at least --min-coverage\n"
        "of the coverable facade was captured (measured against the truth); 1 otherwise (the\n"
        "reasons on stderr, and as `failures` with --json; the run is scored and reported\n"
        "either way); 2 for bad input.",
        epilog="examples:\n  facadebot sim mission -o out/mission\n"
        "  facadebot sim mission --config config/sim.toml --scenario person -o out/mission\n"
        "  facadebot sim mission map.osm --target 29716669 -o out/draper --timeout 1200\n"
        "  facadebot sim mission -o out/fast --speed 2\n"
        "  facadebot sim mission -o out/m --gcs udpout:127.0.0.1:14550   # then: mavproxy.py "
        "--master=udpin:127.0.0.1:14550",
    )
    m.add_argument(
        "world", type=Path, nargs="?", help="footprint file (default: the sample campus)"
    )
    m.add_argument("-t", "--target", help="target building: OSM id, #index or name")
    m.add_argument("--config", type=Path, help="a sim config (sim.toml)")
    m.add_argument("--scenario", help=f"occluders and scheduled faults: {SCENARIO_NAMES}")
    m.add_argument("--seed", type=int, help="seeds textures, occluders and sensor noise")
    m.add_argument(
        "--start", metavar="X,Y,YAW", help="the truck's start (local metres, ENU degrees)"
    )
    m.add_argument(
        "--gcs",
        metavar="URL",
        help="the daemon's ground-station link (default: udpout:127.0.0.1:14550)",
    )
    m.add_argument(
        "--timeout",
        type=float,
        default=900.0,
        help="give up when the scan is not complete after this many (simulated) seconds",
    )
    m.add_argument(
        "--speed",
        type=float,
        metavar="X",
        help="simulated seconds per real second (default: [sim] realtime_factor, 1)",
    )
    m.add_argument(
        "--min-coverage",
        type=float,
        default=DEFAULT_MIN_COVERAGE,
        metavar="FRACTION",
        help="exit 1 when less of the coverable facade than this was captured, measured against "
        f"the truth (default {DEFAULT_MIN_COVERAGE:g}; 0: not checked)",
    )
    m.add_argument("-o", "--output", type=Path, required=True, help="output folder")
    m.add_argument("--json", action="store_true", help="print mission.json's summary as JSON")
    m.set_defaults(run=_mission)


def _refuse_if_running(folder: Path) -> None:
    """An input error (naming its pid) while a simulator holds ``folder``'s lock: what it
    uses there must not be removed under it."""
    if folder.is_dir():
        from facadebot.sim.devices import lock_folder

        with lock_folder(folder):
            pass


DEVICES_DIRS = ("state", "spool")
"""The daemon's folders that ``sim devices`` puts in OUT (robot.toml points there), removed
before it runs again."""

MISSION_FILES = (
    "mission.json",
    "report.html",
    "track.csv",
    "map.png",
    "wall_*.png",
    "robot.toml",
    "worker.toml",
)
MISSION_DIRS = ("sim", "store", "logs")
"""What ``sim mission`` writes in OUT (README), removed before it runs again."""
DEFAULT_MIN_COVERAGE = 0.95
"""``sim mission --min-coverage``: the issue's target for a nominal mission."""


def mission_failures(report: Mapping[str, Any], min_coverage: float) -> list[str]:
    """Why a scored mission did not succeed (empty: it did) — ``sim mission`` exits 1 on any:
    the scan not complete, a capture lost, or less of the facade covered than asked."""
    failures = []
    if report["outcome"] != "complete":
        failures.append(f"the mission ended {report['outcome']!r}, not 'complete'")
    lost = report["captures"]["lost"]
    if lost:
        failures.append(f"{lost} capture(s) lost")
    covered = report["coverage"]["overall"]
    if covered < min_coverage:
        failures.append(
            f"{100 * covered:.1f} % of the coverable facade captured, below --min-coverage "
            f"{100 * min_coverage:g} %"
        )
    return failures


def _mission(args: argparse.Namespace) -> int:
    import json
    import sys

    from facadebot.sim.mission import MissionOptions
    from facadebot.sim.report import score

    if not args.timeout > 0:
        raise InputError(f"--timeout must be positive (got {args.timeout})")
    if not 0.0 <= args.min_coverage <= 1.0:
        raise InputError(f"--min-coverage must be a fraction in [0, 1] (got {args.min_coverage})")
    # A re-run replaces the last mission in OUT: its daemon would otherwise resume that
    # mission's state (sim/state) and end at once, "complete", having driven nowhere. Not one
    # still running there (its simulator holds sim/sim.lock), nor for a typo: the inputs that
    # are cheap to check are checked first — the world and its target too (loaded here once
    # more, a second or so for a city's OSM file).
    from facadebot.config import SimConfig, load_config
    from facadebot.sim.site import parse_start, sim_world

    if args.world is not None and not args.world.is_file():
        raise InputError(f"{args.world}: no such footprint file")
    config = SimConfig() if args.config is None else load_config(args.config, "sim")
    assert isinstance(config, SimConfig)
    if args.scenario is not None:
        from facadebot.sim.scenarios import scenario

        scenario(args.scenario)
    if args.start is not None:
        parse_start(args.start)
    sim_world(args.world or config.world.footprints, config.world, args.target)
    _refuse_if_running(args.output / "sim")
    out = output_dir(args.output, MISSION_FILES, MISSION_DIRS).resolve()  # absolute for children
    options = MissionOptions(
        out,
        world=args.world,
        target=args.target,
        scenario=args.scenario,
        sim_config=args.config,
        start=args.start,
        seed=args.seed,
        gcs=args.gcs,
        timeout_s=args.timeout,
        speed=args.speed,
    )

    def progress(line: str) -> None:
        if not args.json:
            print(f"sim mission: {line}", file=sys.stderr, flush=True)

    run = run_mission_until_stopped(options, progress)
    progress(f"{run.outcome}; scoring against the truth")
    report = score(run)
    failures = mission_failures(report, args.min_coverage)
    if args.json:
        keys = ("outcome", "captures", "coverage", "walls", "path", "timings_s", "clock")
        print(json.dumps({**{k: report[k] for k in keys}, "failures": failures}, indent=1))
    else:
        cap, cov = report["captures"], report["coverage"]
        print(
            f"{report['outcome']}: {cap['taken']} captures taken, {cap['stored']} stored, "
            f"{cap['lost']} lost; {100 * cov['overall']:.1f} % of the coverable facade captured; "
            f"driven {report['path']['driven_m']:.0f} m; wrote {out}/report.html, "
            "mission.json, track.csv"
        )
        clock = report["clock"]
        if clock["realtime_factor"] != 1.0 or clock["steps_dropped"]:
            print(
                f"  clock: {clock['realtime_factor']:g}× asked, "
                f"{clock['realtime_factor_achieved']}× achieved; {clock['steps_dropped']} physics "
                f"steps dropped, {clock['frames_skipped']} camera frames skipped"
            )
        for w in report["walls"]:
            if w["psnr_db"] is not None:
                print(
                    f"  wall {w['id']}: mosaic {w['psnr_db']:.1f} dB, median "
                    f"{w['median_psnr_db']:.1f} dB against the truth ({w['frames']} frames)"
                )
    for failure in failures:
        print(f"sim mission: failed: {failure}", file=sys.stderr)
    return 1 if failures else EXIT_OK


def run_mission_until_stopped(options: Any, progress: Callable[[str], None]) -> Any:
    """``run_mission`` with SIGTERM taken as Ctrl-C: a service manager's stop (or ``kill``, or
    a background job, where SIGINT is ignored) stops the children and scores the run too —
    before, SIGTERM ended the harness at once and left the simulator, the worker and the
    daemon running on their own. Later signals are ignored while it stops them (``make``
    interrupted sends one of its own)."""
    from facadebot.sim.mission import run_mission

    def interrupt(_signum: int, _frame: object) -> None:
        # Once: a second signal (make passes its own on, a second Ctrl-C) must not cut the
        # stopping of the children short and leave them running.
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, interrupt), signal.signal(signal.SIGINT, interrupt)
    try:
        return run_mission(options, progress)
    finally:
        signal.signal(signal.SIGTERM, previous[0])
        signal.signal(signal.SIGINT, previous[1])
