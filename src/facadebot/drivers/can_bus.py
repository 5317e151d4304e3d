"""Opening a python-can bus the way every part of facadebot does: driver, probe, mocks, tests.

One function, so that no caller can forget what the interfaces need:

- ``udp_multicast`` (python-can's bus between processes, used where the kernel has no
  socketcan, and by the tests and the simulator) sends every frame on the network interface
  as well as to local listeners unless its hop limit is 0 — measured: 200 frames → 200
  packets out on eth0 with python-can's default of 1, 0 with ``hop_limit=0``, still delivered
  on this host. The default here is 0: frames stay on this machine. Only a user who bridges
  two machines over a LAN on purpose raises it (``[devices.can] hop_limit``). Its *port*
  separates buses, not its group: Linux hands a multicast datagram to every socket bound to
  its port on the host, whatever group that socket joined (``IP_MULTICAST_ALL``; measured:
  a bus on 239.74.2.2 receives a frame sent to 239.74.1.1 on the same port). Two buses that
  must not hear each other need two ports (``[devices.can] port``).
- ``socketcan`` and ``slcan`` take a bit rate; ``slcan`` adapters that reset when the port
  opens need a pause before the first command.
"""

from __future__ import annotations

from typing import Any

CAN_INTERFACES = ("socketcan", "slcan", "virtual", "udp_multicast")
"""The python-can interfaces facadebot opens (config ``devices.can.interface``)."""

DEFAULT_HOP_LIMIT = 0
"""udp_multicast: IPv4 TTL / IPv6 hop limit. 0 keeps every frame on this host."""
DEFAULT_PORT = 43113
"""udp_multicast: python-can's default UDP port."""


def can_bus_kwargs(
    interface: str,
    channel: str,
    *,
    bitrate: int = 1_000_000,
    hop_limit: int = DEFAULT_HOP_LIMIT,
    port: int = DEFAULT_PORT,
    slcan_open_delay_s: float = 2.0,
) -> dict[str, Any]:
    """The keyword arguments of ``can.Bus`` for one of :data:`CAN_INTERFACES`."""
    if interface not in CAN_INTERFACES:
        raise ValueError(
            f"unknown CAN interface {interface!r} (known: {', '.join(CAN_INTERFACES)})"
        )
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if interface in ("socketcan", "slcan"):
        kwargs["bitrate"] = bitrate
    if interface == "slcan":
        kwargs["sleep_after_open"] = slcan_open_delay_s
    if interface == "udp_multicast":
        kwargs["hop_limit"] = hop_limit
        kwargs["port"] = port
    return kwargs


def open_can_bus(interface: str, channel: str, **options: Any) -> Any:
    """A python-can bus (``can.BusABC``); options as :func:`can_bus_kwargs`. Blocking: slcan
    waits for its adapter, so call it in a thread from asyncio code."""
    import can

    return can.Bus(**can_bus_kwargs(interface, channel, **options))
