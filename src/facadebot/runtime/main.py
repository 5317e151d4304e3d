"""The onboard process: open the spool and the zenoh session, build the daemon, run it.

What ``facadebot onboard`` calls. The capture spool (:class:`~facadebot.capture.spool.Spool`)
is the daemon's capture sink — every frame is written there, fsynced, before the publisher
(:class:`~facadebot.capture.publisher.Publisher`, one more task of the supervisor) sends it;
the spool's folder lock keeps a second daemon off the same spool.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import dronecan  # noqa: F401 - parsed here, before the loop runs (its DSDL takes ~0.2 s)
import zenoh

from facadebot.capture.encoding import encode_for
from facadebot.capture.message import CaptureMeta
from facadebot.capture.publisher import Publisher
from facadebot.capture.session import open_session
from facadebot.capture.spool import Spool
from facadebot.capture.wire import decode_capture
from facadebot.config.schema import RobotConfig

from .daemon import Onboard
from .gcs import GcsLink
from .gcs_adapter import GcsAdapter
from .gcs_signing import read_key_file
from .supervisor import Restart, TaskSpec

log = logging.getLogger(__name__)


class SpoolSink:
    """The daemon's capture sink: the spool, and a nudge to the publisher after each write."""

    def __init__(self, spool: Spool, publisher: Publisher) -> None:
        self.spool, self.publisher = spool, publisher

    def next_seq(self) -> int:
        return self.spool.next_seq()

    def write(self, image: bytes, meta: CaptureMeta) -> None:
        self.spool.write(image, meta)
        self.publisher.wake()

    def pass_frames(self, wall_id: int) -> int:
        return self.spool.pass_frames(wall_id)

    def mark_pass_complete(self, wall_id: int) -> None:
        self.spool.mark_pass_complete(wall_id)
        self.publisher.wake()

    def captures_after(self, seq: int) -> list[CaptureMeta]:
        out = []
        for entry in self.spool.pending():
            if entry.kind != "capture" or entry.seq <= seq:
                continue
            data = self.spool.read(entry)
            if data is not None:
                out.append(decode_capture(data).meta)
        return out


def attach_gcs(onboard: Onboard) -> GcsLink:
    """The ground-station link as one more (non-critical) task of ``onboard``."""
    if onboard.cfg.gcs.signing_key is not None:
        read_key_file(onboard.cfg.gcs.signing_key)  # a bad key file is a config error, now
    adapter = GcsAdapter(onboard)
    link = GcsLink(onboard.cfg.gcs, adapter)
    adapter.link = link
    onboard.gcs_link = link
    onboard.listeners.append(adapter)

    def health() -> tuple[str, str]:
        st = link.state()
        if not st.connected:
            return "lost", "port not open"
        if st.lost:
            return "lost", f"no ground-station heartbeat for {st.heartbeat_age_s:.1f} s"
        return (
            ("ok", "ground station heard") if st.gcs_seen else ("starting", "no ground station yet")
        )

    onboard.add_task(
        TaskSpec("gcs", link.run, Restart.ALWAYS, False, health, "MAVLink to the ground station")
    )
    return link


def build_onboard(
    config: RobotConfig, spool: Spool, session: zenoh.Session, extra_tasks: Sequence[TaskSpec] = ()
) -> Onboard:
    """The daemon with its capture stream (and ground-station link when enabled) as tasks."""
    publisher = Publisher(session, spool, config.capture, key_prefix=config.zenoh.key_prefix)

    def stream_health() -> tuple[str, str]:
        h = publisher.health()
        return str(h.state), str(h.reason)

    tasks = [
        TaskSpec(
            "capture-stream",
            publisher.run,
            Restart.ALWAYS,
            False,
            stream_health,
            "spool → zenoh, acknowledgements",
        ),
        *extra_tasks,
    ]
    onboard = Onboard(
        config,
        sink=SpoolSink(spool, publisher),
        encode=lambda image: encode_for(image, config.capture),
        robot_id=config.capture.robot_id,
        extra_tasks=tasks,
    )
    if config.gcs.enabled:
        attach_gcs(onboard)
    return onboard


async def run_onboard(config: RobotConfig) -> int:
    """Run the daemon until SIGTERM/SIGINT (0) or a critical failure (1)."""
    spool = Spool.from_config(config.spool, config.capture.robot_id)
    try:
        with open_session(config.zenoh) as session:
            return await build_onboard(config, spool, session).run()
    finally:
        spool.close()
