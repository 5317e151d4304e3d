"""Benchmark: driver throughput, latency and timing.

- decode throughput and CPU time per 1000 messages per protocol: NMEA (our codec against
  pynmea2 parsing the same sentences — pynmea2 does no framing, checksum search or epoch
  assembly, so it is a lower bound on the work), UBX NAV-PVT, VISCA replies, DroneCAN
  esc.Status (against the dronecan library's own transfer decoding), MAVLink ATTITUDE
  (against pymavlink's parser alone);
- mock → driver latency (median, p99) of GPS fixes over a real pty and of esc.Status over a
  python-can virtual bus;
- period jitter of the 50 Hz ESC command stream on a python-can virtual bus (p50, p99,
  max deviation from 20 ms), and CPU time per 1000 command periods;
- a silent GPS's silence deadline → its health listener → the ESC driver's neutral read
  back from a virtual CAN bus (the onboard failsafe's path, without the daemon);
- the CPU cost of judging health while running: an idle GPS driver (no data: its health
  timer and its epoch-gap read timeout are all that wake it) against the same event loop
  only sleeping.

Run: ``make bench`` (or ``python bench/drivers.py``); ``--quick`` runs a few iterations of
each, to prove that the benchmark starts (CI), not to measure.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from facadebot.drivers.esc import EscDriver
from facadebot.drivers.gps import GpsDriver, ReceiverDecoder
from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.drivers.nmea import FixAssembler, NmeaFramer, checksum


def sentences(n: int) -> bytes:
    out = []
    for k in range(n // 2):
        s, frac = divmod(k, 10)
        tod = f"{13 + s // 3600 % 10:02d}{s // 60 % 60:02d}{s % 60:02d}.{frac}0"
        lat = f"{4134.49795459 + k * 1e-5:.8f}"  # a moving receiver: new position every epoch
        lon = f"{9345.03431408 + k * 2e-5:014.8f}"
        for body in (
            f"GNGGA,{tod},{lat},N,{lon},W,2,10,0.9,278.161,M,-31.442,M,6.6,0133",
            f"GNRMC,{tod},A,{lat},N,{lon},W,0.148,124.888,180320,11.5985,E,D",
        ):
            out.append(f"${body}*{checksum(body.encode()):02X}\r\n")
    return "".join(out).encode()


def _rate(n: int, run: Callable[[], object]) -> tuple[float, float]:
    """(messages per second, CPU ms per 1000 messages) of ``run`` handling ``n`` messages."""
    t0, c0 = time.perf_counter(), time.process_time()
    run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return n / wall, cpu / n * 1e6


def _rows(n: int, runs: list[tuple[str, Callable[[], object]]]) -> list[list[str]]:
    """One table row per (name, run): messages per second and CPU ms per 1000 messages."""
    rows = []
    for name, run in runs:
        rate, cpu = _rate(n, run)
        rows.append([name, f"{rate:,.0f}", f"{cpu:.1f}"])
    return rows


def nmea_rows(n_sentences: int) -> list[list[str]]:
    import pynmea2

    data = sentences(n_sentences)
    n = data.count(b"\n")

    def ours() -> None:
        framer, asm = NmeaFramer(), FixAssembler()
        for k in range(0, len(data), 4096):  # as the driver gets it: reads of up to 4 KiB
            for body in framer.feed(data[k : k + 4096]):
                asm.push(body, 0)

    lines = data.decode().splitlines()

    def base() -> None:
        for line in lines:
            pynmea2.parse(line, check=True)

    return _rows(
        n,
        [
            ("NMEA: our codec (frame + checksum + decode + epoch assembly)", ours),
            ("NMEA: pynmea2.parse (decode only; baseline)", base),
        ],
    )


def ubx_rows(n: int) -> list[list[str]]:
    import struct

    from facadebot.drivers.ubx import frame

    payload = struct.pack(
        "<IHBBBBBBIiBBBBiiiiIIiiiiiIIH",
        *(291019000, 2017, 7, 19, 8, 50, 1, 0x37, 3, -100231, 3, 0x03, 10, 14, 1386081199),
        *(-349062266, 25378, 28849, 1133, 1603, 16, -4, 11, 16, 3147178, 172, 876409, 145),
    ) + bytes(14)
    data = frame(0x01, 0x07, payload) * n

    def ours() -> None:
        dec = ReceiverDecoder()
        for k in range(0, len(data), 4096):
            dec.feed(data[k : k + 4096], 0)

    rate, cpu = _rate(n, ours)
    return [["UBX NAV-PVT: our splitter + decoder", f"{rate:,.0f}", f"{cpu:.1f}"]]


def visca_rows(n: int) -> list[list[str]]:
    from facadebot.drivers import visca

    replies = [bytes.fromhex(f"90 4{1 + k % 2} FF 90 5{1 + k % 2} FF") for k in range(n)]
    command = visca.pan_tilt_absolute(1, 100, 50, 0x18, 0x14)

    def ours() -> None:
        session = visca.ViscaSession(camera=1)
        for data in replies:
            session.sent("move", command)
            session.received(data)

    rate, cpu = _rate(2 * n, ours)
    return [["VISCA replies: framing + ACK/Completion bookkeeping", f"{rate:,.0f}", f"{cpu:.1f}"]]


def dronecan_rows(n_transfers: int) -> list[list[str]]:
    from dronecan.transport import Frame, Transfer

    from facadebot.drivers import dronecan_codec as codec
    from facadebot.messages import EscStatus

    transfers = [
        codec.esc_status(EscStatus(0, 20, 0, 1000 + k, 12.0, 3.0, 310.0, 0, 40), transfer_id=k % 32)
        for k in range(n_transfers)
    ]
    n = len(transfers)

    def ours() -> None:
        dec = codec.FrameDecoder()
        for frames in transfers:
            for cid, data in frames:
                dec.push(cid, data)

    def base() -> None:
        for frames in transfers:
            t = Transfer()
            t.from_frames([Frame(cid, data) for cid, data in frames])
            _ = t.payload.rpm

    return _rows(
        n,
        [
            ("DroneCAN esc.Status: our reassembly + decode (multi-frame)", ours),
            ("DroneCAN esc.Status: dronecan Transfer.from_frames alone (baseline)", base),
        ],
    )


def mavlink_rows(n: int) -> list[list[str]]:
    from pymavlink.dialects.v20 import common as mavlink

    from facadebot.drivers.imu import ImuDriver

    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    data = b"".join(
        mavlink.MAVLink_attitude_message(k, 0.01, 0.02, 0.3, 0.0, 0.0, 0.1).pack(mav)
        for k in range(n)
    )
    chunks = [data[k : k + 1024] for k in range(0, len(data), 1024)]

    def ours() -> None:
        driver = ImuDriver("udpin:127.0.0.1:0", queue_size=n * 2 + 10)
        driver._mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
        driver._link_opened()  # as after open(): an ok driver, the steady state measured
        for chunk in chunks:
            driver.decode(chunk)

    def base() -> None:
        parser = mavlink.MAVLink(None)
        for chunk in chunks:
            parser.parse_buffer(chunk)

    return _rows(
        n,
        [
            ("MAVLink ATTITUDE: our driver decode (pymavlink + ENU messages)", ours),
            ("MAVLink ATTITUDE: pymavlink parse_buffer alone (baseline)", base),
        ],
    )


def gps_latency(n_sentences: int) -> list[float]:
    async def main() -> list[float]:
        folder = Path(tempfile.mkdtemp())
        device = PtyDevice(folder / "gps0")
        driver = GpsDriver(str(device.path), 9600)
        started = asyncio.Event()
        lat: list[float] = []
        data = sentences(n_sentences).splitlines(keepends=True)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            await started.wait()
            for k in range(0, len(data), 2):
                device.write(data[k + 1])  # RMC, then the GGA that ends the epoch
                t0 = time.perf_counter()
                device.write(data[k])
                async with asyncio.timeout(5.0):
                    await driver.queue.get()
                lat.append((time.perf_counter() - t0) * 1000)
            task.cancel()
        device.close()
        # The first epochs close only when the port goes quiet (the cycle ender is not learnt
        # yet); from the third on, the GGA that ends each cycle closes it.
        return lat[10:]

    return asyncio.run(main())


def can_latency(n: int) -> list[float]:
    import can

    from facadebot.drivers import dronecan_codec as codec
    from facadebot.messages import EscStatus

    async def main() -> list[float]:
        bus = can.Bus(interface="virtual", channel="bench-latency")
        driver = EscDriver(interface="virtual", channel="bench-latency")
        started = asyncio.Event()
        lat: list[float] = []
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            await started.wait()
            for k in range(n):
                frames = codec.esc_status(
                    EscStatus(0, 20, 0, k, 12.0, 1.0, 300.0, 0, 10), transfer_id=k % 32
                )
                t0 = time.perf_counter()
                for cid, data in frames:
                    bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=True))
                async with asyncio.timeout(5.0):
                    await driver.queue.get()
                lat.append((time.perf_counter() - t0) * 1000)
            task.cancel()
        bus.shutdown()
        return lat

    return asyncio.run(main())


def esc_jitter(seconds: float) -> tuple[list[float], float]:
    import can

    async def main() -> tuple[list[float], float]:
        bus = can.Bus(interface="virtual", channel="bench-esc")
        driver = EscDriver(interface="virtual", channel="bench-esc", command_rate_hz=50.0)
        cpu0 = time.process_time()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run())
            await asyncio.sleep(seconds)  # the measurement window
            task.cancel()
        cpu = time.process_time() - cpu0
        bus.shutdown()
        periods = np.diff(driver.command_times) * 1000
        return list(periods), cpu / max(len(periods), 1) * 1000 * 1000

    return asyncio.run(main())


def health_timer_cpu(seconds: float) -> list[list[str]]:
    """CPU ms per second: an idle GPS driver (default settings, nothing to read) and, as the
    baseline, the same event loop only sleeping."""

    async def idle() -> float:
        c0 = time.process_time()
        await asyncio.sleep(seconds)
        return time.process_time() - c0

    async def with_driver() -> tuple[float, int]:
        folder = Path(tempfile.mkdtemp())
        device = PtyDevice(folder / "gps0")
        driver = GpsDriver(str(device.path), 9600)
        started = asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            await started.wait()
            checks0 = driver.stats.health_checks
            cpu = await idle()
            checks = driver.stats.health_checks - checks0
            task.cancel()
        device.close()
        return cpu, checks

    base = asyncio.run(idle())
    cpu, checks = asyncio.run(with_driver())
    return [
        ["event loop sleeping (baseline)", "0", f"{base / seconds * 1000:.2f}"],
        [
            "one idle GPS driver (health timer, epoch-gap timeout)",
            f"{checks / seconds:.1f}",
            f"{cpu / seconds * 1000:.2f}",
        ],
    ]


def failsafe_latency(n: int, timeout_s: float = 0.2) -> tuple[list[float], list[float]]:
    """A GPS on a pty stops talking while the ESC driver streams throttle on a virtual CAN
    bus; a health listener on the GPS driver (the daemon's failsafe hook) calls
    ``esc.neutral()``. Per fault: ms from the silence deadline (last fix + timeout_s) to the
    listener, and to the neutral RawCommand read back from the bus."""
    import can

    from facadebot.drivers.base import Health
    from facadebot.drivers.dronecan_codec import ESC_RAW_COMMAND_DTID

    async def main() -> tuple[list[float], list[float]]:
        loop = asyncio.get_running_loop()
        device = PtyDevice(Path(tempfile.mkdtemp()) / "gps0")
        gps = GpsDriver(str(device.path), 9600, timeout_s=timeout_s)
        esc = EscDriver(interface="virtual", channel="bench-failsafe")
        bus = can.Bus(interface="virtual", channel="bench-failsafe")
        reader = can.AsyncBufferedReader()
        notifier = can.Notifier(bus, [reader], loop=loop)
        heard: list[int] = []

        def failsafe(driver: object) -> None:
            if gps.health == Health.LOST:
                heard.append(time.monotonic_ns())
                esc.neutral()

        gps.add_health_listener(failsafe)
        to_listener: list[float] = []
        to_bus: list[float] = []
        epochs = sentences(2 * n).splitlines(keepends=True)
        gps_up, esc_up = asyncio.Event(), asyncio.Event()
        async with asyncio.TaskGroup() as tg:
            tasks = [tg.create_task(gps.run(gps_up)), tg.create_task(esc.run(esc_up))]
            await gps_up.wait()
            await esc_up.wait()
            for k in range(n):
                esc.set(0.2, 0.0)
                device.write(epochs[2 * k + 1] + epochs[2 * k])  # RMC, then the GGA
                async with asyncio.timeout(5.0):
                    await gps.wait_for_health(Health.OK)
                assert gps.stats.last_message_ns is not None
                deadline = gps.stats.last_message_ns + round(timeout_s * 1e9)
                while True:  # the first neutral RawCommand after the deadline
                    async with asyncio.timeout(5.0):
                        msg = await reader.get_message()
                    at = time.monotonic_ns()
                    raw = (msg.arbitration_id >> 8) & 0xFFFF == ESC_RAW_COMMAND_DTID
                    if raw and not any(msg.data[:-1]) and at >= deadline:
                        break
                to_listener.append((heard[-1] - deadline) / 1e6)
                to_bus.append((at - deadline) / 1e6)
            for task in tasks:
                task.cancel()
        notifier.stop()
        bus.shutdown()
        device.close()
        return to_listener, to_bus

    return asyncio.run(main())


FULL = {"nmea": 20000, "ubx": 20000, "visca": 10000, "dronecan": 3000, "mavlink": 10000}
FULL |= {"gps_sentences": 420, "can": 300, "jitter_s": 4.0, "idle_s": 5.0, "faults": 40}
QUICK = {"nmea": 1000, "ubx": 1000, "visca": 500, "dronecan": 150, "mavlink": 500}
QUICK |= {"gps_sentences": 60, "can": 30, "jitter_s": 0.5, "idle_s": 0.3, "faults": 3}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--quick", action="store_true", help="a few iterations of each: proves it starts (CI)"
    )
    n = QUICK if parser.parse_args(argv).quick else FULL
    print("## Decode throughput and CPU per protocol\n")
    print("| decoder | messages/s | CPU ms per 1000 messages |\n|---|---|---|")
    for name, rate, cpu in (
        nmea_rows(int(n["nmea"]))
        + ubx_rows(int(n["ubx"]))
        + visca_rows(int(n["visca"]))
        + dronecan_rows(int(n["dronecan"]))
        + mavlink_rows(int(n["mavlink"]))
    ):
        print(f"| {name} | {rate} | {cpu} |")
    print("\n## Latency, mock device → driver queue\n")
    print("| link | samples | median ms | p99 ms |\n|---|---|---|---|")
    for name, lat in (
        ("GPS fix over a pty (GGA ends the epoch)", gps_latency(int(n["gps_sentences"]))),
        ("esc.Status (2-frame transfer) over a virtual CAN bus", can_latency(int(n["can"]))),
    ):
        print(
            f"| {name} | {len(lat)} | {statistics.median(lat):.3f} | {np.percentile(lat, 99):.3f} |"
        )
    periods, cpu_ms_per_1000 = esc_jitter(n["jitter_s"])
    dev = np.abs(np.array(periods) - 20.0)
    print("\n## ESC command stream at 50 Hz on a virtual CAN bus\n")
    print(
        "| periods | median period ms | p99 |period − 20 ms| | max |period − 20 ms| | CPU ms per 1000 periods |"
    )
    print("|---|---|---|---|---|")
    print(
        f"| {len(periods)} | {statistics.median(periods):.3f} | {np.percentile(dev, 99):.3f} | {dev.max():.3f} | "
        f"{cpu_ms_per_1000:.0f} |"
    )
    print("\n## Health judged while running: the timer's cost\n")
    print("| process | health checks/s | CPU ms per s |\n|---|---|---|")
    for row in health_timer_cpu(n["idle_s"]):
        print("| " + " | ".join(row) + " |")
    to_listener, to_bus = failsafe_latency(int(n["faults"]))
    print("\n## A silent GPS → the health listener → neutral on the CAN bus\n")
    print("| from the silence deadline (last fix + 0.2 s) to | samples | median ms | p99 ms |")
    print("|---|---|---|---|")
    for name, lat in (
        ("the health listener (GPS lost)", to_listener),
        ("the neutral RawCommand read from a virtual CAN bus", to_bus),
    ):
        print(
            f"| {name} | {len(lat)} | {statistics.median(lat):.3f} | {np.percentile(lat, 99):.3f} |"
        )
    print(f"\n(machine: {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
