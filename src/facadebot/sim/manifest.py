"""What a running simulator tells its users: the device manifest and a robot config.

``OUT/devices.json`` (:func:`manifest`), written once every device is up (the readiness
handshake; written to a temporary file and renamed, so a reader never sees half of it)::

    {"version": 1, "pid": …, "scenario": "nominal", "seed": 0,
     "world": {"file": "OUT/world.geojson", "target": "sample/hall-a", "target_name": "Hall A",
               "origin_lat_deg": …, "origin_lon_deg": …, "proj": "+proj=tmerc …"},
     "start": {"x_m": …, "y_m": …, "yaw_deg": …},
     "gps": {"port": "OUT/gps", "baud": 9600, "rate_hz": 5.0},
     "ptz": {"port": "OUT/ptz", "baud": 9600, "address": 1, "pan_counts_per_deg": 14.4,
             "tilt_counts_per_deg": 14.4},
     "can": {"interface": "udp_multicast", "channel": "239.74.163.2", "port": 43114, "hop_limit": 0,
             "esc_node_id": 20, "servo_node_id": 21, "esc_index": 0, "servo_actuator_id": 0},
     "imu": {"url": "udpin:127.0.0.1:PORT"},        # the daemon listens, the board sends
     "video": {"url": "http://127.0.0.1:PORT/stream.mjpg", "rate_hz": 10.0,
               "width": 640, "height": 480},
     "control": {"socket": "OUT/control.sock"},
     "truth": "OUT/truth.jsonl", "robot_config": "OUT/robot.toml"}

``OUT/robot.toml`` (:func:`robot_config`): a complete config for the onboard daemon pointing at
those devices — the world file and target with the simulator's frame origin (so both use one
local frame), the camera, vehicle and planning sections the simulator runs with, the GPS and
PTZ ptys, the CAN group (udp_multicast, TTL 0), the IMU's ``udpin`` URL, the video URL, a
loopback ground station and zenoh endpoint, and the spool (and, with a ``[runtime]`` section
in the schema, the daemon's state directory) inside OUT. It is validated against the schema
before it is written.
"""

from __future__ import annotations

import json
import math
import os
import shlex
from pathlib import Path
from typing import Any

import tomli_w

from facadebot import timebase
from facadebot.config import RobotConfig, SimConfig, validate_config
from facadebot.world import World

MANIFEST_VERSION = 1


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def manifest(
    out: Path,
    *,
    world: World,
    world_file: Path,
    config: SimConfig,
    scenario: str,
    start: tuple[float, float, float],
    imu_port: int,
    video_url: str,
    ptz_counts_per_deg: tuple[float, float],
) -> dict[str, Any]:
    """The device manifest (see the module docstring)."""
    sim, cam = config.sim, config.camera
    frame = world.frame
    return {
        "version": MANIFEST_VERSION,
        "pid": os.getpid(),
        "scenario": scenario,
        "seed": sim.seed,
        "world": {
            "file": str(world_file),
            "target": world.target.ident,
            "target_name": world.target.name,
            **frame.describe(),
        },
        "start": {"x_m": start[0], "y_m": start[1], "yaw_deg": math.degrees(start[2])},
        "gps": {"port": str(out / "gps"), "baud": 9600, "rate_hz": sim.gps_rate_hz},
        "ptz": {
            "port": str(out / "ptz"),
            "baud": 9600,
            "address": 1,
            "pan_counts_per_deg": ptz_counts_per_deg[0],
            "tilt_counts_per_deg": ptz_counts_per_deg[1],
        },
        "can": {
            "interface": "udp_multicast",
            "channel": sim.can_channel,
            "port": sim.can_port,
            "hop_limit": 0,
            "esc_node_id": sim.esc_node_id,
            "servo_node_id": sim.servo_node_id,
            "esc_index": 0,
            "servo_actuator_id": 0,
        },
        "imu": {"url": f"udpin:127.0.0.1:{imu_port}"},
        "video": {
            "url": video_url,
            "rate_hz": sim.camera_rate_hz,
            "width": cam.width_px,
            "height": cam.height_px,
        },
        "control": {"socket": str(out / "control.sock")},
        "truth": str(out / "truth.jsonl"),
        "robot_config": str(out / "robot.toml"),
        # The clock the daemon must run on (its environment: timebase.Timebase.environ).
        "time": timebase.process().environ(),
    }


