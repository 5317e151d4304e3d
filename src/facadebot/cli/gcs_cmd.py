"""``facadebot gcs``: the ground-station link's tools.

- ``facadebot gcs keygen -o KEY``: a new MAVLink 2 signing passphrase file (mode 0600) for
  ``[gcs] signing_key``; the same passphrase goes into MAVProxy (``signing key …``) and
  QGroundControl.
- ``facadebot gcs params``: the parameter table a ground station sees (``--json``).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from facadebot.runtime.gcs_params import PARAMS
from facadebot.runtime.gcs_signing import make_key_file

from .common import EXIT_OK, HelpFormatter, print_json, table

EPILOG = """\
examples:
  facadebot gcs keygen -o /etc/facadebot/gcs.key
  facadebot gcs keygen -o gcs.key --force      # replace: every GCS needs the new one
  facadebot gcs params --json

then in robot.toml:  [gcs] signing_key = "/etc/facadebot/gcs.key"
and in MAVProxy:     signing key <the file's one line>
"""


def register(commands: Any) -> None:
    gcs = commands.add_parser(
        "gcs",
        help="ground-station link tools: signing keys, the parameter table",
        formatter_class=HelpFormatter,
        description="Tools of the MAVLink ground-station link (README 'Ground station').",
        epilog=EPILOG,
    )
    sub = gcs.add_subparsers(dest="gcs_command", metavar="COMMAND", required=True)
    keygen = sub.add_parser(
        "keygen",
        help="write a new signing passphrase file (mode 0600)",
        formatter_class=HelpFormatter,
        description="Write 32 random bytes as a 64-character hex passphrase, mode 0600. The "
        "signing key is its SHA-256, as MAVProxy and QGroundControl derive it.",
        epilog=EPILOG,
    )
    keygen.add_argument("-o", "--output", type=Path, required=True, help="key file to write")
    keygen.add_argument("--force", action="store_true", help="replace an existing key file")
    keygen.set_defaults(run=_keygen)
    params = sub.add_parser(
        "params",
        help="print the MAVLink parameters and the robot.toml keys they change",
        formatter_class=HelpFormatter,
        epilog=EPILOG,
    )
    params.add_argument("--json", action="store_true", help="as JSON")
    params.set_defaults(run=_params)


def _keygen(args: argparse.Namespace) -> int:
    make_key_file(args.output, force=args.force)
    print(f"wrote {args.output} (mode 0600); keep it secret, give it to each ground station")
    return EXIT_OK


def _params(args: argparse.Namespace) -> int:
    if args.json:
        print_json(
            [
                {
                    "name": p.name,
                    "key": p.key,
                    "type": p.kind,
                    "unit": p.unit,
                    "description": p.description,
                    **({"values": {str(k): v for k, v in p.choices.items()}} if p.choices else {}),
                }
                for p in PARAMS
            ]
        )
        return EXIT_OK
    rows = [[p.name, p.key, p.kind, p.unit, p.description] for p in PARAMS]
    print(table(rows, ["parameter", "robot.toml key", "type", "unit", "meaning"]))
    return EXIT_OK
