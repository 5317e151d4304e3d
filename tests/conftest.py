"""Shared fixtures.

Real recorded data lives outside the repository and is found through ``FACADEBOT_DATA``.
Tests that need it skip, saying why, where it is absent; under CI (``CI`` set) a missing
folder is a failure instead, so CI can never pass by skipping the real-data tests.

The whole run must send nothing off this machine: :mod:`tests.host_traffic` reads the
interfaces' transmit counters when the session starts and ends, and fails the run when they
grew (beyond the kernel's IGMP reports for the test multicast groups).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import settings

from facadebot.cli import main

from .host_traffic import HostTrafficGuard

# Deterministic property tests: the same examples on every run and machine (no example
# database carried between runs), so CI cannot fail on an example a developer never saw.
settings.register_profile("facadebot", derandomize=True, database=None)
settings.load_profile("facadebot")


_traffic = HostTrafficGuard()


def pytest_sessionstart(session: pytest.Session) -> None:
    _traffic.begin()


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    problem = _traffic.end()
    if problem is not None:
        reporter = session.config.pluginmanager.get_plugin("terminalreporter")
        if reporter is not None:
            reporter.write_line(f"FAILED host traffic guard: {problem}", red=True, bold=True)
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


def _data_root() -> Path | None:
    value = os.environ.get("FACADEBOT_DATA")
    return Path(value) if value else None


def require_data(*parts: str) -> Path:
    """The path ``FACADEBOT_DATA/parts…``; skip (or, in CI, fail) when it is not there."""
    root = _data_root()
    path = root.joinpath(*parts) if root else None
    if path is not None and path.exists():
        return path
    reason = (
        f"real data {'/'.join(parts)} not found: set FACADEBOT_DATA to the shared data "
        f"folder (now {os.environ.get('FACADEBOT_DATA', 'unset')!r})"
    )
    if os.environ.get("CI"):
        pytest.fail(f"in CI no real-data test may skip: {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def footprints_dir() -> Path:
    return require_data("footprints")


@pytest.fixture(scope="session")
def mit_osm(footprints_dir: Path) -> Path:
    return footprints_dir / "mit_kendall_tech_square.osm"


@pytest.fixture(scope="session")
def bavaria_osm(footprints_dir: Path) -> Path:
    return footprints_dir / "osmnx_planet_10.068_48.135_10.071_48.137.osm"


@dataclass
class CliResult:
    code: int
    out: str
    err: str


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Callable[..., CliResult]:
    """Run ``facadebot ARGS…`` in-process; returns the exit code and captured output."""

    def run(*args: str | Path) -> CliResult:
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:  # argparse's own --help and usage errors
            code = int(exc.code or 0)
        captured = capsys.readouterr()
        return CliResult(code, captured.out, captured.err)

    return run
