"""Benchmark: the ground-station link (facadebot.runtime.gcs) on loopback UDP.

The link runs in a child process (``--serve``: :class:`GcsLink` with the tests' recording
vehicle in AUTO, armed, its mission index advancing with MISSION_ITEM_REACHED every 0.5 s,
telemetry flowing); this process is the ground station (pymavlink, MAVLink 2).

- command → COMMAND_ACK latency, p50 / p99 / max, for MAV_CMD_DO_PAUSE_CONTINUE (a vehicle
  call and an immediate HEARTBEAT) and MAV_CMD_REQUEST_MESSAGE (HOME_POSITION, link only),
  against the baseline of a UDP echo on the same child's event loop (target p99 ≤ 50 ms);
- telemetry bandwidth in bytes/s at the default rates and at MAVProxy's REQUEST_DATA_STREAM
  4 Hz, signed and not: computed from the streamed frames' sizes, and measured at the client
  (which also counts the running mission's MISSION_CURRENT and MISSION_ITEM_REACHED, every
  0.5 s here), against a 57,600-baud radio (5,760 bytes/s at 8N1);
- frames accepted out of 10,000 hostile ones with signing on — unsigned and wrongly signed
  frames of random known message ids with random payloads (valid CRC, so they reach the
  signature check), replays of correctly signed commands, and garbage — counted as vehicle
  calls, replies and the link's ``acted_on`` (target 0), while correctly signed commands in
  between are still answered.

Run: ``make bench`` (or ``python bench/gcs.py``; ``--quick`` for CI).
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import hashlib
import json
import logging
import os
import random
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for tests.gcs_support

from pymavlink.dialects.v20 import all as mavlink
from tests.gcs_support import GcsClient, RecordingVehicle

from facadebot.config.schema import GcsSection
from facadebot.runtime import gcs_codec as codec
from facadebot.runtime.gcs import GcsLink, Mode
from facadebot.runtime.gcs_signing import make_key_file, passphrase_key, read_key_file

RADIO_BYTES_PER_S = 57_600 / 10  # 8N1: ten bits on the wire per byte


# --------------------------------------------------------------------------- the child


async def serve(key_path: str | None) -> None:
    logging.basicConfig(level=logging.ERROR)  # not the "signing off" warning, every run
    vehicle = RecordingVehicle()
    vehicle.update(mode=Mode.AUTO, armed=True, mission_index=0)
    config = GcsSection(url="udpin:127.0.0.1:0", signing_key=Path(key_path) if key_path else None)
    link = GcsLink(config, vehicle)
    loop = asyncio.get_running_loop()

    class Echo(asyncio.DatagramProtocol):
        def connection_made(self, transport: Any) -> None:
            self.transport = transport

        def datagram_received(self, data: bytes, addr: Any) -> None:
            self.transport.sendto(data, addr)

    echo, _ = await loop.create_datagram_endpoint(Echo, local_addr=("127.0.0.1", 0))
    reader = asyncio.StreamReader()
    await loop.connect_read_pipe(lambda: asyncio.StreamReaderProtocol(reader), sys.stdin)

    async def mission() -> None:
        n = len(vehicle.mission_value.waypoints)
        while True:
            await asyncio.sleep(0.5)
            index = (vehicle.status_value.mission_index or 0) % n
            link.item_reached(index)
            vehicle.update(mission_index=(index + 1) % n)

    started = asyncio.Event()
    async with asyncio.TaskGroup() as tg:
        task = tg.create_task(link.run(started))
        mover = tg.create_task(mission())
        await started.wait()
        assert link.local_address is not None
        print(
            json.dumps({"port": link.local_address[1], "echo": echo.get_extra_info("sockname")[1]}),
            flush=True,
        )
        while line := await reader.readline():
            if line.strip() == b"stats":
                counters = dataclasses.asdict(link.state().counters)
                calls = sum(1 for c in vehicle.calls if type(c).__name__ == "VehicleCommand")
                others = len(vehicle.calls) - calls
                print(
                    json.dumps({**counters, "vehicle_commands": calls, "vehicle_other": others}),
                    flush=True,
                )
        task.cancel()
        mover.cancel()
    echo.close()


class Child:
    def __init__(self, key_path: str | None) -> None:
        self.key_path = key_path

    async def __aenter__(self) -> Child:
        args = [sys.executable, __file__, "--serve"] + (
            ["--key", self.key_path] if self.key_path else []
        )
        self.proc = await asyncio.create_subprocess_exec(
            *args, stdin=asyncio.subprocess.PIPE, stdout=asyncio.subprocess.PIPE
        )
        assert self.proc.stdout is not None
        ports = json.loads(await self.proc.stdout.readline())
        self.port, self.echo = int(ports["port"]), int(ports["echo"])
        return self

    async def stats(self) -> dict[str, int]:
        assert self.proc.stdin is not None
        assert self.proc.stdout is not None
        self.proc.stdin.write(b"stats\n")
        await self.proc.stdin.drain()
        return dict(json.loads(await self.proc.stdout.readline()))

    async def __aexit__(self, *exc: object) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        try:
            async with asyncio.timeout(10):
                await self.proc.wait()
        except TimeoutError:
            self.proc.kill()
            await self.proc.wait()


# --------------------------------------------------------------------------- latency


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


async def latency(n: int) -> list[list[str]]:
    rows = []
    async with Child(None) as child:
        gcs = GcsClient()
        await gcs.open(("127.0.0.1", child.port))
        gcs.heartbeat()
        await gcs.recv("HEARTBEAT", within_s=5)
        samples: dict[str, list[float]] = {"pause": [], "request": [], "echo": []}
        for k in range(n):
            t0 = time.perf_counter()
            await gcs.command(mavlink.MAV_CMD_DO_PAUSE_CONTINUE, float(k % 2))
            samples["pause"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            await gcs.command(mavlink.MAV_CMD_REQUEST_MESSAGE, 242.0, component=0)
            samples["request"].append(time.perf_counter() - t0)
            await asyncio.sleep(0.002)
        gcs.close()
        # the baseline: a datagram echoed by the child's event loop, no MAVLink
        loop = asyncio.get_running_loop()
        got: asyncio.Queue[bytes] = asyncio.Queue()

        class Back(asyncio.DatagramProtocol):
            def datagram_received(self, data: bytes, addr: Any) -> None:
                got.put_nowait(data)

        transport, _ = await loop.create_datagram_endpoint(Back, local_addr=("127.0.0.1", 0))
        for _ in range(n):
            t0 = time.perf_counter()
            transport.sendto(b"x" * 41, ("127.0.0.1", child.echo))
            await asyncio.wait_for(got.get(), 5)
            samples["echo"].append(time.perf_counter() - t0)
            await asyncio.sleep(0.002)
        transport.close()
    names = {
        "pause": "DO_PAUSE_CONTINUE → ACK (vehicle call)",
        "request": "REQUEST_MESSAGE HOME → ACK (link only)",
        "echo": "baseline: UDP echo on the child's loop",
    }
    for key, name in names.items():
        ms = [s * 1e3 for s in samples[key]]
        rows.append(
            [
                name,
                str(len(ms)),
                f"{statistics.median(ms):.2f}",
                f"{percentile(ms, 0.99):.2f}",
                f"{max(ms):.2f}",
            ]
        )
    return rows


# --------------------------------------------------------------------------- bandwidth


def computed_bandwidth(rate_hz: float, signed: bool) -> float:
    """Bytes/s from the frames' sizes: HEARTBEAT at 1 Hz, each streamed message at rate_hz."""
    vehicle = RecordingVehicle()
    vehicle.update(mode=Mode.AUTO, armed=True, mission_index=1)
    status = vehicle.status_value
    items, seqs = codec.mission_items(vehicle.mission_value)
    mav = mavlink.MAVLink(None, 1, 1)
    if signed:
        mav.signing.secret_key = b"k" * 32
        mav.signing.sign_outgoing = True
    msgs = [
        codec.sys_status(status, 0, 0),
        codec.gps_raw_int(status, 0),
        codec.global_position_int(status, 0, vehicle.mission_value.home),
        codec.local_position_ned(status, 0),
        codec.attitude(status, 0),
        codec.vfr_hud(status),
        codec.mission_current(status, seqs, len(items)),
    ]
    heartbeat = len(codec.heartbeat(status, "generic").pack(mav))
    return heartbeat + rate_hz * sum(len(m.pack(mav)) for m in msgs)


