"""The test run sends nothing off this machine: a guard on the interfaces' transmit counters.

Every transport the tests use stays on the host — ptys, python-can's ``virtual`` bus, its
``udp_multicast`` bus with TTL 0, UDP and TCP on 127.0.0.1, zenoh sessions with multicast
scouting off and explicit ``tcp/127.0.0.1`` endpoints. :class:`HostTrafficGuard` reads
``/sys/class/net/*/statistics/tx_packets`` of every interface but ``lo`` when the session
starts and when it ends; the run fails when they grew by more than :data:`SLACK_PACKETS`.

Where this process may open raw packet sockets (root or CAP_NET_RAW, as in CI), the guard
also *looks* at every packet leaving each interface (:class:`OutgoingPackets`): the kernel's
multicast membership reports (IGMP, MLD) and ARP are not the tests' traffic and are left out,
anything else fails the run with its protocol and destination named — no slack needed. The
counter rule below is the fallback where packets cannot be seen.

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
import threading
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


ETH_P_ALL = 0x0003
MEMBERSHIP = {"IGMP", "MLD", "ARP"}
"""What the kernel sends on its own for multicast membership and address resolution."""


def classify(frame: bytes) -> str:
    """An Ethernet frame as ``IGMP``, ``MLD``, ``ARP`` or ``<proto> → <destination>``."""
    if len(frame) < 14:
        return "short frame"
    ethertype = int.from_bytes(frame[12:14], "big")
    ip = frame[14:]
    if ethertype == 0x0806:
        return "ARP"
    if ethertype == 0x0800 and len(ip) >= 20:
        proto, dst = ip[9], socket.inet_ntoa(ip[16:20])
        if proto == 2:
            return "IGMP"
        names = {1: "ICMP", 6: "TCP", 17: "UDP"}
        port = ""
        head = (ip[0] & 0x0F) * 4
        if proto in (6, 17) and len(ip) >= head + 4:
            port = f":{int.from_bytes(ip[head + 2 : head + 4], 'big')}"
        return f"{names.get(proto, f'IP proto {proto}')} → {dst}{port}"
    if ethertype == 0x86DD and len(ip) >= 40:
        next_header, dst = ip[6], socket.inet_ntop(socket.AF_INET6, ip[24:40])
        if next_header == 0 and len(ip) >= 48:  # hop-by-hop options first, as MLD reports have
            next_header = ip[40]
            icmp = ip[40 + (ip[41] + 1) * 8 :]
        else:
            icmp = ip[40:]
        if next_header == 58 and icmp and icmp[0] in (130, 131, 132, 143):
            return "MLD"
        if next_header == 58 and icmp and icmp[0] in (133, 135, 136):
            return "ARP"  # IPv6 neighbour discovery: address resolution
        return f"IPv6 next header {next_header} → {dst}"
    return f"ethertype 0x{ethertype:04x}"


class OutgoingPackets:
    """A thread reading raw copies of what leaves each interface but lo (needs CAP_NET_RAW)."""

    def __init__(self, interfaces: list[str]) -> None:
        self.socks: list[socket.socket] = []
        try:
            for name in interfaces:
                sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
                self.socks.append(sock)
                sock.bind((name, 0))
                sock.settimeout(0.2)
        except OSError:
            for sock in self.socks:
                sock.close()
            raise
        self.seen: dict[str, int] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._read, args=(s,), daemon=True) for s in self.socks
        ]
        for t in self._threads:
            t.start()

    def _read(self, sock: socket.socket) -> None:
        while not self._stop.is_set():
            try:
                frame, addr = sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if addr[2] != socket.PACKET_OUTGOING:
                continue
            kind = classify(frame)
            with self._lock:
                self.seen[kind] = self.seen.get(kind, 0) + 1

    def stop(self) -> dict[str, int]:
        self._stop.set()
        for t in self._threads:
            t.join(1.0)
        for sock in self.socks:
            sock.close()
        with self._lock:
            return dict(self.seen)


@dataclass
class HostTrafficGuard:
    start: dict[str, int] = field(default_factory=dict)
    _anchor: socket.socket | None = None
    _packets: OutgoingPackets | None = None

    def begin(self) -> None:
        self.start = tx_packets()
        try:
            self._packets = OutgoingPackets(list(self.start))
        except (OSError, AttributeError):
            self._packets = None  # no raw sockets here (not root, or not Linux): counters only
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
        if self._packets is not None:
            seen = self._packets.stop()
            other = {k: n for k, n in seen.items() if k not in MEMBERSHIP}
            if not other:
                return None
            listed = ", ".join(f"{k} ×{n}" for k, n in sorted(other.items(), key=lambda x: -x[1]))
            return (
                f"packets left this machine during the test run: {listed} (the kernel's IGMP, "
                "MLD and ARP are not counted). A test opened a non-loopback endpoint, a "
                "udp_multicast bus with a TTL above 0 or a zenoh session with multicast "
                "scouting on — or another program on this machine sent them at the same "
                "time (tests/host_traffic.py)"
            )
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