def robot_config(
    devices: dict[str, Any], config: SimConfig, out: Path, zenoh_port: int
) -> RobotConfig:
    """The daemon's config for the devices of ``devices`` (see the module docstring)."""
    w = devices["world"]
    data: dict[str, Any] = {
        "world": {
            "footprints": w["file"],
            "target": w["target"],
            "origin_lat_deg": w["origin_lat_deg"],
            "origin_lon_deg": w["origin_lon_deg"],
            "default_height_m": config.world.default_height_m,
            "level_height_m": config.world.level_height_m,
        },
        "planning": config.planning.model_dump(mode="json"),
        "camera": config.camera.model_dump(mode="json"),
        "vehicle": config.vehicle.model_dump(mode="json"),
        "ekf": {
            **config.ekf.model_dump(mode="json"),
            "declination_deg": config.sim.magnetic_declination_deg,
        },
        "devices": {
            "gps": {"port": devices["gps"]["port"], "baud": devices["gps"]["baud"]},
            "ptz": {
                "port": devices["ptz"]["port"],
                "baud": devices["ptz"]["baud"],
                "address": devices["ptz"]["address"],
                "pan_counts_per_deg": devices["ptz"]["pan_counts_per_deg"],
                "tilt_counts_per_deg": devices["ptz"]["tilt_counts_per_deg"],
            },
            "can": {
                "interface": "udp_multicast",
                "channel": devices["can"]["channel"],
                "port": devices["can"]["port"],
                "hop_limit": 0,
                "esc_index": devices["can"]["esc_index"],
                "servo_actuator_id": devices["can"]["servo_actuator_id"],
            },
            "imu": {"url": devices["imu"]["url"]},
            "video": {"source": devices["video"]["url"]},
        },
        "gcs": {"url": "udpout:127.0.0.1:14550"},
        "zenoh": {
            "mode": "peer",
            "listen": [f"tcp/127.0.0.1:{zenoh_port}"],
            "multicast_scouting": False,
        },
        "spool": {"dir": str(out / "spool")},
        "logging": {"level": "info"},
    }
    if "runtime" in RobotConfig.model_fields:  # the daemon's own state, where it has a section
        data["runtime"] = {"state_dir": str(out / "state")}
    return validate_config(RobotConfig, data, source=str(out / "robot.toml"))


def robot_toml(config: RobotConfig) -> str:
    """``robot.toml``'s text, with a header saying where it came from."""
    header = (
        "# Written by `facadebot sim devices`: the onboard daemon's config for the simulated\n"
        "# devices of this run (see devices.json). Valid only while that simulator runs.\n\n"
    )
    return header + tomli_w.dumps(config.model_dump(mode="json", exclude_none=True))


def write_outputs(out: Path, devices: dict[str, Any], robot: RobotConfig) -> None:
    """``robot.toml`` first, then ``devices.json`` (whose appearance says: ready)."""
    write_atomic(out / "robot.toml", robot_toml(robot))
    write_atomic(out / "devices.json", json.dumps(devices, indent=2) + "\n")


def probe_commands(devices: dict[str, Any]) -> list[tuple[str, str]]:
    """(device, command) pairs: how to point each ``facadebot probe`` at the devices."""
    q = shlex.quote
    gps, ptz, can, imu, video = (devices[k] for k in ("gps", "ptz", "can", "imu", "video"))
    return [
        ("gps", f"facadebot probe gps --port {q(gps['port'])} --baud {gps['baud']}"),
        (
            "ptz",
            f"facadebot probe ptz --port {q(ptz['port'])} --pan-counts-per-deg "
            f"{ptz['pan_counts_per_deg']:g} --tilt-counts-per-deg {ptz['tilt_counts_per_deg']:g} "
            "--pan-deg 20 --tilt-deg 10",
        ),
        (
            "esc",
            f"facadebot probe esc --interface udp_multicast --channel {can['channel']} "
            f"--port {can['port']} --throttle 0.2 --duration 2 --yes",
        ),
        ("imu", f"facadebot probe imu --url {imu['url']} --count 20"),
        ("camera", f"facadebot probe camera --url {video['url']} --count 20 --save frame.png"),
    ]