async def measured_bandwidth(key_path: str | None, rate_hz: float | None, window_s: float) -> float:
    key = read_key_file(Path(key_path)) if key_path else None
    async with Child(key_path) as child:
        gcs = GcsClient(key)
        await gcs.open(("127.0.0.1", child.port))
        gcs.heartbeat()
        await gcs.recv("HEARTBEAT", within_s=5)
        if rate_hz is not None:  # as MAVProxy does 13.6 s after connecting
            gcs.send(mavlink.MAVLink_request_data_stream_message(1, 1, 0, int(rate_hz), 1))
        await asyncio.sleep(1.0)
        start, t0 = gcs.bytes_in, time.perf_counter()
        while time.perf_counter() - t0 < window_s:
            gcs.heartbeat()  # a ground station's own 1 Hz heartbeat (not counted: inbound)
            await asyncio.sleep(1.0)
        rate = (gcs.bytes_in - start) / (time.perf_counter() - t0)
        gcs.close()
    return rate


# --------------------------------------------------------------------------- fuzzing


def frame(msg_id: int, payload: bytes, seq: int, key: bytes | None, timestamp: int) -> bytes:
    """A MAVLink 2 frame with a valid CRC, unsigned or signed with ``key`` (link id 7)."""
    flags = mavlink.MAVLINK_IFLAG_SIGNED if key is not None else 0
    header = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        flags,
        0,
        seq & 0xFF,
        255,
        190,
        msg_id & 0xFFFF,
        msg_id >> 16,
    )
    crc = mavlink.x25crc(header[1:] + payload)
    crc.accumulate(bytes([mavlink.mavlink_map[msg_id].crc_extra]))
    body = header + payload + struct.pack("<H", crc.crc)
    if key is None:
        return body
    signed = body + bytes([7]) + timestamp.to_bytes(6, "little")
    return signed + hashlib.sha256(key + signed).digest()[:6]


