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
bumps :data:`SCHEMA_VERSION`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from facadebot.camera_geometry import Intrinsics

SCHEMA_VERSION: Literal[1] = 1
"""Version of :class:`CaptureMeta`'s layout; a receiver refuses any other."""


class CaptureMetaError(ValueError):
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

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, populate_by_name=True)

    def to_json(self) -> bytes:
        return self.model_dump_json(by_alias=True).encode()

    @classmethod
    def from_json(cls, data: bytes | str) -> CaptureMeta:
        """Parse and validate; :class:`CaptureMetaError` names what is wrong."""
        try:
            return cls.model_validate_json(data)
        except ValidationError as err:
            first = err.errors()[0]
            where = ".".join(str(p) for p in first["loc"]) or "(message)"
            raise CaptureMetaError(
                f"capture metadata: {where}: {first['msg']} ({err.error_count()} problem(s))"
            ) from None
