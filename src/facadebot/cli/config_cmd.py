"""``facadebot config``: check config files and show their effective values."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from facadebot.config import KINDS, dump_toml, kind_of, load_config
from facadebot.errors import ConfigError

from .common import EXIT_INPUT, EXIT_OK, HelpFormatter, print_json


def register(commands: Any) -> None:
    config = commands.add_parser(
        "config",
        help="check and show config files",
        formatter_class=HelpFormatter,
        description="Validate facadebot config files (TOML) against their schema.",
        epilog="examples:\n  facadebot config check config/robot.toml\n"
        "  facadebot config show config/sim.toml\n"
        "  facadebot config check my-robot.toml --kind robot --json\n"
        "  facadebot config schema worker",
    )
    sub = config.add_subparsers(dest="config_command", metavar="SUBCOMMAND", required=True)
    kinds = ", ".join(KINDS)

    check = sub.add_parser(
        "check",
        help="validate a config file",
        formatter_class=HelpFormatter,
        description="Validate FILE; print every problem as '<file>: <key>: <problem>' and exit 2 "
        "if there is any.",
        epilog="example:\n  facadebot config check config/robot.toml",
    )
    check.add_argument("file", type=Path, help="config file (TOML)")
    check.add_argument(
        "--kind", choices=list(KINDS), help=f"schema to use ({kinds}); default: from the file name"
    )
    check.add_argument("--json", action="store_true", help="machine-readable result")
    check.set_defaults(run=_check)

    show = sub.add_parser(
        "show",
        help="print the effective config, defaults filled in",
        formatter_class=HelpFormatter,
        description="Print FILE's effective config as TOML (or JSON): every key, defaults filled "
        "in, relative paths resolved against the file's folder.",
        epilog="example:\n  facadebot config show config/sim.toml > effective.toml",
    )
    show.add_argument("file", type=Path, help="config file (TOML)")
    show.add_argument(
        "--kind", choices=list(KINDS), help=f"schema to use ({kinds}); default: from the file name"
    )
    show.add_argument("--json", action="store_true", help="print JSON instead of TOML")
    show.set_defaults(run=_show)

    schema = sub.add_parser(
        "schema",
        help="print the JSON schema of a config kind",
        formatter_class=HelpFormatter,
        description="Print the JSON schema of a config kind (for editors and reviewers).",
        epilog="example:\n  facadebot config schema robot > robot.schema.json",
    )
    schema.add_argument("kind", choices=list(KINDS), help="which config: " + ", ".join(KINDS))
    schema.set_defaults(run=_schema)


def _check(args: argparse.Namespace) -> int:
    try:
        kind = args.kind or kind_of(args.file)
        load_config(args.file, kind)
    except ConfigError as err:
        if args.json:
            print_json(
                {"file": str(args.file), "kind": args.kind, "ok": False, "problems": err.problems}
            )
            return EXIT_INPUT
        raise
    if args.json:
        print_json({"file": str(args.file), "kind": kind, "ok": True, "problems": []})
    else:
        print(f"{args.file}: ok ({kind} config)")
    return EXIT_OK


def _show(args: argparse.Namespace) -> int:
    config = load_config(args.file, args.kind)
    if args.json:
        print_json(config.model_dump(mode="json"))
    else:
        kind = args.kind or kind_of(args.file)
        print(f"# effective {kind} config of {args.file}\n")
        print(dump_toml(config), end="")
    return EXIT_OK


def _schema(args: argparse.Namespace) -> int:
    print(json.dumps(KINDS[args.kind].model_json_schema(), indent=2))
    return EXIT_OK