async def fuzz(total: int, key_path: str) -> list[list[str]]:
    key = read_key_file(Path(key_path))
    wrong = passphrase_key("a guess at the robot's passphrase")
    rng = random.Random(20240914)
    ids = sorted(mavlink.mavlink_map)
    commands = [
        mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
        mavlink.MAVLINK_MSG_ID_COMMAND_INT,
        mavlink.MAVLINK_MSG_ID_SET_MODE,
        mavlink.MAVLINK_MSG_ID_PARAM_SET,
        mavlink.MAVLINK_MSG_ID_MANUAL_CONTROL,
        mavlink.MAVLINK_MSG_ID_MISSION_COUNT,
        mavlink.MAVLINK_MSG_ID_SETUP_SIGNING,
    ]
    kinds = {"unsigned": 0, "wrongly signed": 0, "replayed": 0, "garbage": 0}
    async with Child(key_path) as child:
        gcs = GcsClient(key)
        await gcs.open(("127.0.0.1", child.port))
        gcs.heartbeat()
        await gcs.recv("HEARTBEAT", within_s=5)
        before = await child.stats()
        replays: list[bytes] = []
        answered = 0
        ts = int((time.time() - 1420070400) * 100_000)
        for k in range(total):
            kind = ("unsigned", "wrongly signed", "replayed", "garbage")[k % 4]
            msg_id = rng.choice(commands) if rng.random() < 0.5 else rng.choice(ids)
            length = mavlink.mavlink_map[msg_id].unpacker.size
            payload = bytes(rng.randrange(256) for _ in range(rng.randrange(1, length + 1)))
            if kind == "unsigned":
                data = frame(msg_id, payload, k, None, 0)
            elif kind == "wrongly signed":
                data = frame(msg_id, payload, k, wrong, ts + k * 10)
            elif kind == "replayed" and replays:
                data = replays[rng.randrange(len(replays))]
            else:
                kind = "garbage"
                data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 280)))
            kinds[kind] += 1
            gcs.send_raw(data)
            if k % 500 == 0:
                # a correctly signed command: answered, and kept to be replayed later
                msg = mavlink.MAVLink_command_long_message(
                    1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 242, 0, 0, 0, 0, 0, 0
                )
                good = msg.pack(gcs.mav)
                gcs.drain()
                gcs.send_raw(good)
                await gcs.recv("COMMAND_ACK", within_s=5)
                answered += 1
                replays.append(good)
            if k % 25 == 0:
                await asyncio.sleep(0.002)  # let the child drain: a full socket buffer drops
        await asyncio.sleep(0.5)
        gcs.drain()
        after = await child.stats()
        acks_after = [m for m in gcs.seen if m.get_type() == "COMMAND_ACK"]
        gcs.close()
    d = {k: after[k] - before[k] for k in after}
    # what was not the answered good commands: each of those is one acted_on and one command
    acted = d["acted_on"] - answered
    processed = d["unsigned_ignored"] + d["bad_signature"] + d["bad_data"] + d["unknown_ignored"]
    rows = [
        ["hostile frames sent", str(total), ", ".join(f"{v} {k}" for k, v in kinds.items())],
        [
            "counted by the link",
            str(processed),
            f"unsigned {d['unsigned_ignored']}, bad signature {d['bad_signature']}, bad data {d['bad_data']} (a garbage datagram can hold several), unknown id {d['unknown_ignored']}",
        ],
        [
            "acted on (target 0)",
            str(acted),
            "messages that made the link reply or call the vehicle",
        ],
        [
            "vehicle calls from them",
            str(d["vehicle_commands"] + d["vehicle_other"]),
            "commands, manual input, settings",
        ],
        ["ACKs not for our good commands", str(len(acks_after) - answered), ""],
        [
            "correctly signed commands answered",
            f"{answered}/{answered}",
            "interleaved, one per 500",
        ],
    ]
    return rows


