"""The capture's metadata: what the robot knew when it took a frame, with a schema version.

Every frame the onboard daemon captures carries one :class:`CaptureMeta`, written beside the
image in the onboard spool and sent with it to the worker. It names the frame (robot, sequence
number), what it shows (wall, span along it, guard), when (monotonic and UTC time) and from
where (pose with covariance, PTZ angles and zoom, intrinsics, the wall's plane), so the worker
can order a wall's frames and predict each frame's homography to the wall's reference frame
from geometry alone (:func:`facadebot.camera_geometry.plane_homography`).

A message is validated strictly on the way in: unknown keys, a missing key, a wrong type or an
unknown ``schema`` version are :class:`CaptureMetaError` (the receiver rejects and counts it).
Adding an optional field keeps the version; renaming, removing or changing the meaning of one
bumps :data:`SCHEMA_VERSION`. An optional field at its default is left out of the JSON, so a
message that does not use it is byte for byte what it was before the field existed.

The other messages of the stream (:mod:`facadebot.capture.keys` says which key carries
which) are JSON too, each with its own ``schema`` version and the same strictness:
:class:`PassComplete` (robot → worker: a wall's pass is over, these are its frames),
:class:`Ack` (worker → robot: stored, refused or rejected, per capture or pass),
:class:`WallStatus` and :class:`MosaicReport` (worker → anyone: a wall's frames and mosaic),
:class:`WorkerStatus` (worker → anyone: its store, queue and counters). Each one's
``from_json`` raises :class:`MessageError` naming the field.
"""

from __future__ import annotations

import itertools
from typing import Annotated, Literal, Self, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from facadebot.camera_geometry import Intrinsics

SCHEMA_VERSION: Literal[1] = 1
"""Version of :class:`CaptureMeta`'s layout; a receiver refuses any other."""


class MessageError(ValueError):
    """A stream message that is malformed or of an unknown schema version."""


class CaptureMetaError(MessageError):
    """Capture metadata that is malformed or of an unknown schema version."""


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


Finite = Annotated[float, Field(allow_inf_nan=False)]


class WallRef(_Strict):
    """The facade wall a frame shows: its id and vertical plane in the local frame."""

    id: Annotated[int, Field(ge=0)]
    start_m: tuple[Finite, Finite]
    end_m: tuple[Finite, Finite]
    height_m: Annotated[float, Field(gt=0.0, allow_inf_nan=False)]


class PoseEstimate(_Strict):
    """The vehicle's pose from the EKF when the frame was taken (ENU metres, yaw 0 east CCW)."""

    x_m: Finite
    y_m: Finite
    yaw_rad: Finite
    covariance: tuple[
        tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite], tuple[Finite, Finite, Finite]
    ]
    """3 × 3 over (x, y, yaw), m² and rad²."""
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)]


class PtzState(_Strict):
    """The head's angles as the camera reported them (pan positive left, tilt up) and its zoom."""

    pan_deg: Finite
    tilt_deg: Finite
    zoom: Annotated[int, Field(ge=0)]
    """Lens position (VISCA counts, 0 = wide)."""


class CameraRef(_Strict):
    """The camera model at the frame's zoom, and where it sits on the truck."""

    fx: Finite
    fy: Finite
    cx: Finite
    cy: Finite
    width: Annotated[int, Field(ge=1)]
    height: Annotated[int, Field(ge=1)]
    mount_height_m: Finite
    mount_forward_m: Finite

    def intrinsics(self) -> Intrinsics:
        return Intrinsics(self.fx, self.fy, self.cx, self.cy, self.width, self.height)


class CaptureMeta(_Strict):
    """One frame's metadata (see the module docstring)."""

    schema_version: Literal[1] = Field(default=SCHEMA_VERSION, alias="schema")
    robot_id: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-.]+$")]
    seq: Annotated[int, Field(ge=0)]
    """The robot's capture sequence number: increasing, never reused, across restarts."""
    wall: WallRef
    span_m: tuple[Finite, Finite]
    """The stretch of the wall (s0, s1 metres from its start) the guard's span covers."""
    guard_id: Annotated[int, Field(ge=0)]
    shot: Annotated[int, Field(ge=0)] = 0
    """Index of this frame among the shots that cover the span."""
    t_mono_ns: Annotated[int, Field(ge=0)]
    t_utc_s: Finite
    """Unix time (UTC) of the frame, from the robot's clock."""
    pose: PoseEstimate
    ptz: PtzState
    camera: CameraRef
    encoding: Literal["jpeg", "png"]
    geometry: Literal["measured", "unknown"] = "measured"
    """``measured``: pose, PTZ, camera and wall describe how the frame was taken (a robot's
    capture, a rendered sequence). ``unknown``: they are placeholders (a replayed folder of
    plain images); the worker then predicts no homography for the frame."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, populate_by_name=True)

    def to_json(self) -> bytes:
        return _to_json(self)

    @classmethod
    def from_json(cls, data: bytes | str) -> CaptureMeta:
        """Parse and validate; :class:`CaptureMetaError` names what is wrong."""
        return _parse(cls, data, "capture metadata", CaptureMetaError)


def _to_json(message: BaseModel) -> bytes:
    """Compact JSON by alias, optional fields at their default left out (see the module
    docstring: a new optional field does not change the messages that do not use it)."""
    defaults = {
        name
        for name, info in type(message).model_fields.items()
        if name in _OPTIONAL_OMITTED and getattr(message, name) == info.default
    }
    return message.model_dump_json(by_alias=True, exclude=defaults).encode()


_OPTIONAL_OMITTED = frozenset({"geometry"})
"""Optional fields added after a message's version was fixed: omitted at their default."""

