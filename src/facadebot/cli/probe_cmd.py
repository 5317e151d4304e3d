"""``facadebot probe``: connect to one device and print what it says, live, with its health.

Every probe runs the production driver (the code the robot runs) against the device named on
the command line, prints each decoded message — a line of text, or with ``--json`` one JSON
object per message with a ``type`` field — and stops after ``--count`` messages, or when the
device stays silent for ``--timeout`` seconds (exit 1 if it never answered at all). The
driver is built with its ``from_config`` from the config section the options make, as the
daemon builds it from the file; a device path that does not exist, a bad URL or a value the
schema refuses is bad input (exit 2, at once).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import datetime as dt
import json
import math
import os
import stat
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin

from pydantic import ValidationError

from facadebot.config.loader import explain
from facadebot.config.schema import (
    CanBusDevice,
    GpsDevice,
    MavlinkDevice,
    PtzDevice,
    Section,
    VideoDevice,
)
from facadebot.errors import FacadebotError, InputError
from facadebot.messages import (
    Attitude,
    CameraFrame,
    EscStatus,
    FixQuality,
    GpsFix,
    NodeStatus,
    YawRate,
)

from .common import EXIT_FAILURE, EXIT_OK, HelpFormatter

EPILOG = """\
examples:
  facadebot probe gps --port /dev/ttyACM0 --baud 9600
  facadebot probe gps --port /dev/ttyUSB1 --json --count 10 --timeout 5
  facadebot probe ptz --port /dev/ttyUSB0 --pan-deg 30 --tilt-deg 10
  facadebot probe esc --interface socketcan --channel can0
  facadebot probe esc --channel can0 --throttle 0.1 --duration 1 --yes
  facadebot probe imu --url udpin:0.0.0.0:14552 --count 20
  facadebot probe camera --url /dev/video0 --count 30 --save frame.png
  facadebot probe camera --url http://127.0.0.1:8090/stream.mjpg --count 30

