"""The ``facadebot`` command.

Exit codes: 0 success, 1 failure, 2 bad input or config (the message names the input and the
problem). Every command has ``--help`` with an example; info commands take ``--json``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from facadebot import __version__
from facadebot.errors import FacadebotError, InputError
from facadebot.log import setup_logging

from . import (
    capture_cmd,
    config_cmd,
    ekf_cmd,
    mosaic_cmd,
    plan_cmd,
    probe_cmd,
    sim_cmd,
    worker_cmd,
    world_cmd,
)
from .common import EXIT_FAILURE, EXIT_INPUT, EXIT_OK, HelpFormatter

log = logging.getLogger("facadebot")

EPILOG = """\
examples:
  facadebot world sample -o campus.geojson
  facadebot world info campus.geojson --target "Hall A"
  facadebot world show map.osm --target 29716669 -o world.png
  facadebot plan campus.geojson --target "Hall A" -o out/plan
  facadebot config check config/robot.toml

exit codes: 0 ok, 1 failure, 2 bad input or config
"""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="facadebot",
        description="Plan facade scans, drive the robot, and build facade mosaics.",
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"facadebot {__version__}")
    parser.add_argument(
        "-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)"
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    parser.add_argument("--log-json", action="store_true", help="log as JSON lines on stderr")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    config_cmd.register(commands)
    world_cmd.register(commands)
    plan_cmd.register(commands)
    ekf_cmd.register(commands)
    mosaic_cmd.register(commands)
    sim_cmd.register(commands)
    probe_cmd.register(commands)
    capture_cmd.register(commands)
    worker_cmd.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = (
        logging.WARNING
        if args.quiet
        else (
            logging.DEBUG if args.verbose > 1 else logging.INFO if args.verbose else logging.WARNING
        )
    )
    setup_logging(level, json_lines=args.log_json)
    try:
        code: int = args.run(args)
        return code
    except InputError as err:
        print(f"facadebot: error: {err}", file=sys.stderr)
        return EXIT_INPUT
    except FacadebotError as err:
        print(f"facadebot: failed: {err}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `facadebot world info … | head`
        return EXIT_OK


__all__ = ["build_parser", "main"]