# --------------------------------------------------------------------------- main


def table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), rule, *map(line, rows)])


async def main(quick: bool) -> None:
    n = 100 if quick else 1000
    window = 2.0 if quick else 10.0
    fuzz_n = 2000 if quick else 10_000
    with tempfile.TemporaryDirectory() as tmp:
        key_path = os.path.join(tmp, "gcs.key")
        make_key_file(Path(key_path))
        print(
            f"command → COMMAND_ACK latency, ms ({n} each; the link in a child process; target p99 ≤ 50 ms)"
        )
        print(table(["what", "n", "p50", "p99", "max"], await latency(n)))
        print()
        print(
            f"telemetry bandwidth, bytes/s (measured over {window:g} s at the client) vs a 57,600-baud radio ({RADIO_BYTES_PER_S:.0f} B/s)"
        )
        rows = []
        for label, rate in (("default (1 Hz each)", None), ("MAVProxy's 4 Hz streams", 4.0)):
            for signed in (False, True):
                computed = computed_bandwidth(rate or codec.DEFAULT_RATE_HZ, signed)
                measured = await measured_bandwidth(key_path if signed else None, rate, window)
                rows.append(
                    [
                        label,
                        "yes" if signed else "no",
                        f"{computed:.0f}",
                        f"{measured:.0f}",
                        f"{100 * measured / RADIO_BYTES_PER_S:.1f} %",
                    ]
                )
        print(table(["rates", "signed", "computed", "measured", "of the radio"], rows))
        print()
        print(f"signing on: hostile frames accepted out of {fuzz_n} (target 0)")
        print(table(["", "count", "detail"], await fuzz(fuzz_n, key_path)))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer samples (CI)")
    parser.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--key", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        asyncio.run(serve(args.key))
    else:
        asyncio.run(main(args.quick))
