"""`facadebot probe ptz|esc|imu|camera` as a user runs them: the CLI in a subprocess, the mock
device in this process on the other end of a real pty, a UDP-multicast CAN bus, loopback UDP,
or a real video file."""

from __future__ import annotations

import asyncio
import json
import socket
import subprocess
import sys
import threading
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import cv2
import pytest

from facadebot.drivers.mock.pty_device import PtyDevice
from facadebot.drivers.mock.visca_camera import MockViscaCamera

from .host_traffic import TEST_CAN_GROUPS, TEST_CAN_PORTS
from .test_video_driver import write_video


@contextmanager
def in_background(make: Callable[[], Coroutine[Any, Any, None]]) -> Iterator[None]:
    """Run a mock device's coroutine on its own event loop in a thread for the ``with`` body."""
    loop = asyncio.new_event_loop()
    ready = threading.Event()
    task: list[asyncio.Task[None]] = []

    def serve() -> None:
        asyncio.set_event_loop(loop)

        async def main() -> None:
            task.append(asyncio.current_task())  # type: ignore[arg-type]
            ready.set()
            await make()

        try:
            loop.run_until_complete(main())
        except asyncio.CancelledError:
            pass
        finally:
            loop.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    assert ready.wait(10)
    try:
        yield
    finally:
        loop.call_soon_threadsafe(task[0].cancel)
        thread.join(10)


