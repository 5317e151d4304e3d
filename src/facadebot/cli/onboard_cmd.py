"""``facadebot onboard``: the onboard daemon (runs on the robot, usually under systemd)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path
from typing import Any

from facadebot import timebase
from facadebot.config import load_config
from facadebot.config.schema import RobotConfig
from facadebot.errors import InputError
from facadebot.log import setup_logging

from .common import HelpFormatter

log = logging.getLogger(__name__)


def register(commands: Any) -> None:
    p = commands.add_parser(
        "onboard",
        help="run the onboard daemon: drive, capture and stream a building's facades",
        formatter_class=HelpFormatter,
        description="Start the drivers, fuse GPS and orientation into a pose, choose guards with "
        "the planner, drive there, aim the PTZ camera at each wall span, capture into the spool "
        "and stream it to the workers; hold whenever an input or limit fails. Runs until SIGTERM "
        "or SIGINT (neutral sent, PTZ stopped, exit 0); a failed critical task exits 1.",
        epilog="examples:\n"
        "  facadebot onboard --config /etc/facadebot/robot.toml\n"
        "  facadebot sim devices -o out/sim &   # simulated devices, then:\n"
        "  facadebot onboard --config out/sim/robot.toml\n\n"
        "exit codes: 0 stopped by a signal, 1 a critical task failed, 2 bad config\n\n"
        "FACADEBOT_TIME_SCALE (simulation only; unset on a robot): simulated seconds per real "
        "second,\nset by facadebot sim mission --speed for the daemon and the simulator alike",
    )
    p.add_argument("--config", type=Path, required=True, help="the robot config (robot.toml)")
    p.set_defaults(run=_onboard)


def _onboard(args: argparse.Namespace) -> int:
    from facadebot.runtime.main import run_onboard

    config = load_config(args.config, kind="robot")
    if not isinstance(config, RobotConfig):
        raise InputError(f"{args.config}: not a robot config")
    if args.verbose == 0 and not args.quiet:  # the config's level unless a flag chose one
        setup_logging(
            getattr(logging, config.logging.level.upper()),
            json_lines=args.log_json or config.logging.json_lines,
        )
    clock = timebase.process()
    if not clock.real:  # a simulation's harness asked for it; never on a robot
        log.warning(
            "simulated time: %g× real time (%s); every period and timeout runs that much faster",
            clock.scale,
            timebase.ENV_SCALE,
        )
    # The stock asyncio loop at scale 1 (on the robot); a ScaledEventLoop otherwise.
    return clock.run(run_onboard(config))
