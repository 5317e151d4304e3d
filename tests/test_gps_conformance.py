"""GPS conformance against gpsd: every gpsd regression log replayed through a real pty into the
production GPS driver; the fixes it publishes (time, lat, lon, mode — as ``probe gps --json``
prints them) must equal gpsd's TPV reports in the log's ``.chk``.

The comparison (gpsd reports a TPV after every sentence, we one fix per epoch):

- every time at which gpsd reports a position (mode ≥ 2) — taking gpsd's last positioned TPV
  of that time — we report a fix at that time, with lat and lon equal to 1e-7° and the same
  mode;
- where gpsd reports only "no fix" for a time, we report no position for it;
- we report no position at a time gpsd does not, except the epochs listed in ``EXTRA`` with
  the reason (each checked to be exactly those).

Two logs come without a ``.chk`` (gpsd publishes no reference output for them):
``ublox-neo-m9n-nmea.log`` and ``bundg_zeus_9.log``. Their fixes through the pty are compared
field by field (time, lat, lon, altitude, satellites, HDOP, speed, course) with an
independent decode: pynmea2 sentence by sentence, epochs merged the obvious way
(:func:`tests.reference.pynmea2_epochs`).

The SiRF-binary captures (bu303-*) carry a 10-bit GPS week: the replay gives the driver the
capture date from the log's ``# Date:`` header as the week reference (on the robot it is the
system clock).
"""

from __future__ import annotations

import asyncio
import calendar
import datetime as dt
import json
import os
import re
from pathlib import Path
from typing import Any

import pytest

from facadebot.cli.probe_cmd import fix_json
from facadebot.drivers.gps import GpsDriver, ReceiverDecoder
from facadebot.drivers.mock.pty_device import PtyDevice

from .conftest import require_data
from .reference import pynmea2_epochs

EXTRA = {
    "garmin48.log": {
        # The Garmin's GLL carries the time of the *next* second (the log's header says so);
        # gpsd folds the RMC/GGA epoch at each even second into the GLL's and reports none
        # for it. We report both epochs: the even-second fixes are the receiver's own.
        f"2001-06-06T22:53:{s:02d}.000Z"
        for s in (10, 12, 14, 16, 18, 34)
    },
    "ublox-lea-4h.log": {
        # The log stops before this epoch's ZDA (the receiver's cycle ender): gpsd never
        # reports it; our driver publishes it when the port goes quiet.
        "2006-08-10T03:15:18.000Z"
    },
    "ublox-neo-m8n.log": {
        # UBX-NAV-PVT: gpsd reports no TPV for the capture's first solution and its last one.
        "2017-07-19T08:50:00.800Z",
        "2017-07-19T08:50:05.400Z",
    },
}


def capture_date(path: Path) -> float | None:
    """The ``# Date: YYYY-MM-DD`` of a gpsd log's header, as UTC seconds (noon)."""
    found = re.search(rb"^# Date: (\d{4})-(\d\d)-(\d\d)", path.read_bytes(), re.MULTILINE)
    if found is None:
        return None
    y, m, d = (int(v) for v in found.groups())
    return float(calendar.timegm((y, m, d, 12, 0, 0)))


def log_bytes(path: Path) -> bytes:
    lines = path.read_bytes().splitlines(keepends=True)
    return b"".join(line for line in lines if not line.startswith(b"#"))


def gpsd_reports(chk: Path) -> tuple[dict[str, dict[str, Any]], set[str]]:
    positioned: dict[str, dict[str, Any]] = {}
    nofix: set[str] = set()
    for line in chk.read_text().splitlines():
        if not line.startswith('{"class":"TPV"'):
            continue
        tpv = json.loads(line)
        if "time" not in tpv:
            continue
        if tpv.get("mode", 0) >= 2 and "lat" in tpv:
            positioned[tpv["time"]] = tpv
        else:
            nofix.add(tpv["time"])
    return positioned, nofix - set(positioned)


async def write_all(device: PtyDevice, data: bytes) -> None:
    """Write through the pty as fast as the driver reads (waits on the master's writability)."""
    loop = asyncio.get_running_loop()
    assert device.master is not None
    view = memoryview(data)
    while view:
        try:
            n = os.write(device.master, view[:1024])
        except BlockingIOError:
            ready = loop.create_future()
            loop.add_writer(device.master, ready.set_result, None)
            try:
                await ready
            finally:
                loop.remove_writer(device.master)
            continue
        view = view[n:]


