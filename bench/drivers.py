"""Benchmark: driver throughput, latency and timing.

- NMEA decode throughput (framing + decoding + epoch assembly) of our codec against pynmea2
  parsing the same sentences (pynmea2 does no framing or assembly, so it is a lower bound);
- mock → driver latency of GPS fixes over a real pty (median, p99);
- period jitter of the 50 Hz ESC command stream on a python-can virtual bus (p50, p99,
  max deviation from 20 ms), and CPU time per 1000 command periods.

Run: ``make bench`` (or ``python bench/drivers.py``).
"""

from __future__ import annotations

import asyncio
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from facadebot.drivers.esc import EscDriver
from facadebot.drivers.gps import GpsDriver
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


def nmea_rows() -> list[list[str]]:
    import pynmea2

    data = sentences(20000)
    t0 = time.perf_counter()
    framer, asm = NmeaFramer(), FixAssembler()
    n = 0
    for k in range(0, len(data), 4096):  # as the driver gets it: reads of up to 4 KiB
        for body in framer.feed(data[k : k + 4096]):
            asm.push(body, 0)
            n += 1
    ours = n / (time.perf_counter() - t0)
    lines = data.decode().splitlines()
    t0 = time.perf_counter()
    for line in lines:
        pynmea2.parse(line, check=True)
    base = len(lines) / (time.perf_counter() - t0)
    return [
        ["our codec (frame + decode + assemble)", f"{ours:,.0f}"],
        ["pynmea2.parse (decode only)", f"{base:,.0f}"],
    ]


def gps_latency() -> list[float]:
    async def main() -> list[float]:
        folder = Path(tempfile.mkdtemp())
        device = PtyDevice(folder / "gps0")
        driver = GpsDriver(str(device.path), 9600)
        started = asyncio.Event()
        lat: list[float] = []
        data = sentences(400).splitlines(keepends=True)
        async with asyncio.TaskGroup() as tg:
            task = tg.create_task(driver.run(started))
            await started.wait()
            for k in range(0, len(data), 2):
                device.write(data[k + 1])  # RMC, then the GGA that completes the epoch
                t0 = time.perf_counter()
                device.write(data[k])
                async with asyncio.timeout(5.0):
                    await driver.queue.get()
                lat.append((time.perf_counter() - t0) * 1000)
            task.cancel()
        device.close()
        return lat

    return asyncio.run(main())


def esc_jitter(seconds: float = 4.0) -> tuple[list[float], float]:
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


def main() -> None:
    print("## NMEA decode throughput (sentences per second)\n")
    print("| decoder | sentences/s |\n|---|---|")
    for name, rate in nmea_rows():
        print(f"| {name} | {rate} |")
    lat = gps_latency()
    print("\n## GPS fix latency, mock → driver queue over a pty\n")
    print(
        f"| samples | median ms | p99 ms |\n|---|---|---|\n| {len(lat)} | {statistics.median(lat):.3f} | "
        f"{np.percentile(lat, 99):.3f} |"
    )
    periods, cpu_ms_per_1000 = esc_jitter()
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
    print(f"\n(machine: {os.cpu_count()} cores)")


if __name__ == "__main__":
    main()
