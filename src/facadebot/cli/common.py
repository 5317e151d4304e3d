"""Pieces every sub-command shares: the parser, exit codes, help formatting, progress on a
terminal, and the rules for output files and folders."""

from __future__ import annotations

import argparse
import json
import logging
import re
import shutil
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NoReturn

from facadebot.errors import InputError

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_INPUT = 2

log = logging.getLogger("facadebot.cli")

NUMBERS = re.compile(
    r"^-(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?:,\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)*$"
)
"""A value that starts with a minus sign: a number or comma-separated numbers (``-40,-60``)."""


class Parser(argparse.ArgumentParser):
    """argparse with two changes every facadebot command gets (sub-parsers are made of the
    same class):

    - a value that is a negative number *list* (``--start -40,-60``, ``--origin -33.9,151.2``)
      is a value, not an unknown option: argparse itself recognises single negative numbers
      only, and no facadebot option looks like a number;
    - a usage error is one line (the error and where to find help), not the whole usage.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NUMBERS

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """Keep the examples' line breaks and show defaults — those that say something: not for
    required options, flags (off unless given) or options with no default."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.required or action.default in (None, False) or action.nargs == 0:
            return action.help
        return super()._get_help_string(action)


def print_json(obj: Any) -> None:
    json.dump(obj, sys.stdout, indent=2, default=str)
    sys.stdout.write("\n")


def table(rows: list[list[str]], header: list[str], right: set[int] | None = None) -> str:
    """A plain text table for a terminal (columns padded to their widest cell); columns in
    ``right`` are right-aligned."""
    right = right or set()
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.rjust(w) if i in right else c.ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    return "\n".join([line(header), line(["-" * w for w in widths]), *map(line, rows)])


def output_dir(path: Path, owned: Iterable[str] = (), owned_dirs: Iterable[str] = ()) -> Path:
    """Create the output folder ``path`` (and parents), and remove the files in it that the
    command owns (``owned``: glob patterns relative to it, e.g. ``goodness_*.png``) and its
    folders (``owned_dirs``: names, removed with everything in them), so that a re-run never
    leaves the last run's files beside the new ones. Anything else there is left alone. A
    clear input error if the folder cannot be made or cleared."""
    if path.exists() and not path.is_dir():
        raise InputError(f"{path}: is a file; the output must be a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        for pattern in owned:
            for old in path.glob(pattern):
                if old.is_file() or old.is_symlink():
                    old.unlink()
        for name in owned_dirs:
            folder = path / name
            if folder.is_symlink() or folder.is_file():
                folder.unlink()
            elif folder.is_dir():
                shutil.rmtree(folder)
    except OSError as err:
        raise InputError(f"{path}: cannot create or clear the output folder: {err}") from err
    return path


def output_file(path: Path, suffixes: tuple[str, ...], what: str) -> Path:
    """Check an output file name before any work: it has one of ``suffixes`` (the format the
    command writes) and is not a folder; its folder is created."""
    if path.is_dir():
        raise InputError(
            f"{path}: is a folder; give a file name, e.g. {path / ('out' + suffixes[0])}"
        )
    if path.suffix.lower() not in suffixes:
        raise InputError(
            f"{path}: {what} is written as {' or '.join(suffixes)}; give a name ending in "
            f"{suffixes[0]}"
        )
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(f"{path}: cannot create its folder: {err.strerror or err}") from err
    return path


class StageProgress:
    """Progress of a long job on stderr — its stage and how far the stage is — while stderr is
    a terminal and the output is not ``--json``; silent otherwise. Each finished stage is also
    logged at INFO (``-v``) with its time.

    A context manager; inside, call it as the library's ``progress(stage, done, total)``
    callback. A stage that ends in an exception is not logged as done.
    """

    def __init__(self, job: str, *, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.job = job
        self.bar = tqdm(
            total=1,
            desc=job,
            file=sys.stderr,
            disable=None if enabled else True,  # None: only on a terminal
            leave=False,
            bar_format="{desc:>24} |{bar}| {n_fmt}/{total_fmt} {elapsed}",
        )
        self.stage = ""
        self.t0 = time.perf_counter()

    def __call__(self, stage: str, done: int, total: int) -> None:
        if stage != self.stage:
            self._finished()
            self.stage = stage
            self.t0 = time.perf_counter()
            self.bar.set_description_str(f"{self.job}: {stage}", refresh=False)
        self.bar.total, self.bar.n = max(total, 1), min(done, max(total, 1))
        self.bar.refresh()

    def _finished(self) -> None:
        if self.stage:
            log.info("%s: %s done in %.2f s", self.job, self.stage, time.perf_counter() - self.t0)

    def __enter__(self) -> StageProgress:
        return self

    def __exit__(self, kind: type[BaseException] | None, *_: object) -> None:
        if kind is None:
            self._finished()
        self.stage = ""
        self.bar.close()


def shows_progress(args: argparse.Namespace) -> bool:
    """Progress bars only for a person: not with ``--json`` or ``-q``."""
    return not getattr(args, "json", False) and not getattr(args, "quiet", False)