async def replay(path: Path, tmp: Path, expected: int) -> list[dict[str, Any]]:
    device = PtyDevice(tmp / path.name.replace(".", "_"))
    driver = GpsDriver(
        str(device.path),
        9600,
        queue_size=4096,
        epoch_gap_s=0.5,
        week_reference_utc_s=capture_date(path),
    )
    out: list[dict[str, Any]] = []
    try:
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            task = tg.create_task(driver.run(started))
            async with asyncio.timeout(10):
                await started.wait()
            writer = tg.create_task(write_all(device, log_bytes(path)))
            try:
                async with asyncio.timeout(20):
                    while len(out) < expected:
                        out.append(fix_json(await driver.queue.get()))
                    await writer
            finally:
                task.cancel()
                writer.cancel()
    finally:
        device.close()
    return out


def test_every_log_matches_gpsd_through_a_pty(tmp_path: Path) -> None:
    folder = require_data("logs", "nmea")
    logs = sorted(folder.glob("*.log"))
    assert len(logs) >= 13
    expected: dict[str, int] = {}
    for path in logs:
        decoder = ReceiverDecoder(week_reference_utc_s=capture_date(path))
        expected[path.name] = len(decoder.feed(log_bytes(path), 0)) + len(decoder.flush())

    async def main() -> list[list[dict[str, Any]]]:
        return list(await asyncio.gather(*(replay(p, tmp_path, expected[p.name]) for p in logs)))

    results = dict(zip([p.name for p in logs], asyncio.run(main()), strict=True))
    report = []
    for path in logs:
        ours = results[path.name]
        assert len(ours) == expected[path.name]
        positions = {f["time"]: f for f in ours if f["time"] and f["mode"] >= 2}
        chk = path.with_name(path.name + ".chk")
        if not chk.exists():
            report.append(f"{path.name}: {len(positions)} fixes, no .chk")
            continue
        gpsd, nofix = gpsd_reports(chk)
        for when, tpv in gpsd.items():
            assert when in positions, f"{path.name}: gpsd reports a fix at {when}, we do not"
            ours_fix = positions[when]
            assert ours_fix["mode"] == tpv["mode"], f"{path.name} {when}: mode"
            assert ours_fix["lat"] == pytest.approx(tpv["lat"], abs=1e-7), f"{path.name} {when}"
            assert ours_fix["lon"] == pytest.approx(tpv["lon"], abs=1e-7), f"{path.name} {when}"
        assert not (nofix & set(positions)), f"{path.name}: a position where gpsd has none"
        assert set(positions) - set(gpsd) == EXTRA.get(path.name, set()), path.name
        report.append(f"{path.name}: {len(gpsd)} gpsd fixes matched")
    assert len(report) == len(logs)


def test_bad_checksums_are_counted_once_against_an_independent_scan() -> None:
    """firefly-II's log has sentences with wrong checksums: the decoder's counts equal a plain
    XOR over each line (each bad sentence one reject; they were once counted twice)."""
    log = require_data("logs", "nmea", "firefly-II.log")
    good = bad = 0
    for line in log_bytes(log).splitlines():
        body, star, given = line.strip()[1:].rpartition(b"*")
        assert line.startswith(b"$"), line  # this log has only complete sentences
        assert star, line
        xor = 0
        for byte in body:
            xor ^= byte
        good += xor == int(given, 16)
        bad += xor != int(given, 16)
    dec = ReceiverDecoder()
    dec.feed(log_bytes(log), 0)
    dec.flush()
    assert (good, bad) == (46, 23)
    assert dec.take_counts() == (good, bad)


def _iso(utc_s: float | None) -> str | None:
    if utc_s is None:
        return None
    when = dt.datetime.fromtimestamp(utc_s, dt.UTC)
    return when.isoformat(timespec="milliseconds").replace("+00:00", "Z")


@pytest.mark.parametrize(
    "name",
    [
        "ublox-neo-m9n-nmea.log",
        "bundg_zeus_9.log",
    ],
)
def test_logs_without_gpsd_reports_match_pynmea2(name: str, tmp_path: Path) -> None:
    path = require_data("logs", "nmea", name)
    reference = pynmea2_epochs(log_bytes(path))
    assert len(reference) > 50
    ours = asyncio.run(replay(path, tmp_path, len(reference)))
    assert len(ours) == len(reference)
    for k, (fix, ref) in enumerate(zip(ours, reference, strict=True)):
        where = f"{name} epoch {k} ({fix['time']})"
        assert fix["time"] == _iso(ref["utc_s"]), where
        assert (fix["lat"] is None) == (ref["lat"] is None), where
        if ref["lat"] is not None:
            assert fix["lat"] == pytest.approx(ref["lat"], abs=1e-9), where
            assert fix["lon"] == pytest.approx(ref["lon"], abs=1e-9), where
            assert fix["alt_m"] == ref["alt_m"], where
        assert (fix["satellites"], fix["hdop"]) == (ref["satellites"], ref["hdop"]), where
        if ref["speed_mps"] is not None:
            assert fix["speed_mps"] == pytest.approx(ref["speed_mps"], abs=1e-9), where
        assert fix["course_deg"] == ref["course_deg"], where
