"""DroneCAN codec on top of the dronecan package's DSDL: typed messages ↔ CAN frames.

Pure: (CAN id, data) tuples in and out, no bus. Encoding uses ``dronecan.transport.Transfer``
(its DSDL serialisation, multi-frame transfers with the transfer CRC and toggle bits);
sending is the driver's job, through python-can directly (dronecan 1.0.27's own python-can
driver is broken with python-can 4.6: pydronecan issue #79).

:class:`FrameDecoder` reassembles transfers frame by frame (keyed by source node, data type
and transfer id) and returns :class:`~facadebot.messages.NodeStatus` and
:class:`~facadebot.messages.EscStatus` messages; frames of other data types are counted and
ignored; a transfer that cannot be decoded (bad tail byte, bad CRC, truncated) raises
:class:`DroneCanError` — the only error the decoder raises.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any

from facadebot.errors import InputError
from facadebot.messages import EscStatus, NodeStatus

NODE_STATUS_DTID = 341
ESC_STATUS_DTID = 1034
ESC_RAW_COMMAND_DTID = 1030
ACTUATOR_ARRAY_COMMAND_DTID = 1010
RAW_COMMAND_MAX = 8191
PRIORITY_HIGH = 8
PRIORITY_DEFAULT = 16
PRIORITY_LOW = 24
COMMAND_CACHE = 256
"""Encoded command transfers kept (the 50 Hz stream repeats the same command, transfer ids
cycling through 32, whenever the truck stands: encoding it anew cost 0.3 ms a transfer)."""


class DroneCanError(InputError):
    """A CAN frame or transfer that is not valid DroneCAN."""


def _frames(payload: Any, node_id: int, transfer_id: int, priority: int) -> list[tuple[int, bytes]]:
    from dronecan.transport import Transfer

    if not 1 <= node_id <= 127:
        raise InputError(f"DroneCAN node id must be 1–127 (got {node_id})")
    transfer = Transfer(
        payload=payload,
        source_node_id=node_id,
        transfer_id=transfer_id % 32,
        transfer_priority=priority,
        service_not_message=False,
    )
    return [(int(f.message_id), bytes(f.bytes)) for f in transfer.to_frames()]


def esc_raw_command(
    commands: list[int], *, node_id: int, transfer_id: int, priority: int = PRIORITY_HIGH
) -> list[tuple[int, bytes]]:
    """``uavcan.equipment.esc.RawCommand``: one value per ESC index, −8191 … 8191 (0 = neutral)."""
    for v in commands:
        if not -RAW_COMMAND_MAX <= v <= RAW_COMMAND_MAX:
            raise InputError(f"ESC raw command must be within ±{RAW_COMMAND_MAX} (got {v})")
    return list(_esc_raw_command(tuple(commands), node_id, transfer_id, priority))


@functools.lru_cache(maxsize=COMMAND_CACHE)
def _esc_raw_command(
    commands: tuple[int, ...], node_id: int, transfer_id: int, priority: int
) -> tuple[tuple[int, bytes], ...]:
    from dronecan import uavcan

    return tuple(
        _frames(uavcan.equipment.esc.RawCommand(cmd=list(commands)), node_id, transfer_id, priority)
    )


def actuator_array_command(
    actuator_id: int, value: float, *, node_id: int, transfer_id: int, priority: int = PRIORITY_HIGH
) -> list[tuple[int, bytes]]:
    """``uavcan.equipment.actuator.ArrayCommand`` with one unitless command (−1 … 1) for a servo."""
    if not -1.0 <= value <= 1.0:
        raise InputError(f"servo command must be within −1 … 1 (got {value})")
    return list(_actuator_array_command(actuator_id, float(value), node_id, transfer_id, priority))


@functools.lru_cache(maxsize=COMMAND_CACHE)
def _actuator_array_command(
    actuator_id: int, value: float, node_id: int, transfer_id: int, priority: int
) -> tuple[tuple[int, bytes], ...]:
    from dronecan import uavcan

    cmd = uavcan.equipment.actuator.Command(
        actuator_id=actuator_id, command_type=0, command_value=value
    )
    return tuple(
        _frames(
            uavcan.equipment.actuator.ArrayCommand(commands=[cmd]), node_id, transfer_id, priority
        )
    )


def node_status(
    uptime_s: int,
    *,
    node_id: int,
    transfer_id: int,
    health: int = 0,
    mode: int = 0,
    vendor_status: int = 0,
) -> list[tuple[int, bytes]]:
    """Our own ``uavcan.protocol.NodeStatus`` heartbeat (1 Hz)."""
    from dronecan import uavcan

    msg = uavcan.protocol.NodeStatus(
        uptime_sec=uptime_s, health=health, mode=mode, vendor_specific_status_code=vendor_status
    )
    return _frames(msg, node_id, transfer_id, PRIORITY_LOW)


def esc_status(status: EscStatus, *, transfer_id: int) -> list[tuple[int, bytes]]:
    """``uavcan.equipment.esc.Status`` (what an ESC node publishes; used by the mock ESC)."""
    from dronecan import uavcan

    msg = uavcan.equipment.esc.Status(
        error_count=status.error_count,
        voltage=status.voltage_v,
        current=status.current_a,
        temperature=status.temperature_k,
        rpm=status.rpm,
        power_rating_pct=status.power_rating_pct,
        esc_index=status.esc_index,
    )
    return _frames(msg, status.node_id, transfer_id, PRIORITY_DEFAULT)


@dataclass
class FrameDecoder:
    """Reassembles DroneCAN transfers and decodes the messages the robot listens to."""

    ignored: int = 0
    _partial: dict[tuple[int, ...], list[Any]] = field(default_factory=dict)

    def push(self, can_id: int, data: bytes, t_ns: int = 0) -> Any | None:
        """One received frame; a message when it completes a transfer of a known type."""
        from dronecan.transport import Frame, Transfer, TransferError

        if not data:
            raise DroneCanError(f"frame {can_id:#x} has no tail byte")
        try:
            frame = Frame(can_id, bytes(data))
            key = frame.transfer_key
        except (ValueError, IndexError, TypeError) as err:
            raise DroneCanError(f"frame {can_id:#x}: {err}") from err
        if frame.start_of_transfer:
            self._partial[key] = []
        if key not in self._partial:
            raise DroneCanError(f"frame {can_id:#x} continues a transfer whose start was not seen")
        self._partial[key].append(frame)
        if not frame.end_of_transfer:
            if len(self._partial[key]) > 64:
                del self._partial[key]
                raise DroneCanError(f"transfer {key} never ends")
            return None
        frames = self._partial.pop(key)
        transfer = Transfer()
        try:
            transfer.from_frames(frames)
        except (TransferError, ValueError, IndexError, KeyError, TypeError, AssertionError) as err:
            raise DroneCanError(
                f"transfer from node {can_id & 0x7F} cannot be decoded: {err}"
            ) from err
        payload = transfer.payload
        if transfer.data_type_id == NODE_STATUS_DTID:
            return NodeStatus(
                t_ns,
                transfer.source_node_id,
                int(payload.uptime_sec),
                int(payload.health),
                int(payload.mode),
                int(payload.vendor_specific_status_code),
            )
        if transfer.data_type_id == ESC_STATUS_DTID:
            return EscStatus(
                t_ns,
                transfer.source_node_id,
                int(payload.esc_index),
                int(payload.rpm),
                float(payload.voltage),
                float(payload.current),
                float(payload.temperature),
                int(payload.error_count),
                int(payload.power_rating_pct),
            )
        self.ignored += 1
        return None
