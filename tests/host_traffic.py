"""The test run sends nothing off this machine: a guard on the interfaces' transmit counters.

Every transport the tests use stays on the host — ptys, python-can's ``virtual`` bus, its
``udp_multicast`` bus with TTL 0, UDP and TCP on 127.0.0.1, zenoh sessions with multicast
scouting off and explicit ``tcp/127.0.0.1`` endpoints. :class:`HostTrafficGuard` reads
``/sys/class/net/*/statistics/tx_packets`` of every interface but ``lo`` when the session
starts and when it ends; the run fails when they grew by more than :data:`SLACK_PACKETS`.

Why any slack at all: joining a multicast group makes the *kernel* send IGMP membership
reports on the default interface (a report and one retransmission; a leave on the last
member), whatever the sockets' TTL — measured here: one bus opened and closed → 3 packets on
eth0, none of them CAN frames. So that this costs a fixed few packets per run rather than
three per bus, the guard holds one membership of every group in :data:`TEST_CAN_GROUPS` for
the whole session (while a group has a member on the host, further joins and leaves send
nothing: measured, 0 packets for 1, 2 and 4 more buses). The session's own join is counted
(≤ 2 reports); the leave goes out after the last reading. A router's IGMP query answered
during the run is one more. Tests open udp_multicast buses on these groups only.
"""

from __future__ import annotations

import socket
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path

_CHECKOUT = zlib.crc32(str(Path(__file__).resolve().parent.parent).encode())
TEST_CAN_GROUPS = tuple(f"239.74.{_CHECKOUT % 200 + 20}.{k}" for k in (7, 8, 9))
"""The IPv4 multicast groups the tests' udp_multicast CAN buses use (held for the session)."""
TEST_CAN_PORTS = tuple(44000 + (_CHECKOUT % 300) * 3 + k for k in range(3))
"""Their UDP ports, one per group. The port is what keeps buses apart on one host (Linux hands
a multicast datagram to every socket bound to its port, whatever group it joined); it comes
from the checkout's path so that two checkouts testing at once do not hear each other."""

SLACK_PACKETS = 6
"""The anchor membership's IGMP reports (≤ 2, measured 1–2) and an answered router query,
with room for one more of each; a single CAN bus with the default TTL sends ~50 frames/s."""

NET = Path("/sys/class/net")


def tx_packets() -> dict[str, int]:
    """Transmitted packets per network interface, loopback left out."""
    counts: dict[str, int] = {}
    for iface in sorted(NET.iterdir()) if NET.is_dir() else []:
        if iface.name == "lo":
            continue
        try:
            counts[iface.name] = int((iface / "statistics" / "tx_packets").read_text())
        except (OSError, ValueError):
            continue  # an interface that went away, or one without counters
    return counts


@dataclass
class HostTrafficGuard:
    start: dict[str, int] = field(default_factory=dict)
    _anchor: socket.socket | None = None

    def begin(self) -> None:
        self.start = tx_packets()
        self._anchor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for group in TEST_CAN_GROUPS:
            membership = struct.pack("4s4s", socket.inet_aton(group), socket.inet_aton("0.0.0.0"))
            try:
                self._anchor.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, membership)
            except OSError:
                break  # no multicast route on this machine: the buses cannot join either

    def grown(self) -> dict[str, int]:
        """Packets sent per interface since :meth:`begin` (interfaces that grew only)."""
        end = tx_packets()
        return {
            name: end[name] - self.start[name]
            for name in end
            if name in self.start and end[name] > self.start[name]
        }

    def end(self) -> str | None:
        """None when the run stayed on the host, else the failure message."""
        grown = self.grown()
        if self._anchor is not None:
            self._anchor.close()
        total = sum(grown.values())
        if total <= SLACK_PACKETS:
            return None
        where = ", ".join(f"{name} +{n}" for name, n in grown.items())
        return (
            f"the test run sent {total} packets off this machine ({where}; allowed "
            f"{SLACK_PACKETS} for IGMP membership reports): a test opened a non-loopback "
            "endpoint, a udp_multicast bus with a TTL above 0, or a zenoh session with "
            "multicast scouting on (tests/host_traffic.py)"
        )