M = TypeVar("M", bound=BaseModel)


def _parse(cls: type[M], data: bytes | str, what: str, error: type[MessageError]) -> M:
    try:
        return cls.model_validate_json(data)
    except ValidationError as err:
        first = err.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "(message)"
        raise error(f"{what}: {where}: {first['msg']} ({err.error_count()} problem(s))") from None


RobotId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-.]+$")]
Seq = Annotated[int, Field(ge=0, lt=2**63)]
Reason = Annotated[str, Field(max_length=1000)]


class _Message(_Strict):
    schema_version: Literal[1] = Field(default=1, alias="schema")
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, populate_by_name=True)

    def to_json(self) -> bytes:
        return _to_json(self)

    @classmethod
    def from_json(cls, data: bytes | str) -> Self:
        """Parse and validate; :class:`MessageError` names the message and the field."""
        return _parse(cls, data, _WHAT.get(cls.__name__, cls.__name__), MessageError)


class PassComplete(_Message):
    """Robot → worker: the pass over a wall is complete; build its mosaic from these frames."""

    robot_id: RobotId
    seq: Seq
    """From the robot's capture sequence (a pass is acknowledged by it, like a frame)."""
    wall_id: Annotated[int, Field(ge=0, lt=2**63)]
    frames: Annotated[tuple[Seq, ...], Field(max_length=100_000)]
    """Sequence numbers of the pass's frames, increasing."""
    t_utc_s: Finite

    @field_validator("frames")
    @classmethod
    def _increasing(cls, frames: tuple[int, ...]) -> tuple[int, ...]:
        if any(b <= a for a, b in itertools.pairwise(frames)):
            raise ValueError("must be strictly increasing")
        return frames


AckStatus = Literal["stored", "refused", "rejected"]
"""``stored``: durable at the worker (a duplicate is stored too), the robot may delete it;
``refused``: not stored for now (store full), offer it again later; ``rejected``: the bytes
are unusable (the reason says why); kept by the robot, offered again later."""


class AckItem(_Strict):
    seq: Seq
    kind: Literal["capture", "pass"]
    status: AckStatus
    reason: Reason = ""


class Ack(_Message):
    """Worker → robot: what became of the robot's captures and passes."""

    worker_id: RobotId
    robot_id: RobotId
    items: Annotated[tuple[AckItem, ...], Field(min_length=1, max_length=100_000)]


MosaicState = Literal["none", "waiting", "queued", "building", "done", "failed"]
"""A wall's mosaic: ``none`` no pass complete yet; ``waiting`` for frames the pass lists;
``queued`` / ``building`` in the pool; ``done`` (``dir`` holds the outputs); ``failed``
(``detail`` says why)."""


class MosaicInfo(_Strict):
    state: MosaicState
    dir: str | None = None
    pass_seq: Seq | None = None
    detail: Reason = ""


class WallStatus(_Message):
    """Worker → anyone (a query's reply): a wall's stored frames and its mosaic."""

    robot_id: RobotId
    wall_id: Annotated[int, Field(ge=0)]
    frames: Annotated[int, Field(ge=0)]
    mosaic: MosaicInfo


class MosaicReport(_Message):
    """Worker → anyone, when a wall's mosaic is done or failed."""

    robot_id: RobotId
    wall_id: Annotated[int, Field(ge=0)]
    pass_seq: Seq
    state: Literal["done", "failed"]
    dir: str | None
    detail: Reason = ""
    frames_used: Annotated[int, Field(ge=0)] = 0
    frames_dropped: Annotated[int, Field(ge=0)] = 0
    canvas_px: tuple[int, int] | None = None
    metadata_error_px: Finite | None = None
    """Median over the frames of the registration's distance from the pose prediction."""
    warnings: tuple[Reason, ...] = ()
    build_s: Finite = 0.0
    peak_rss_mb: Finite = 0.0


class WorkerStatus(_Message):
    """Worker → anyone (published, and a query's reply): store, queue, counters."""

    worker_id: RobotId
    shard_index: Annotated[int, Field(ge=0)]
    shard_count: Annotated[int, Field(ge=1)]
    frames_stored: Annotated[int, Field(ge=0)]
    store_bytes: Annotated[int, Field(ge=0)]
    store_full: Reason | None
    """Why new frames are refused; None while the store has room."""
    queue_depth: Annotated[int, Field(ge=0)]
    counters: dict[str, Annotated[int, Field(ge=0)]]
    mosaics: dict[str, Annotated[int, Field(ge=0)]]
    """Walls per mosaic state."""


_WHAT = {
    "PassComplete": "pass-complete",
    "Ack": "acknowledgement",
    "WallStatus": "wall status",
    "MosaicReport": "mosaic report",
    "WorkerStatus": "worker status",
}