def probe(*args: str, timeout: float = 60) -> tuple[int, list[dict[str, Any]], str]:
    proc = subprocess.run(
        [sys.executable, "-m", "facadebot.cli", "probe", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    records = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    return proc.returncode, records, proc.stderr


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def test_probe_ptz_moves_and_reports_completion(tmp_path: Path) -> None:
    device = PtyDevice(tmp_path / "ptz0")
    camera = MockViscaCamera(device)
    try:
        with in_background(camera.run):
            code, records, err = probe(
                "ptz",
                "--port",
                str(device.path),
                "--pan-counts-per-deg",
                "10",
                "--tilt-counts-per-deg",
                "10",
                "--pan-deg",
                "30",
                "--tilt-deg",
                "-5",
                "--zoom",
                "1200",
                "--json",
                "--timeout",
                "10",
            )
    finally:
        device.close()
    assert code == 0, err
    kinds = [r["type"] for r in records]
    assert kinds == ["ptz_position", "ptz_move", "ptz_move", "ptz_position"]
    assert records[1]["command"] == "pan-tilt absolute"
    assert records[1]["completed"] is True
    assert (records[-1]["pan_deg"], records[-1]["tilt_deg"], records[-1]["zoom"]) == (
        30.0,
        -5.0,
        1200,
    )
    assert records[-1]["health"] == "ok"


def test_probe_ptz_fails_when_nothing_answers(tmp_path: Path) -> None:
    device = PtyDevice(tmp_path / "ptz0")
    try:
        code, records, err = probe("ptz", "--port", str(device.path), "--timeout", "0.5")
    finally:
        device.close()
    assert code == 1
    assert records == []
    assert "no answer from" in err


def test_probe_ptz_refuses_half_a_move(tmp_path: Path) -> None:
    code, _, err = probe("ptz", "--port", str(tmp_path / "none"), "--pan-deg", "10")
    assert code == 2
    assert "--pan-deg and --tilt-deg go together" in err


GROUP, PORT = TEST_CAN_GROUPS[0], TEST_CAN_PORTS[0]


def mock_can_nodes(state: dict[str, Any]) -> Callable[[], Coroutine[Any, Any, None]]:
    async def serve() -> None:
        from facadebot.drivers.can_bus import open_can_bus
        from facadebot.drivers.mock.dronecan_nodes import MockNode, run_nodes

        bus = open_can_bus("udp_multicast", GROUP, port=PORT)
        esc, servo = MockNode(bus, 20), MockNode(bus, 21)
        state.update(esc=esc, servo=servo)
        try:
            await run_nodes(bus, esc, servo)
        finally:
            bus.shutdown()

    return serve


def probe_esc(*args: str) -> tuple[int, list[dict[str, Any]], str]:
    """`probe esc` on the UDP-multicast bus the mock nodes are on."""
    return probe(
        "esc", "--interface", "udp_multicast", "--channel", GROUP, "--port", str(PORT), *args
    )


def test_probe_esc_shows_nodes_and_telemetry_over_a_shared_bus() -> None:
    state: dict[str, Any] = {}
    with in_background(mock_can_nodes(state)):
        code, records, err = probe_esc("--json", "--count", "14", "--timeout", "10")
    assert code == 0, err
    kinds = {r["type"] for r in records}
    assert kinds == {"node_status", "esc_status"}
    assert {r["node_id"] for r in records if r["type"] == "node_status"} <= {20, 21}
    assert any(r["node_id"] == 20 and r["type"] == "esc_status" for r in records)


def test_probe_esc_throttle_needs_yes_then_commands_and_neutrals() -> None:
    code, _, err = probe("esc", "--interface", "virtual", "--throttle", "0.2")
    assert code == 2
    assert "--yes" in err
    state: dict[str, Any] = {}
    with in_background(mock_can_nodes(state)):
        code, records, err = probe_esc(
            "--throttle",
            "0.2",
            "--steering",
            "-0.5",
            "--duration",
            "0.5",
            "--yes",
            "--json",
        )
        esc, servo = state["esc"], state["servo"]
    assert code == 0, err
    commands = [r for r in records if r["type"] == "esc_command"]
    assert commands[0]["throttle"] == 0.2
    assert commands[-1]["neutral"] is True
    assert max(esc.history) == pytest.approx(0.2, abs=1e-3)  # the ESC node got the throttle
    assert min(servo.history) == pytest.approx(-0.5, abs=1e-3)
    assert esc.history[-1] == 0.0  # and the neutral last


def test_probe_imu_prints_attitude_from_a_mavlink_board() -> None:
    from facadebot.drivers.mock.mavlink_board import MockMavlinkBoard

    port = free_udp_port()
    board = MockMavlinkBoard(("127.0.0.1", port), yaw_ned_deg=30.0)
    with in_background(board.run):
        code, records, err = probe(
            "imu", "--url", f"udpin:127.0.0.1:{port}", "--json", "--count", "30", "--timeout", "10"
        )
    assert code == 0, err
    attitudes = [r for r in records if r["type"] == "attitude" and r["source"] == "imu"]
    assert attitudes
    assert attitudes[-1]["heading_deg"] == pytest.approx(30.0, abs=0.01)  # NED yaw = heading
    assert attitudes[-1]["yaw_deg"] == pytest.approx(60.0, abs=0.01)  # ENU
    assert any(r["type"] == "yaw_rate" for r in records)
    assert board.intervals_us  # the probe asked for the streams


def test_probe_camera_reads_frames_and_saves_the_last(tmp_path: Path) -> None:
    video = tmp_path / "clip.avi"
    write_video(video, n=8)
    out = tmp_path / "last.png"
    code, records, err = probe(
        "camera", "--url", str(video), "--count", "5", "--json", "--save", str(out)
    )
    assert code == 0, err
    frames = [r for r in records if r["type"] == "camera_frame"]
    assert [f["index"] for f in frames] == [0, 1, 2, 3, 4]
    assert (frames[0]["width"], frames[0]["height"], frames[0]["channels"]) == (160, 120, 3)
    assert records[-1]["type"] == "camera_summary"
    image = cv2.imread(str(out))
    assert image is not None
    assert image.shape == (120, 160, 3)


def test_probe_camera_reads_an_mjpeg_stream_over_http() -> None:
    """The simulator's camera transport: MJPEG over HTTP on loopback, read through FFMPEG."""
    from facadebot.drivers.mock.mjpeg_server import MjpegServer, pattern_frame

    stop = threading.Event()
    with MjpegServer() as server:

        def pump() -> None:
            k = 0
            while not stop.wait(0.02):
                server.push(pattern_frame(k, 320, 240))
                k += 1

        pusher = threading.Thread(target=pump, daemon=True)
        pusher.start()
        try:
            code, records, err = probe("camera", "--url", server.url, "--count", "5", "--json")
        finally:
            stop.set()
            pusher.join()
    assert code == 0, err
    frames = [r for r in records if r["type"] == "camera_frame"]
    assert len(frames) == 5
    assert (frames[0]["width"], frames[0]["height"]) == (320, 240)


def test_probe_camera_fails_when_a_stream_never_answers() -> None:
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code, _, err = probe("camera", "--url", f"http://127.0.0.1:{port}/x.mjpg", "--timeout", "1")
    assert code == 1
    assert "no answer from" in err


@pytest.mark.parametrize(
    ("args", "problem"),
    [
        (
            ("gps", "--port", "/dev/ttyNOPE", "--timeout", "60"),
            "--port /dev/ttyNOPE: no such device",
        ),
        (("ptz", "--port", "/dev/ttyNOPE"), "--port /dev/ttyNOPE: no such device"),
        (("imu", "--port", "/dev/ttyNOPE"), "--port /dev/ttyNOPE: no such device"),
        (("imu", "--url", "bogus"), "'bogus': not a MAVLink connection"),
        (("imu", "--url", "tcp:127.0.0.1:5760"), "tcp: links are not supported"),
        (("esc", "--interface", "slcan", "--channel", "/dev/ttyNOPE"), "no such device"),
        (("esc", "--channel", "nocan7"), "--channel nocan7: no such CAN interface"),
        (("camera", "--url", "/dev/video-nope"), "--url /dev/video-nope: no such device or file"),
    ],
)
def test_probes_refuse_devices_that_are_not_there_at_once(
    cli: Callable[..., Any], args: tuple[str, ...], problem: str
) -> None:
    """Bad input, exit 2 and one line — not a wait for a device that cannot answer."""
    result = cli("probe", *args)
    assert result.code == 2, result.err
    assert problem in result.err
    assert len(result.err.strip().splitlines()) == 1


def test_probe_gps_refuses_what_is_not_a_serial_port_and_a_nonstandard_baud(
    cli: Callable[..., Any], tmp_path: Path
) -> None:
    plain = tmp_path / "not-a-tty"
    plain.write_text("")
    result = cli("probe", "gps", "--port", plain)
    assert result.code == 2
    assert "not a serial device" in result.err
    device = PtyDevice(tmp_path / "gps0")
    try:
        result = cli("probe", "gps", "--port", device.path, "--baud", "9601")
    finally:
        device.close()
    assert result.code == 2
    assert "--baud: must be one of 1200, 2400" in result.err


def test_probe_gps_help_names_every_format_it_decodes(cli: Callable[..., Any]) -> None:
    result = cli("probe", "gps", "--help")
    assert result.code == 0
    text = " ".join(result.out.split())
    assert "NMEA 0183 sentences, u-blox UBX NAV-PVT and SiRF binary frames" in text
    listing = " ".join(cli("probe", "--help").out.split())
    assert "(NMEA 0183, u-blox UBX or SiRF binary)" in listing
