"""zenoh sessions opened from the ``[zenoh]`` section of a config: one place that turns it
into a ``zenoh.Config``.

zenoh's own defaults find peers by UDP multicast scouting on every interface and, in peer
mode, listen on every address. facadebot turns multicast scouting off unless
``multicast_scouting = true`` and uses the endpoints the section names, so a session meets
exactly the peers and routers it is told about — on the robot, the worker's router; in tests,
benchmarks and the simulator, ``tcp/127.0.0.1`` endpoints, so nothing leaves the host.
"""

from __future__ import annotations

import json

import zenoh

from facadebot.config.schema import ZenohSection


def zenoh_config(section: ZenohSection) -> zenoh.Config:
    """The zenoh configuration of ``section`` (mode, scouting, endpoints)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(section.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(section.multicast_scouting))
    if section.listen:
        config.insert_json5("listen/endpoints", json.dumps(section.listen))
    if section.connect:
        config.insert_json5("connect/endpoints", json.dumps(section.connect))
    return config


def open_session(section: ZenohSection) -> zenoh.Session:
    """Open a session (close it, or use it as a context manager: a process that exits with a
    callback subscriber still declared hangs)."""
    return zenoh.open(zenoh_config(section))
