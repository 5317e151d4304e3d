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
import logging

import zenoh

from facadebot.config.schema import ZenohSection

log = logging.getLogger(__name__)


def zenoh_config(section: ZenohSection) -> zenoh.Config:
    """The zenoh configuration of ``section`` (mode, scouting, endpoints, reconnection
    backoff, link lease, shared memory)."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(section.mode))
    config.insert_json5("scouting/multicast/enabled", json.dumps(section.multicast_scouting))
    # Always set: with none, a zenoh peer listens on every interface and tells the peers it
    # meets (through a router's gossip) to connect to each of its addresses.
    config.insert_json5("listen/endpoints", json.dumps(section.listen))
    if section.connect:
        config.insert_json5("connect/endpoints", json.dumps(section.connect))
    # The whole object: zenoh refuses one inner key of connect/retry alone (its default is null).
    retry = {
        "period_init_ms": section.retry_init_ms,
        "period_max_ms": section.retry_max_ms,
        "period_increase_factor": section.retry_factor,
    }
    config.insert_json5("connect/retry", json.dumps(retry))
    config.insert_json5("transport/link/tx/lease", json.dumps(section.lease_ms))
    config.insert_json5("transport/shared_memory/enabled", json.dumps(section.shared_memory))
    return config


def open_session(section: ZenohSection) -> zenoh.Session:
    """Open a session (close it, or use it as a context manager: a process that exits with a
    callback subscriber still declared hangs)."""
    return zenoh.open(zenoh_config(section))


def close_session(session: zenoh.Session) -> None:
    """Close ``session``; one already closed, or failing to close, is logged, not raised."""
    try:
        session.close()  # type: ignore[no-untyped-call]
    except zenoh.ZError as err:
        log.warning("zenoh session close: %s", err)
