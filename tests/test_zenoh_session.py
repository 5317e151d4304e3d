"""zenoh sessions from config: scouting off, the named loopback endpoints, a real exchange."""

from __future__ import annotations

import json
import queue
import socket

from facadebot.capture.session import open_session, zenoh_config
from facadebot.config.schema import ZenohSection


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def loopback_pair() -> tuple[ZenohSection, ZenohSection]:
    """A listening and a connecting peer on 127.0.0.1, as every test and the simulator use."""
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    return ZenohSection(listen=[endpoint]), ZenohSection(connect=[endpoint])


def test_a_session_from_config_has_multicast_scouting_off_and_only_its_endpoints() -> None:
    listener, connector = loopback_pair()
    config = zenoh_config(listener)
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == listener.listen
    assert json.loads(config.get_json("mode")) == "peer"
    assert json.loads(zenoh_config(connector).get_json("connect/endpoints")) == connector.connect
    on = zenoh_config(ZenohSection(multicast_scouting=True))
    assert json.loads(on.get_json("scouting/multicast/enabled")) is True


def test_two_sessions_on_loopback_exchange_a_sample() -> None:
    listener, connector = loopback_pair()
    got: queue.Queue[bytes] = queue.Queue()
    with open_session(listener) as a, open_session(connector) as b:
        sub = a.declare_subscriber("facadebot/test/ping", lambda s: got.put(s.payload.to_bytes()))
        try:
            # Subscriptions propagate asynchronously: publish until one arrives.
            for _ in range(200):
                b.put("facadebot/test/ping", b"hello")
                try:
                    assert got.get(timeout=0.05) == b"hello"
                    break
                except queue.Empty:
                    continue
            else:
                raise AssertionError("no sample crossed the loopback link")
        finally:
            sub.undeclare()


def test_the_reconnection_backoff_lease_and_shared_memory_come_from_config() -> None:
    section = ZenohSection(
        mode="router", listen=["tcp/127.0.0.1:1"], retry_init_ms=50, retry_max_ms=400
    )
    config = zenoh_config(section)
    assert json.loads(config.get_json("mode")) == "router"
    assert json.loads(config.get_json("connect/retry")) == {
        "period_init_ms": 50,
        "period_max_ms": 400,
        "period_increase_factor": 1.5,
    }
    assert json.loads(config.get_json("transport/link/tx/lease")) == 10_000
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
    # A peer without listen endpoints listens nowhere (zenoh's default: every interface).
    assert json.loads(zenoh_config(ZenohSection()).get_json("listen/endpoints")) == []
