"""The CAN buses facadebot opens keep their frames on this host unless told otherwise."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path
from typing import Any

import can
import pytest

from facadebot.config.schema import DevicesSection
from facadebot.drivers.can_bus import can_bus_kwargs, open_can_bus
from facadebot.drivers.factory import drivers_from_config

from .host_traffic import TEST_CAN_GROUPS, TEST_CAN_PORTS

GROUP, PORT = TEST_CAN_GROUPS[2], TEST_CAN_PORTS[2]


def multicast_ttl(bus: Any) -> int:
    """The IPv4 multicast TTL the bus's socket sends with, read back from the kernel."""
    sock: socket.socket = bus._multicast._socket  # python-can 4.x: GeneralPurposeUdpMulticastBus
    return sock.getsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL)


def test_udp_multicast_defaults_to_ttl_zero_and_still_delivers_on_this_host() -> None:
    sender = open_can_bus("udp_multicast", GROUP, port=PORT)
    receiver = open_can_bus("udp_multicast", GROUP, port=PORT)
    try:
        assert multicast_ttl(sender) == 0
        frame = can.Message(arbitration_id=0x1E04060A, data=b"\x00\x01\x02", is_extended_id=True)
        sender.send(frame)
        got = receiver.recv(timeout=2.0)
        assert got is not None
        assert (got.arbitration_id, bytes(got.data)) == (0x1E04060A, b"\x00\x01\x02")
    finally:
        sender.shutdown()
        receiver.shutdown()


def test_a_bus_on_another_port_does_not_hear_one_on_the_same_group() -> None:
    sender = open_can_bus("udp_multicast", GROUP, port=PORT)
    other = open_can_bus("udp_multicast", GROUP, port=PORT + 1000)
    try:
        sender.send(can.Message(arbitration_id=7, data=b"\x01", is_extended_id=True))
        assert other.recv(timeout=0.3) is None
    finally:
        sender.shutdown()
        other.shutdown()


def test_hop_limit_is_passed_only_to_udp_multicast() -> None:
    assert can_bus_kwargs("udp_multicast", GROUP, hop_limit=3)["hop_limit"] == 3
    assert can_bus_kwargs("udp_multicast", GROUP, port=PORT)["port"] == PORT
    assert "hop_limit" not in can_bus_kwargs("socketcan", "can0", hop_limit=3)
    assert can_bus_kwargs("slcan", "/dev/ttyACM0", bitrate=500_000)["bitrate"] == 500_000
    with pytest.raises(ValueError, match="unknown CAN interface 'pcan'"):
        can_bus_kwargs("pcan", "x")


@pytest.mark.parametrize(("configured", "expected"), [(None, 0), (2, 2)])
def test_the_esc_driver_opens_its_bus_with_the_configured_hop_limit(
    configured: int | None, expected: int
) -> None:
    can_section: dict[str, Any] = {"interface": "udp_multicast", "channel": GROUP, "port": PORT}
    if configured is not None:
        can_section["hop_limit"] = configured
    esc = drivers_from_config(DevicesSection.model_validate({"can": can_section})).esc

    async def open_and_read() -> int:
        await esc.open()
        try:
            return multicast_ttl(esc._bus)
        finally:
            esc.close()

    assert asyncio.run(open_and_read()) == expected


def test_the_host_traffic_guard_counts_every_interface_but_loopback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from . import host_traffic

    def counters(**tx: int) -> None:
        for name, n in tx.items():
            (tmp_path / name / "statistics").mkdir(parents=True, exist_ok=True)
            (tmp_path / name / "statistics" / "tx_packets").write_text(f"{n}\n")

    monkeypatch.setattr(host_traffic, "NET", tmp_path)
    monkeypatch.setattr(host_traffic, "TEST_CAN_GROUPS", ())
    counters(lo=10, eth0=100, wlan0=7)
    guard = host_traffic.HostTrafficGuard()
    guard.begin()
    counters(lo=90_000, eth0=100 + host_traffic.SLACK_PACKETS, wlan0=7)
    assert guard.grown() == {"eth0": host_traffic.SLACK_PACKETS}
    assert guard.end() is None  # loopback traffic and the IGMP slack are fine
    guard.begin()
    counters(eth0=100 + 2 * host_traffic.SLACK_PACKETS, wlan0=8)
    problem = guard.end()
    assert problem is not None
    assert f"sent {host_traffic.SLACK_PACKETS + 1} packets off this machine" in problem
    assert "eth0 +6, wlan0 +1" in problem


def test_the_guard_tells_membership_reports_from_traffic() -> None:
    from .host_traffic import classify

    eth = bytes(12)

    def ipv4(proto: int, dst: str, payload: bytes = b"") -> bytes:
        import socket

        header = (
            bytes([0x45, 0, 0, 0, 0, 0, 0, 0, 1, proto, 0, 0]) + bytes(4) + socket.inet_aton(dst)
        )
        return eth + b"\x08\x00" + header + payload

    assert classify(ipv4(2, "224.0.0.22")) == "IGMP"
    assert classify(ipv4(17, "192.0.2.7", b"\x1f\x90\x1c\xe2")) == "UDP → 192.0.2.7:7394"
    assert classify(ipv4(6, "203.0.113.80", b"\x01\xbb\x01\xbb")) == "TCP → 203.0.113.80:443"
    assert classify(eth + b"\x08\x06" + bytes(28)) == "ARP"
    # IPv6 (next header 0: hop-by-hop options, then ICMPv6 58) carrying an MLDv2 report (143)
    mld = bytes(6) + b"\x00" + bytes(33) + bytes([58, 0, 5, 2, 0, 0, 1, 0]) + bytes([143, 0])
    assert classify(eth + b"\x86\xdd" + mld) == "MLD"
