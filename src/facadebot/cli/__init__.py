"""The ``facadebot`` command.

Exit codes: 0 success, 1 failure, 2 bad input or config (the message names the input and the
problem). Every command has ``--help`` with an example; info commands take ``--json``.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence

from facadebot import __version__, timebase
from facadebot.errors import FacadebotError, InputError
from facadebot.log import native_stderr_to_log, setup_logging

from . import (
    capture_cmd,
    config_cmd,
    ekf_cmd,
    gcs_cmd,
    mosaic_cmd,
    onboard_cmd,
    plan_cmd,
    probe_cmd,
    sim_cmd,
    worker_cmd,
    world_cmd,
)
from .common import EXIT_FAILURE, EXIT_INPUT, EXIT_OK, HelpFormatter, Parser

log = logging.getLogger("facadebot")

EPILOG = """\
examples:
  facadebot world sample -o campus.geojson
  facadebot world info campus.geojson --target "Hall A"
  facadebot world show map.osm --target 29716669 -o world.png
  facadebot plan campus.geojson --target "Hall A" -o out/plan
  facadebot config check config/robot.toml

exit codes: 0 ok, 1 failure, 2 bad input or config
log levels: -q errors only; (default) warnings; -v what each stage did; -vv our debug lines;
  -vvv other libraries' debug lines too
"""


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="facadebot",
        description="Plan facade scans, drive the robot, and build facade mosaics.",
        epilog=EPILOG,
        formatter_class=HelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"facadebot {__version__}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="count",
        default=0,
        help="more log output: -v each stage, -vv debug, -vvv other libraries' debug too",
    )
    parser.add_argument("-q", "--quiet", action="store_true", help="only errors; no progress bars")
    parser.add_argument("--log-json", action="store_true", help="log as JSON lines on stderr")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    config_cmd.register(commands)
    world_cmd.register(commands)
    plan_cmd.register(commands)
    ekf_cmd.register(commands)
    mosaic_cmd.register(commands)
    sim_cmd.register(commands)
    probe_cmd.register(commands)
    onboard_cmd.register(commands)
    gcs_cmd.register(commands)
    capture_cmd.register(commands)
    worker_cmd.register(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    with native_stderr_to_log():
        setup_logging(
            log_level(args.quiet, args.verbose),
            json_lines=args.log_json,
            third_party_level=logging.DEBUG if args.verbose > 2 else logging.WARNING,
        )
        return _run(args)


def log_level(quiet: bool, verbose: int) -> int:
    """The level of our own loggers for ``-q`` / ``-v`` / ``-vv``."""
    if quiet:
        return logging.ERROR
    return {0: logging.WARNING, 1: logging.INFO}.get(verbose, logging.DEBUG)


def _run(args: argparse.Namespace) -> int:
    try:
        timebase.process()  # a bad FACADEBOT_TIME_SCALE is refused here, before anything runs
        code: int = args.run(args)
        return code
    except InputError as err:
        _fail(args, "error", err, EXIT_INPUT)
        return EXIT_INPUT
    except FacadebotError as err:
        _fail(args, "failed", err, EXIT_FAILURE)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:  # `facadebot world info … | head`
        return EXIT_OK


def _fail(args: argparse.Namespace, kind: str, err: Exception, code: int) -> None:
    """The one line a failure ends with: text, or with ``--log-json`` a JSON record too, so
    that every line on stderr parses."""
    if args.log_json:
        log.error("%s", err, extra={"exit_code": code})
    else:
        print(f"facadebot: {kind}: {err}", file=sys.stderr)


__all__ = ["build_parser", "log_level", "main"]
