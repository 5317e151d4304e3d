"""The systemd units in systemd/ pass `systemd-analyze verify` and keep their hardening.

`systemd-analyze verify` returns 0 on unknown keys and bad values ("Unknown key …, ignoring"),
so its output is checked too. The unit's ExecStart names the installed path
(/opt/facadebot/venv/bin/facadebot), which does not exist here: the check runs on a copy
whose ExecStart points at this checkout's own `facadebot`, the rest unchanged.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

UNITS = sorted((Path(__file__).parent.parent / "systemd").glob("*.service"))
FACADEBOT = Path(sys.executable).with_name("facadebot")


def settings(unit: Path) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in unit.read_text().splitlines():
        if "=" in line and not line.lstrip().startswith(("#", ";", "[")):
            key, value = line.split("=", 1)
            out.setdefault(key.strip(), []).append(value.strip())
    return out


@pytest.mark.parametrize("unit", UNITS, ids=[u.name for u in UNITS])
def test_the_unit_verifies_without_warnings(unit: Path, tmp_path: Path) -> None:
    analyze = shutil.which("systemd-analyze")
    if analyze is None:
        pytest.skip("systemd-analyze is not installed")
    copy = tmp_path / unit.name
    text = re.sub(r"ExecStart=\S+", f"ExecStart={FACADEBOT}", unit.read_text())
    copy.write_text(text)
    result = subprocess.run(
        [analyze, "verify", str(copy)], capture_output=True, text=True, cwd=tmp_path, check=False
    )
    noise = result.stdout + result.stderr
    assert result.returncode == 0, noise
    assert not re.search(r"Unknown (key|section)|ignoring|Failed to parse", noise), noise


@pytest.mark.parametrize("unit", UNITS, ids=[u.name for u in UNITS])
def test_the_unit_is_a_hardened_notify_service(unit: Path) -> None:
    s = settings(unit)
    assert s["Type"] == ["notify"]
    assert s["Restart"] == ["on-failure"]
    assert "WatchdogSec" in s
    assert s["NoNewPrivileges"] == ["yes"]
    assert s["ProtectSystem"] == ["strict"]
    assert s["CapabilityBoundingSet"] == [""]
    assert "StateDirectory" in s
    assert s["ExecStart"][0].startswith("/opt/facadebot/venv/bin/facadebot ")


def test_the_onboard_unit_keeps_the_devices_and_sockets_a_robot_needs() -> None:
    s = settings(Path(__file__).parent.parent / "systemd" / "facadebot-onboard.service")
    assert "PrivateDevices" not in s  # it would hide /dev/ttyUSB*, /dev/ttyACM*
    assert "PrivateNetwork" not in s  # it would leave only lo: no ground station, no CAN
    assert {"char-ttyUSB rw", "char-ttyACM rw"} <= set(s["DeviceAllow"])
    assert {"AF_CAN", "AF_NETLINK", "AF_INET"} <= set(s["RestrictAddressFamilies"][0].split())
    assert s["SupplementaryGroups"] == ["dialout"]