exit codes: 0 when the device answered, 1 when it never did within --timeout,
2 bad arguments or a device that is not there (no such port, file or CAN interface)
"""

MAX_THROTTLE_S = 5.0


@dataclass(frozen=True)
class Probe:
    """One ``probe DEVICE``: its help, its own arguments and the function that runs it."""

    name: str
    help: str
    description: str
    arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def register(commands: Any) -> None:
    probe = commands.add_parser(
        "probe",
        help="talk to one device and show what it decodes",
        formatter_class=HelpFormatter,
        description="Connect to one device with the production driver and print every "
        "decoded message with the driver's health, like gpsmon or candump.",
        epilog=EPILOG,
    )
    sub = probe.add_subparsers(dest="probe_command", metavar="DEVICE", required=True)
    for spec in PROBES:
        parser: argparse.ArgumentParser = sub.add_parser(
            spec.name,
            help=spec.help,
            formatter_class=HelpFormatter,
            description=spec.description,
            epilog=EPILOG,
        )
        _common_arguments(parser)
        spec.arguments(parser)
        parser.set_defaults(run=spec.run)


def _common_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--json", action="store_true", help="one JSON object per message, with a 'type' field"
    )
    p.add_argument("--count", type=_positive_int, help="stop after this many messages")
    p.add_argument(
        "--timeout",
        type=_positive_float,
        default=10.0,
        help="stop when nothing arrives for this long (s); exit 1 if nothing ever did",
    )


def _default(section: type[Section], key: str) -> Any:
    """A probe option's default: the config schema's, so the two cannot drift apart."""
    return section.model_fields[key].default


def _schema_option(
    p: argparse.ArgumentParser, flag: str, section: type[Section], key: str, help_: str, **kw: Any
) -> None:
    """An option for the schema key ``section.key``: its default and, for a Literal, its
    choices come from the schema."""
    annotation = section.model_fields[key].annotation
    if get_origin(annotation) is Literal:
        kw.setdefault("choices", list(get_args(annotation)))
    p.add_argument(flag, default=_default(section, key), help=help_, **kw)


def _gps_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyACM0")
    _schema_option(p, "--baud", GpsDevice, "baud", "serial speed, bit/s", type=_positive_int)


def _ptz_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", required=True, help="serial device, e.g. /dev/ttyUSB0")
    _schema_option(p, "--baud", PtzDevice, "baud", "serial speed, bit/s", type=_positive_int)
    _schema_option(
        p, "--address", PtzDevice, "address", "VISCA camera address", type=int, metavar="1-7"
    )
    for axis in ("pan", "tilt"):
        _schema_option(
            p,
            f"--{axis}-counts-per-deg",
            PtzDevice,
            f"{axis}_counts_per_deg",
            f"the head's {axis} position counts per degree",
            type=_positive_float,
        )
    p.add_argument("--pan-deg", type=float, help="move to this pan angle (positive left)")
    p.add_argument("--tilt-deg", type=float, help="move to this tilt angle (positive up)")
    p.add_argument("--speed", type=float, default=1.0, help="move speed, 0 … 1 of the maximum")
    p.add_argument("--home", action="store_true", help="move home before reporting")
    p.add_argument("--zoom", type=int, help="zoom to this lens position (0 = wide)")
    p.add_argument(
        "--interval", type=_positive_float, default=0.5, help="seconds between inquiries"
    )


def _esc_arguments(p: argparse.ArgumentParser) -> None:
    bus = CanBusDevice
    _schema_option(p, "--interface", bus, "interface", "python-can interface")
    _schema_option(
        p, "--channel", bus, "channel", "can0, a serial port (slcan) or a multicast group"
    )
    _schema_option(p, "--bitrate", bus, "bitrate", "bus bit rate (socketcan, slcan)", type=int)
    _schema_option(
        p,
        "--hop-limit",
        bus,
        "hop_limit",
        "udp_multicast: TTL of the frames; 0 (the default) keeps them on this host, "
        "raise it only to reach another machine's bus on purpose",
        type=_hop_limit,
    )
    _schema_option(
        p,
        "--port",
        bus,
        "port",
        "udp_multicast: the UDP port (buses on one host are told apart by it)",
        type=int,
    )
    _schema_option(
        p, "--node-id", bus, "node_id", "our own DroneCAN node id (1 … 127)", type=_node_id
    )
    _schema_option(
        p, "--esc-index", bus, "esc_index", "the drive ESC's index in esc.RawCommand", type=int
    )
    _schema_option(p, "--servo-id", bus, "servo_actuator_id", "the steering actuator id", type=int)
    p.add_argument("--throttle", type=float, help="command this throttle (−1 … 1)")
    p.add_argument("--steering", type=float, default=0.0, help="with --throttle (−1 … 1)")
    p.add_argument(
        "--duration",
        type=_positive_float,
        default=1.0,
        help=f"how long --throttle is held (s, at most {MAX_THROTTLE_S:g})",
    )
    p.add_argument(
        "--yes",
        action="store_true",
        help="confirm that the wheels may turn (required with --throttle)",
    )


def _imu_arguments(p: argparse.ArgumentParser) -> None:
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--url",
        help="udpin:HOST:PORT (listen) or udpout:HOST:PORT (send to); default "
        + _default(MavlinkDevice, "url"),
    )
    where.add_argument("--port", help="serial device, e.g. /dev/ttyACM1")
    p.add_argument(
        "--baud", type=_positive_int, default=115200, help="serial speed, bit/s (serial URLs only)"
    )


def _camera_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--url",
        required=True,
        help="/dev/video0, 0, a video file, or a stream: http://HOST:PORT/stream.mjpg, rtsp://…",
    )
    p.add_argument("--save", type=Path, help="write the last frame to this image file")


def _positive_int(text: str) -> int:
    value = int(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive (got {text})")
    return value


def _node_id(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 127:
        raise argparse.ArgumentTypeError(f"a DroneCAN node id is 1 … 127 (got {text})")
    return value


def _hop_limit(text: str) -> int:
    value = int(text)
    if not 0 <= value <= 255:
        raise argparse.ArgumentTypeError(f"a multicast TTL is 0 … 255 (got {text})")
    return value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number (got {text})")
    return value


# --------------------------------------------------------------------------- checked input

S = TypeVar("S", bound=Section)


def _section(model: type[S], options: dict[str, str] | None = None, **values: Any) -> S:
    """The config section the probe's options make (the driver is built from it, as the
    daemon builds it from the file); a value the schema refuses is an InputError naming the
    option, e.g. ``--baud: must be one of 1200, … (got 9601)`` (``options`` maps the keys
    whose option is not ``--key-with-dashes``; ``timeout_s`` is ``--timeout``)."""
    flags = {"timeout_s": "--timeout", **(options or {})}
    try:
        return model.model_validate(values)
    except ValidationError as err:
        lines = []
        for line in explain(model, err.errors()):
            key, _, problem = line.partition(": ")
            lines.append(f"{flags.get(key, '--' + key.replace('_', '-'))}: {problem}")
        raise InputError("\n".join(lines)) from err


def _serial_device(option: str, port: str) -> None:
    """A serial port named on the command line must exist and be usable now: bad input
    (exit 2 at once), not a device that never answers. pyserial URLs (``socket://``,
    ``rfc2217://``) are left to pyserial."""
    if "://" in port:
        return
    path = Path(port)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise InputError(
            f"{option} {port}: no such device (plugged in? serial ports are /dev/ttyUSB*, "
            "/dev/ttyACM*, /dev/serial/by-id/*)"
        ) from None
    except OSError as err:
        raise InputError(f"{option} {port}: {err.strerror or err}") from err
    if not stat.S_ISCHR(mode):
        raise InputError(f"{option} {port}: not a serial device (not a character device)")
    if not os.access(path, os.R_OK | os.W_OK):
        raise InputError(
            f"{option} {port}: permission denied (add your user to the group that owns it, "
            "usually dialout, and log in again)"
        )


def _can_channel(interface: str, channel: str) -> None:
    """``--channel`` must name something that exists for the interfaces that open one."""
    if interface == "slcan":
        _serial_device("--channel", channel)
    elif interface == "socketcan" and not Path("/sys/class/net", channel).exists():
        raise InputError(
            f"--channel {channel}: no such CAN interface (ip link shows the ones there are)"
        )


# --------------------------------------------------------------------------- message output


def _iso(utc_s: float | None) -> str | None:
    if utc_s is None:
        return None
    return (
        dt.datetime.fromtimestamp(utc_s, dt.UTC)
        .isoformat(timespec="milliseconds")
        .replace("+00:00", "Z")
    )


def fix_json(fix: GpsFix) -> dict[str, Any]:
    """A GPS fix for --json: ISO-8601 UTC time, degrees, metres; mode 1 no fix, 2 2-D, 3 3-D."""
    mode = fix.mode or (
        1 if fix.quality == FixQuality.NONE else (3 if fix.alt_m is not None else 2)
    )
    return {
        "type": "gps_fix",
        "time": _iso(fix.utc_s),
        "lat": fix.lat_deg if fix.quality else None,
        "lon": fix.lon_deg if fix.quality else None,
        "alt_m": fix.alt_m,
        "quality": fix.quality.name.lower(),
        "mode": mode,
        "hdop": fix.hdop,
        "satellites": fix.satellites,
        "speed_mps": fix.speed_mps,
        "course_deg": fix.course_deg,
        "sigma_east_m": fix.sigma_east_m,
        "sigma_north_m": fix.sigma_north_m,
    }


def message_json(msg: Any) -> dict[str, Any]:
    """Any decoded message as a JSON object with a ``type`` field."""
    if isinstance(msg, GpsFix):
        return fix_json(msg)
    if isinstance(msg, CameraFrame):
        shape: tuple[int, ...] = tuple(getattr(msg.image, "shape", ()))
        return {
            "type": "camera_frame",
            "index": msg.index,
            "width": int(shape[1]) if len(shape) > 1 else None,
            "height": int(shape[0]) if shape else None,
            "channels": int(shape[2]) if len(shape) > 2 else 1,
            "device_t_ms": msg.device_t_ms,
        }
    kind = {
        Attitude: "attitude",
        YawRate: "yaw_rate",
        EscStatus: "esc_status",
        NodeStatus: "node_status",
    }.get(type(msg), type(msg).__name__.lower())
    out: dict[str, Any] = {"type": kind, **dataclasses.asdict(msg)}
    if isinstance(msg, Attitude):
        out["yaw_deg"] = math.degrees(msg.yaw_rad)
        out["heading_deg"] = (90.0 - math.degrees(msg.yaw_rad)) % 360.0
    return out


def _text(msg: Any) -> str:
    if isinstance(msg, GpsFix):
        j = fix_json(msg)
        pos = f"{msg.lat_deg:12.7f} {msg.lon_deg:13.7f}" if msg.quality else f"{'no fix':>26}"
        alt = f"alt {msg.alt_m:7.1f} m" if msg.alt_m is not None else " " * 13
        return (
            f"{j['time'] or '(no time yet)':24} {pos}  {alt}  {j['quality']:<10} mode {j['mode']} "
            f"hdop {msg.hdop or 0:4.1f}  sats {msg.satellites or 0:2d}"
        )
    if isinstance(msg, Attitude):
        return (
            f"attitude ({msg.source:7}) yaw {math.degrees(msg.yaw_rad):8.2f}° ENU "
            f"(heading {(90.0 - math.degrees(msg.yaw_rad)) % 360.0:6.2f}°)  "
            f"pitch {math.degrees(msg.pitch_rad):7.2f}°  roll {math.degrees(msg.roll_rad):7.2f}°"
        )
    if isinstance(msg, YawRate):
        return f"yaw rate {math.degrees(msg.rate_radps):8.2f} °/s (ENU, positive left)"
    if isinstance(msg, EscStatus):
        return (
            f"esc.Status node {msg.node_id} esc {msg.esc_index}: {msg.rpm:6d} rpm  "
            f"{msg.voltage_v:5.2f} V  {msg.current_a:6.2f} A  {msg.temperature_k - 273.15:5.1f} °C  "
            f"power {msg.power_rating_pct:3d} %  errors {msg.error_count}"
        )
    if isinstance(msg, NodeStatus):
        health = ("ok", "warning", "error", "critical")[msg.health & 3]
        mode = {0: "operational", 1: "initialization", 2: "maintenance", 3: "software update"}
        return (
            f"NodeStatus node {msg.node_id:3d}: up {msg.uptime_s:6d} s  health {health:8}  "
            f"mode {mode.get(msg.mode, str(msg.mode))}"
        )
    if isinstance(msg, CameraFrame):
        j = message_json(msg)
        when = f"  device {msg.device_t_ms:10.1f} ms" if msg.device_t_ms is not None else ""
        return f"frame {msg.index:5d}: {j['width']}×{j['height']}×{j['channels']}{when}"
    return repr(msg)


class Printer:
    """Prints messages and results with the driver's health, as text or JSON lines."""

    def __init__(self, driver: Any, as_json: bool) -> None:
        self.driver, self.as_json = driver, as_json
        self.last: Any = None
        """The last message printed."""

    def message(self, msg: Any) -> None:
        self.last = msg
        if self.as_json:
            self.record({**message_json(msg), "health": self.driver.health.value})
        else:
            stats = self.driver.stats
            print(
                f"{_text(msg)}  [{self.driver.health.value}; {stats.messages} ok, "
                f"{stats.rejects} rejected]",
                flush=True,
            )

    def record(self, obj: dict[str, Any], text: str | None = None) -> None:
        if self.as_json:
            print(json.dumps(obj), flush=True)
        else:
            print(text if text is not None else obj, flush=True)


def _never_answered(what: str, driver: Any, timeout: float) -> int:
    print(
        f"facadebot: failed: no answer from {what} within {timeout:g} s "
        f"(driver {driver.health.value}: {driver.health_reason}; "
        f"{driver.stats.rejects} rejected inputs)",
        file=sys.stderr,
    )
    return EXIT_FAILURE


def _with_driver(driver: Any, body: Callable[[], Awaitable[int]], what: str, timeout: float) -> int:
    """Run ``driver`` under a TaskGroup while ``body`` talks to it; stop it afterwards.

    ``body`` starts once the driver has its link open; exit 1 if that takes over ``timeout``.
    """

    async def main() -> int:
        failure: Exception | None = None
        code = EXIT_FAILURE
        async with asyncio.TaskGroup() as tg:
            started = asyncio.Event()
            task = tg.create_task(driver.run(started))
            try:
                try:
                    async with asyncio.timeout(timeout):
                        await started.wait()
                except TimeoutError:
                    return _never_answered(what, driver, timeout)
                code = await body()
            except Exception as err:  # re-raised below, not wrapped in an ExceptionGroup
                failure = err
            finally:
                task.cancel()
        if failure is not None:
            raise failure
        return code

    return asyncio.run(main())


async def _stream(driver: Any, args: argparse.Namespace, printer: Printer) -> int:
    """Print queue messages until --count or a --timeout silence; the number printed."""
    received = 0
    while args.count is None or received < args.count:
        try:
            async with asyncio.timeout(args.timeout):
                msg = await driver.queue.get()
        except TimeoutError:
            break
        received += 1
        printer.message(msg)
    return received


# --------------------------------------------------------------------------- the probes


def _gps(args: argparse.Namespace) -> int:
    from facadebot.drivers.gps import GpsDriver

    _serial_device("--port", args.port)
    section = _section(
        GpsDevice,
        port=args.port,
        baud=args.baud,
        timeout_s=args.timeout,
    )
    driver = GpsDriver.from_config(section)
    printer = Printer(driver, args.json)

    async def body() -> int:
        if await _stream(driver, args, printer) == 0:
            return _never_answered(args.port, driver, args.timeout)
        return EXIT_OK

    return _with_driver(driver, body, args.port, args.timeout)


def _ptz(args: argparse.Namespace) -> int:
    from facadebot.drivers.ptz import PtzDriver

    if not 0.0 < args.speed <= 1.0:
        raise InputError(f"--speed must be within 0 … 1 (got {args.speed})")
    if (args.pan_deg is None) != (args.tilt_deg is None):
        raise InputError("--pan-deg and --tilt-deg go together (the move is absolute)")
    _serial_device("--port", args.port)
    section = _section(
        PtzDevice,
        port=args.port,
        baud=args.baud,
        address=args.address,
        pan_counts_per_deg=args.pan_counts_per_deg,
        tilt_counts_per_deg=args.tilt_counts_per_deg,
        move_timeout_s=max(args.timeout, 1.0),
        timeout_s=args.timeout,
    )
    driver = PtzDriver.from_config(section)
    printer = Printer(driver, args.json)
    return _with_driver(
        driver, lambda: _ptz_session(driver, printer, args), args.port, args.timeout
    )


async def _ptz_report(driver: Any, printer: Printer) -> None:
    """One ``ptz_position`` record from the pan-tilt and zoom inquiries."""
    pan, tilt = await driver.position()
    zoom = await driver.zoom_position()
    printer.record(
        {
            "type": "ptz_position",
            "pan_deg": pan,
            "tilt_deg": tilt,
            "zoom": zoom,
            "health": driver.health.value,
        },
        f"pan {pan:8.2f}°  tilt {tilt:7.2f}°  zoom {zoom:5d}  [{driver.health.value}; "
        f"{driver.stats.messages} replies, {driver.resends} resends]",
    )


async def _ptz_move(printer: Printer, name: str, command: Awaitable[None], **fields: Any) -> None:
    """Run one move to its completion and record it (``ptz_move``) with the time it took."""
    t0 = time.monotonic()
    await command
    took = time.monotonic() - t0
    printer.record(
        {"type": "ptz_move", "command": name, **fields, "completed": True, "seconds": took},
        f"{name} {fields or ''} completed in {took:.2f} s",
    )


async def _ptz_session(driver: Any, printer: Printer, args: argparse.Namespace) -> int:
    """Report, make the moves asked for, then report every --interval up to --count."""
    from facadebot.drivers.base import LinkError
    from facadebot.drivers.ptz import PtzCommandError

    reported = 0
    try:
        async with asyncio.timeout(args.timeout):
            await _ptz_report(driver, printer)  # the camera answers at all?
        reported = 1
        if args.home:
            await _ptz_move(printer, "home", driver.home())
        if args.pan_deg is not None:
            await _ptz_move(
                printer,
                "pan-tilt absolute",
                driver.move_to(args.pan_deg, args.tilt_deg, args.speed),
                pan_deg=args.pan_deg,
                tilt_deg=args.tilt_deg,
            )
        if args.zoom is not None:
            await _ptz_move(printer, "zoom direct", driver.zoom_to(args.zoom), zoom=args.zoom)
        moved = args.home or args.pan_deg is not None or args.zoom is not None
        count = args.count if args.count is not None else (1 if moved else None)
        if moved:
            async with asyncio.timeout(args.timeout):
                await _ptz_report(driver, printer)
            reported = 1
        while count is None or reported < count:
            await asyncio.sleep(args.interval)
            async with asyncio.timeout(args.timeout):
                await _ptz_report(driver, printer)
            reported += 1
    except TimeoutError:
        if reported == 0:
            return _never_answered(args.port, driver, args.timeout)
        raise FacadebotError(
            f"{args.port}: the camera stopped answering (no reply for {args.timeout:g} s)"
        ) from None
    except (PtzCommandError, LinkError) as err:
        if reported == 0:
            return _never_answered(args.port, driver, args.timeout)
        raise FacadebotError(f"{args.port}: {err}") from err
    return EXIT_OK


def _esc(args: argparse.Namespace) -> int:
    from facadebot.drivers.esc import EscDriver, check_command

    if args.throttle is not None:
        if not args.yes:
            raise InputError(
                "--throttle turns the wheels: put the truck on a stand and add --yes to confirm"
            )
        if args.duration > MAX_THROTTLE_S:
            raise InputError(f"--duration is at most {MAX_THROTTLE_S:g} s (got {args.duration})")
        check_command(args.throttle, args.steering, ("--throttle", "--steering"))
    _can_channel(args.interface, args.channel)
    section = _section(
        CanBusDevice,
        {"servo_actuator_id": "--servo-id"},
        interface=args.interface,
        channel=args.channel,
        bitrate=args.bitrate,
        node_id=args.node_id,
        esc_index=args.esc_index,
        servo_actuator_id=args.servo_id,
        hop_limit=args.hop_limit,
        port=args.port,
    )
    driver = EscDriver.from_config(section, publish_node_status=True, timeout_s=args.timeout)
    printer = Printer(driver, args.json)
    where = f"{args.interface}:{args.channel}"

    async def body() -> int:
        if args.throttle is None:
            if await _stream(driver, args, printer) == 0:
                return _never_answered(where, driver, args.timeout)
            return EXIT_OK
        try:
            async with asyncio.timeout(args.timeout):
                first = await driver.queue.get()  # a node is there before anything moves
        except TimeoutError:
            return _never_answered(where, driver, args.timeout)
        printer.message(first)
        driver.set(args.throttle, args.steering)
        printer.record(
            {"type": "esc_command", "throttle": args.throttle, "steering": args.steering},
            f"commanding throttle {args.throttle:+.2f}, steering {args.steering:+.2f} "
            f"for {args.duration:g} s",
        )
        try:
            async with asyncio.timeout(args.duration):
                while True:
                    printer.message(await driver.queue.get())
        except TimeoutError:
            pass
        finally:
            driver.neutral()
        printer.record(
            {"type": "esc_command", "throttle": 0.0, "steering": 0.0, "neutral": True},
            "neutral sent",
        )
        return EXIT_OK

    return _with_driver(driver, body, where, args.timeout)


def _imu(args: argparse.Namespace) -> int:
    from facadebot.drivers.imu import ImuDriver

    if args.port is not None:
        _serial_device("--port", args.port)
    url = args.port or args.url or _default(MavlinkDevice, "url")
    section = _section(MavlinkDevice, url=url, timeout_s=args.timeout)
    driver = ImuDriver.from_config(section, baud=args.baud)  # InputError for a bad --url
    printer = Printer(driver, args.json)

    async def body() -> int:
        if await _stream(driver, args, printer) == 0:
            return _never_answered(url, driver, args.timeout)
        return EXIT_OK

    return _with_driver(driver, body, url, args.timeout)


def _camera(args: argparse.Namespace) -> int:
    from facadebot.drivers.video import CameraDriver, is_stream_url

    if args.save is not None and args.save.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise InputError(f"--save {args.save}: give a .png or .jpg file name")
    if not (is_stream_url(args.url) or args.url.isdigit() or Path(args.url).exists()):
        raise InputError(f"--url {args.url}: no such device or file")
    section = _section(
        VideoDevice,
        {"source": "--url"},
        source=args.url,
        timeout_s=args.timeout,
    )
    driver = CameraDriver.from_config(section, queue_size=64)
    printer = Printer(driver, args.json)

    async def body() -> int:
        t0 = time.monotonic()
        received = await _stream(driver, args, printer)
        if received == 0:
            return _never_answered(args.url, driver, args.timeout)
        rate = received / max(time.monotonic() - t0, 1e-9)
        printer.record(
            {"type": "camera_summary", "frames": received, "fps": rate},
            f"{received} frames, {rate:.1f} frames/s",
        )
        if args.save is not None:
            import cv2

            if not cv2.imwrite(str(args.save), printer.last.image):
                raise InputError(f"--save {args.save}: cannot write the image")
        return EXIT_OK

    return _with_driver(driver, body, args.url, args.timeout)


PROBES = (
    Probe(
        "gps",
        "a GPS receiver (NMEA 0183, u-blox UBX or SiRF binary) on a serial port",
        "Read NMEA 0183 sentences, u-blox UBX NAV-PVT and SiRF binary frames from a serial "
        "port (all three on the same port) and print each fix.",
        _gps_arguments,
        _gps,
    ),
    Probe(
        "ptz",
        "a Sony VISCA pan-tilt-zoom camera on a serial port",
        "Report the pan/tilt and zoom position (inquiries every --interval s); optionally "
        "move first (--pan-deg/--tilt-deg, --home, --zoom) and report the completion.",
        _ptz_arguments,
        _ptz,
    ),
    Probe(
        "esc",
        "the drive ESC and steering servo on a DroneCAN bus",
        "Show every node's NodeStatus and the ESC's esc.Status telemetry; with --throttle "
        "and --yes, command the motor briefly, then neutral.",
        _esc_arguments,
        _esc,
    ),
    Probe(
        "imu",
        "the orientation sensor and compass on MAVLink",
        "Request the attitude, IMU and heading streams and print them (ENU yaw: 0 east, "
        "counter-clockwise; compass heading is shown as well).",
        _imu_arguments,
        _imu,
    ),
    Probe(
        "camera",
        "the camera (a V4L2 device, an index, a video file or a stream URL)",
        "Grab frames through cv2.VideoCapture (streams through FFMPEG, with its open and read "
        "timeouts) and print their size, timestamps and rate.",
        _camera_arguments,
        _camera,
    ),
)
"""Every probe, in the order ``probe --help`` lists them."""
