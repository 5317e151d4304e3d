"""The worker's systemd unit: what it must say, and ``systemd-analyze verify`` finds nothing in
it — judged by its output as well as its exit code, since a mistyped key only prints
"Unknown key … ignoring" and still exits 0 (research/system.md)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from .stream_helpers import ROOT

UNIT = ROOT / "systemd" / "facadebot-worker.service"
INSTALLED = "/opt/facadebot/venv/bin/facadebot"
PROBLEMS = (
    "Unknown key",
    "Unknown section",
    "Failed to parse",
    "Invalid",
    "not executable",
    "ignoring",
)


def directives(text: str) -> dict[str, list[str]]:
    found: dict[str, list[str]] = {}
    for line in text.splitlines():
        if "=" in line and not line.lstrip().startswith(("#", "[")):
            key, value = line.split("=", 1)
            found.setdefault(key.strip(), []).append(value.strip())
    return found


def test_the_unit_is_a_hardened_notify_service_with_a_watchdog_and_a_state_directory() -> None:
    d = directives(UNIT.read_text())
    assert d["Type"] == ["notify"]
    assert d["NotifyAccess"] == ["main"]
    assert d["Restart"] == ["on-failure"]
    assert d["StateDirectory"] == ["facadebot"]
    assert float(d["WatchdogSec"][0]) > 0
    assert d["ExecStart"][0].startswith(f"{INSTALLED} worker --config /etc/facadebot/worker.toml")
    for key in (
        "NoNewPrivileges",
        "ProtectSystem",
        "PrivateTmp",
        "ProtectHome",
        "RestrictNamespaces",
    ):
        assert key in d
    assert "PrivateNetwork" not in d  # the worker serves robots over the network
    assert "AF_INET" in d["RestrictAddressFamilies"][0]


def verify(unit: Path) -> tuple[int, str]:
    done = subprocess.run(
        ["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60
    )
    return done.returncode, done.stdout + done.stderr


@pytest.fixture
def analyze() -> None:
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed here: the unit cannot be verified")


@pytest.mark.usefixtures("analyze")
def test_systemd_analyze_verify_finds_nothing_in_the_unit(tmp_path: Path) -> None:
    # Verified with ExecStart pointing at this checkout's facadebot (verify checks that the
    # executable exists; the installed path exists only on a deployed worker).
    facadebot = Path(sys.executable).with_name("facadebot")
    unit = tmp_path / UNIT.name
    unit.write_text(UNIT.read_text().replace(INSTALLED, str(facadebot)))
    code, output = verify(unit)
    assert code == 0, output
    assert not [p for p in PROBLEMS if p in output], output


@pytest.mark.usefixtures("analyze")
def test_the_verify_check_would_catch_a_typo_that_exits_0(tmp_path: Path) -> None:
    facadebot = Path(sys.executable).with_name("facadebot")
    unit = tmp_path / UNIT.name
    text = UNIT.read_text().replace(INSTALLED, str(facadebot)).replace("Restart=", "Restrat=")
    unit.write_text(text)
    code, output = verify(unit)
    assert "Unknown key" in output
    assert code == 0  # exactly why the output is checked
