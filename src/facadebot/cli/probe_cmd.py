"""``facadebot probe``: connect to one device and print what it says, live, with its health."""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import sys
from typing import Any

from facadebot.messages import FixQuality, GpsFix

from .common import EXIT_FAILURE, EXIT_OK, HelpFormatter

EPILOG = """\
examples:
  facadebot probe gps --port /dev/ttyACM0 --baud 9600
  facadebot probe gps --port /dev/ttyUSB1 --json --count 10 --timeout 5

exit codes: 0 when the device answered, 1 when it never did within --timeout
(ptz, esc, imu and camera probes land with their drivers)
"""


def register(commands: Any) -> None:
    probe = commands.add_parser(
        "probe",
        help="talk to one device and show what it decodes",
        formatter_class=HelpFormatter,
        description="Connect to one device, print every decoded message with the "
        "driver's health, like gpsmon or candump.",
        epilog=EPILOG,
    )
    sub = probe.add_subparsers(dest="probe_command", metavar="DEVICE", required=True)
    gps = sub.add_parser(
        "gps",
        help="an NMEA 0183 GPS receiver on a serial port",
        formatter_class=HelpFormatter,
        description="Read NMEA from a serial port and print each fix.",
        epilog=EPILOG,
    )
    gps.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyACM0")
    gps.add_argument("--baud", type=int, default=9600)
    gps.add_argument(
        "--json", action="store_true", help="one JSON object per message, with a 'type' field"
    )
    gps.add_argument("--count", type=int, help="stop after this many messages")
    gps.add_argument(
        "--timeout", type=float, default=10.0, help="give up when nothing arrives for this long (s)"
    )
    gps.set_defaults(run=_gps)


def fix_json(fix: GpsFix) -> dict[str, Any]:
    """A GPS fix for --json: ISO-8601 UTC time, degrees, metres; mode 1 no fix, 2 2-D, 3 3-D."""
    mode = 1 if fix.quality == FixQuality.NONE else (3 if fix.alt_m is not None else 2)
    when = (
        dt.datetime.fromtimestamp(fix.utc_s, dt.UTC)
        .isoformat(timespec="milliseconds")
        .replace("+00:00", "Z")
        if fix.utc_s is not None
        else None
    )
    return {
        "type": "gps_fix",
        "time": when,
        "lat": fix.lat_deg if fix.quality else None,
        "lon": fix.lon_deg if fix.quality else None,
        "alt_m": fix.alt_m,
        "quality": fix.quality.name.lower(),
        "mode": mode,
        "hdop": fix.hdop,
        "satellites": fix.satellites,
        "speed_mps": fix.speed_mps,
        "course_deg": fix.course_deg,
    }


def _gps(args: argparse.Namespace) -> int:
    from facadebot.drivers.gps import GpsDriver

    async def main() -> int:
        driver = GpsDriver(args.port, args.baud, timeout_s=args.timeout)
        received = 0
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run())
            try:
                while args.count is None or received < args.count:
                    try:
                        async with asyncio.timeout(args.timeout):
                            fix = await driver.queue.get()
                    except TimeoutError:
                        break
                    received += 1
                    _print_fix(fix, driver, args.json)
            finally:
                task.cancel()
        if received == 0:
            print(
                f"facadebot: failed: no fix from {args.port} within {args.timeout:g} s "
                f"(driver {driver.health.value}: {driver.health_reason}; {driver.stats.rejects} rejected inputs)",
                file=sys.stderr,
            )
            return EXIT_FAILURE
        return EXIT_OK

    return asyncio.run(main())


def _print_fix(fix: GpsFix, driver: Any, as_json: bool) -> None:
    if as_json:
        print(json.dumps({**fix_json(fix), "health": driver.health.value}), flush=True)
        return
    j = fix_json(fix)
    pos = f"{fix.lat_deg:12.7f} {fix.lon_deg:13.7f}" if fix.quality else f"{'no fix':>26}"
    alt = f"alt {fix.alt_m:7.1f} m" if fix.alt_m is not None else " " * 13
    print(
        f"{j['time'] or '(no time yet)':24} {pos}  {alt}  {j['quality']:<10} hdop {fix.hdop or 0:4.1f}  "
        f"sats {fix.satellites or 0:2d}  [{driver.health.value}; {driver.stats.messages} ok, "
        f"{driver.stats.rejects} rejected]",
        flush=True,
    )
