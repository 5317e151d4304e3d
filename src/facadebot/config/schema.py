"""Typed schema of every facadebot config file (pydantic v2).

One top-level model per process: :class:`RobotConfig` (the onboard daemon), :class:`SimConfig`
(the simulator), :class:`WorkerConfig` (the offboard mosaic worker) and :class:`ToolsConfig`
(the command-line tools). They share sections. Rules:

- every field has a default or is required; units are in the names (``d_max_m``,
  ``fov_h_deg``, ``timeout_s``); angles are degrees in files;
- unknown keys are errors, so a typo cannot pass silently;
- cross-field rules raise :func:`rule` errors that name the offending key, so messages read
  ``robot.toml: planning.d_max_m: must be greater than planning.d_min_m (got 0.5 <= 1.0)``;
- models are frozen: code receives a validated config and never patches it afterwards.

Relative paths in a file are resolved against the folder of that file by the loader.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator
from pydantic_core import PydanticCustomError

CROSS_FIELD = "cross_field"
"""Error type of cross-field rules; its context names the key the rule is about."""


def rule(field: str, message: str) -> PydanticCustomError:
    """An error about ``field`` (a key of the model being validated) breaking ``message``."""
    return PydanticCustomError(CROSS_FIELD, "{field}: {rule}", {"field": field, "rule": message})


class Section(BaseModel):
    """Base of every config section: unknown keys forbidden, values frozen after validation."""

    # strict: TOML has real types, so "yes" is not a bool and "50" is not a number.
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, strict=True)

    @field_validator("*", mode="after")
    @classmethod
    def _relative_to_file(cls, value: Any, info: ValidationInfo) -> Any:
        """Resolve relative paths against the folder of the file they were read from."""
        base_dir = (info.context or {}).get("base_dir")
        if isinstance(value, Path) and base_dir is not None and not value.is_absolute():
            return Path(base_dir) / value
        return value


Latitude = Annotated[float, Field(ge=-90.0, le=90.0)]
Longitude = Annotated[float, Field(ge=-180.0, le=180.0)]
PositiveFloat = Annotated[float, Field(gt=0.0)]
FilePath = Annotated[Path, Field(strict=False)]
"""A path: TOML writes it as a string, which strict mode would otherwise refuse."""
Port = Annotated[int, Field(ge=1, le=65535)]
STANDARD_BAUDS = (1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


# --------------------------------------------------------------------------- shared sections


class WorldSection(Section):
    """Where the building footprints come from and how the local metric frame is placed."""

    footprints: FilePath | None = None
    """GeoJSON, OSM XML (.osm, .osm.bz2) or local-frame JSON; none: the generated sample world."""
    target: str | None = None
    """Target selector: OSM id (``29716669`` or ``way/29716669``), ``#index`` or name."""
    origin_lat_deg: Latitude | None = None
    """Origin of the local ENU frame; unset: the target's centroid."""
    origin_lon_deg: Longitude | None = None
    default_height_m: PositiveFloat = 15.0
    """Height of buildings with neither a ``height`` nor a ``building:levels`` tag."""
    level_height_m: PositiveFloat = 3.0
    """Metres per storey when only ``building:levels`` is tagged."""

    @model_validator(mode="after")
    def _origin_complete(self) -> Self:
        if (self.origin_lat_deg is None) != (self.origin_lon_deg is None):
            missing = "origin_lon_deg" if self.origin_lon_deg is None else "origin_lat_deg"
            raise rule(missing, "origin_lat_deg and origin_lon_deg must be set together")
        return self


class CameraSection(Section):
    """The capture camera as the planner and the mosaic see it (at the zoom used to scan)."""

    fov_h_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 60.0
    """Horizontal field of view θ; the incidence limit is τ = θ/2."""
    fov_v_deg: Annotated[float, Field(gt=0.0, lt=180.0)] = 30.0
    """Vertical field of view φ (full angle)."""
    width_px: Annotated[int, Field(ge=16)] = 640
    height_px: Annotated[int, Field(ge=16)] = 480
    mount_height_m: Annotated[float, Field(gt=0.0, le=10.0)] = 0.5
    """Height of the camera's optical centre (on the pan and tilt axes) above the ground."""
    mount_forward_m: Annotated[float, Field(ge=-2.0, le=2.0)] = 0.0
    """How far ahead of the vehicle's reference point (its rear axle) the camera sits."""


class PlanningSection(Section):
    """View planning (paper, section II): goodness, coverage buckets, guard sampling."""

    d_min_m: Annotated[float, Field(ge=0.0)] = 1.0
    d_max_m: PositiveFloat = 50.0
    rays_per_position: Annotated[int, Field(ge=8, le=36000)] = 360
    bucket_width_m: PositiveFloat = 2.0
    sample_spacing_m: PositiveFloat = 5.0
    """One candidate viewing position per ``sample_spacing_m``² cell of free space."""
    coverage_target: Annotated[float, Field(gt=0.0, le=1.0)] = 0.99
    clearance_m: Annotated[float, Field(ge=0.0)] = 0.5
    """How far the robot's centre must stay from every building."""
    bucket_goodness: PositiveFloat = 1.0
    """Total goodness each bucket must collect: 1.0 is one head-on, well-framed view of the
    whole bucket (capped per bucket at what the best candidate position gives)."""
    method: Literal["greedy", "particle"] = "greedy"
    """GOODNESSGREEDY with a roadmap tour, or the online particle planner."""
    tour: Literal["2opt", "mst"] = "2opt"
    """Visiting order of greedy guards: the MST walk, or the MST walk improved by 2-opt."""
    particles: Annotated[int, Field(ge=1, le=100_000)] = 300
    particle_variance_m2: PositiveFloat = 150.0
    particle_min_gain: PositiveFloat = 0.05
    """A particle round adding less than this is a stall (bucket-goodness units)."""
    particle_max_widen: Annotated[int, Field(ge=0, le=20)] = 4
    seed: int = 0

    @model_validator(mode="after")
    def _ranges(self) -> Self:
        if self.d_max_m <= self.d_min_m:
            raise rule(
                "d_max_m",
                f"must be greater than planning.d_min_m (got {self.d_max_m} <= {self.d_min_m})",
            )
        if self.clearance_m >= self.d_max_m:
            raise rule(
                "clearance_m",
                f"must be less than planning.d_max_m (got {self.clearance_m} >= {self.d_max_m})",
            )
        return self


class VehicleSection(Section):
    """The 1/10-scale truck: Ackermann geometry and speed limits."""

    wheelbase_m: PositiveFloat = 0.32
    max_steer_deg: Annotated[float, Field(gt=0.0, lt=60.0)] = 30.0
    max_speed_mps: PositiveFloat = 2.0
    cruise_speed_mps: PositiveFloat = 1.0
    motor_rpm_per_mps: PositiveFloat | None = None
    """The drive motor's rpm (as the ESC's esc.Status reports it) per m/s of ground speed —
    gear ratio × 60 / wheel circumference. Set, the EKF gets the wheel speed (dead reckoning
    through a GPS outage, and a stopped truck stays put); unset, it is not used."""

    @model_validator(mode="after")
    def _speeds(self) -> Self:
        if self.cruise_speed_mps > self.max_speed_mps:
            raise rule(
                "cruise_speed_mps",
                "must not exceed vehicle.max_speed_mps "
                f"(got {self.cruise_speed_mps} > {self.max_speed_mps})",
            )
        return self


_KEY_CHUNK = re.compile(r"^[A-Za-z0-9_\-.]+$")


class ZenohSection(Section):
    """The zenoh session that carries the capture stream."""

    mode: Literal["peer", "client", "router"] = "peer"
    """``peer``: opens whether or not its ``connect`` endpoints answer, and meets the peers it
    learns of directly; ``client``: all traffic through the router it connects to (opening
    fails while none answers); ``router``: relays between the sessions that connect to it
    (``facadebot zenoh-router``)."""
    connect: list[str] = Field(default_factory=list)
    """Endpoints to connect to, e.g. ``tcp/192.0.2.10:7447``."""
    listen: list[str] = Field(default_factory=list)
    key_prefix: str = "facadebot"
    """Prefix of every key expression we publish; plain chunks, no wildcards."""
    multicast_scouting: bool = False
    """Find peers by UDP multicast on every interface (zenoh's default). Off: the session
    meets only the endpoints named in ``connect``/``listen``, and sends nothing else."""
    retry_init_ms: Annotated[int, Field(ge=10, le=60_000)] = 100
    """Reconnection backoff to a ``connect`` endpoint: first wait, longest wait and growth
    factor. zenoh's defaults (1000 / 4000 ms, × 2) resumed delivery up to 3.5 s after a router
    came back; 100 / 500 ms × 1.5 within 0.35 s (research/system.md)."""
    retry_max_ms: Annotated[int, Field(ge=10, le=600_000)] = 500
    retry_factor: Annotated[float, Field(ge=1.0, le=10.0)] = 1.5
    lease_ms: Annotated[int, Field(ge=500, le=600_000)] = 10_000
    """How long a silent link (a frozen peer) lives on: its liveliness tokens vanish after
    this. A killed process is seen at once (its TCP connection closes)."""
    shared_memory: bool = False
    """zenoh's shared-memory transport between processes on one host. Off by default: it
    makes same-host benchmarks overstate a network, and killed processes leave
    ``/dev/shm/*.zenoh`` files behind."""

    @model_validator(mode="after")
    def _keys(self) -> Self:
        chunks = self.key_prefix.split("/")
        if not all(_KEY_CHUNK.match(c) for c in chunks):
            raise rule(
                "key_prefix",
                "must be '/'-separated chunks of letters, digits, '_', '-' or '.' "
                f"(got {self.key_prefix!r})",
            )
        for name, endpoints in (("connect", self.connect), ("listen", self.listen)):
            for endpoint in endpoints:
                if "/" not in endpoint:
                    raise rule(name, f"endpoints are '<proto>/<address>' (got {endpoint!r})")
        if self.mode == "client" and not self.connect:
            raise rule("connect", "client mode needs at least one endpoint to connect to")
        if self.retry_max_ms < self.retry_init_ms:
            raise rule(
                "retry_max_ms",
                f"must be at least zenoh.retry_init_ms (got {self.retry_max_ms} < {self.retry_init_ms})",
            )
        return self


ROBOT_ID = r"^[A-Za-z0-9_\-][A-Za-z0-9_\-.]{0,63}$"
"""A robot id: a zenoh key chunk and a folder name (so it cannot start with '.')."""


class CaptureSection(Section):
    """The robot's capture stream: its identity, image encoding and acknowledgement timing."""

    robot_id: Annotated[str, Field(pattern=ROBOT_ID)] = "truck-1"
    """Names the robot in every key and capture; unique among the robots sharing a network."""
    encoding: Literal["jpeg", "png"] = "jpeg"
    """``png`` is lossless (about 10 × the bytes of ``jpeg`` at quality 90)."""
    jpeg_quality: Annotated[int, Field(ge=1, le=100)] = 90
    ack_timeout_s: Annotated[float, Field(gt=0.0, le=600.0)] = 2.0
    """A frame sent this long ago without an acknowledgement is sent again, and the health
    says acknowledgements are overdue."""
    resend_interval_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 5.0
    """How long to wait before offering again a frame the worker refused (its store full) or
    rejected."""
    max_in_flight: Annotated[int, Field(ge=1, le=100_000)] = 256
    """Frames sent and not yet acknowledged, at most (the worker's queue holds 1024)."""


class LoggingSection(Section):
    level: Literal["debug", "info", "warning", "error"] = "info"
    json_lines: bool = False
    """JSON lines instead of text (what ``--log-json`` selects on the command line)."""


class MosaicSection(Section):
    """Mosaicing and occlusion removal (paper, section III)."""

    registration: Literal["auto", "klt", "sift"] = "auto"
    """``auto`` tracks with KLT and falls back to SIFT matching where tracking fails."""
    ecc_refine: bool = True
    drop_unregistrable: bool = True
    """Leave out a frame that cannot be registered (motion blur, a thumb over the lens) when its
    neighbours register to each other past it, with a warning, instead of failing the mosaic."""
    prior_gate_px: Annotated[float, Field(gt=0.0)] | None = 80.0
    """Where frames.json gives each frame's predicted homography to the reference (a robot's
    pose and PTZ prediction): a frame registered farther than this from where its prediction
    puts it (median over a grid of the frame, in its pixels) is placed by the prediction
    instead — refined against the reference where the two overlap — with a warning. On a
    repetitive facade a registration can lock one window period off (150–250 px at 10 m)
    and look perfect on the images; a pose within ~0.5 m predicts within ~50 px. The same
    trust joins frames that do not overlap at all (a wall seen from guards far apart) by
    their predictions, where the images cannot. None: predictions only where a pair cannot
    be registered and the two overlap."""
    prior_gate_confidence: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.999
    """Where frames.json gives a frame's prediction its uncertainty (``to_reference_cov_px2``,
    as the worker writes it from the pose's covariance), the gate is this confidence of a χ²
    test with 2 degrees of freedom on the offset's Mahalanobis distance (both frames'
    covariances summed; 0.999: 3.72 σ) instead of ``prior_gate_px``, which still holds for
    frames without one. A prior the loop checks and the images contradict does not overrule
    a registration in either case (``frames[].prior_refused`` in mosaic.json)."""
    joint_registration: bool = True
    """Register every overlapping pair (each frame with its 4 most-overlapping frames), reject
    the pairs whose loops i → j → k → i do not close, and fit all homographies at once over the
    rest (robust least squares, the reference fixed), instead of chaining consecutive pairs —
    one pair registered a window period off no longer moves every frame after it. A frame no
    consistent pair places is placed by its prior (with ``prior_gate_px``) or dropped, with the
    reason. False: the chain alone (0.7–1.0 s faster on 17 frames of 360×240, bench/mosaic.py)."""
    repeat_check: bool = True
    """A facade of identical windows, moving near its period between frames, aliases every
    pair alike — the loops close, the joint fit agrees, and every frame is a period further
    off than the one before. After the fit each frame must be joined to the reference (or to
    a frame a trusted prior places: ``prior_gate_px`` or the calibrated fit) by pairs whose
    images decide where it goes: shifted against each other to every other place their
    correlation peaks, they agree worse there (median difference, at the frames' size) than
    where they were registered. A frame no such pair joins is left out with the reason
    (``dropped_frames``); fewer than two frames left is an error asking for priors. Measured
    (bench/mosaic.py): the window grids registered a period off agree 0.38–0.45 × as well
    where the truth is; pairs registered right, 1.17–20 × worse at their other peaks.
    False: the images trusted."""
    same_view_px: Annotated[float, Field(ge=0.0)] = 0.5
    """Consecutive frames that agree within this without a warp (90 % of a grid of windows) —
    a burst, taken standing still — are registered as one view: one of them goes through the
    registration above, each other one is registered to it alone (KLT, no ECC). A wall of 25
    bursts of three is then 25 views to fit jointly, not 75 frames. 0: every frame a view."""
    calibrated_registration: bool = True
    """Where frames.json gives every frame's camera (intrinsics, pose, head angles: a robot's
    captures), the joint fit places each frame as one camera pose (six numbers) instead of a
    free homography (eight): the pairs hold over the whole wall, not only where they were
    measured, and a pair no camera poses give (matched on a tree in front, an alias) is
    rejected. The demo's walls: 11–61 px of drift → within 1–3 px of the true cameras."""
    guided_matching: bool = True
    """A pair KLT and SIFT cannot register (views of one wall from guards metres apart, at
    angles SIFT does not match across), or that SIFT — or KLT, leaving more than 0.5 px of
    misalignment — did, is matched again with SIFT after the second frame is warped by the
    homography the priors predict: the prediction takes the perspective out, the features
    the prediction's error (the demo's priors are 7–14 px off, the guided pairs 0.2–0.9 px).
    The guided match is kept where it aligns the images no worse, before the prediction
    itself is taken. Only with priors (frames.json's ``to_reference``)."""
    exposure_compensation: bool = True
    """One gain per frame and channel against the temporal median (auto-exposure drift)."""
    mad_noise_factor: Annotated[float, Field(gt=0.0)] = 1.0
    """MAD outliers are the pixels whose summed MAD exceeds this many times the sequence's
    noise level (the median summed MAD over the canvas) plus the gradient term below: a
    multiple of the sequence's own noise, so that a clean wall stays untouched whatever the
    camera's noise, where a quantile would flag a fixed share of it. Chosen with
    ``mad_gradient_px`` by ``python bench/mosaic.py --choose`` on CMP textures b0006 and b0029
    (three seeds each), which the bench does not report on: the best mean gain over the
    median in the majority-occluded region among the settings that flag at most 0.01 % of the
    same walls rendered without occluders."""
    mad_gradient_px: Annotated[float, Field(ge=0.0)] = 1.0
    """The noise-level threshold grows by this × the median mosaic's gradient |∇I| (grey
    levels per px): residual misregistration of ~this many pixels raises the MAD of clean
    edges that much. (Not added to ``outlier_quantile`` or ``mad_threshold``.)"""
    outlier_quantile: Annotated[float, Field(gt=0.0, lt=1.0)] | None = None
    """Instead: the pixels above this quantile of the summed MAD (flags a fixed share)."""
    mad_threshold: Annotated[float, Field(gt=0.0)] | None = None
    """Instead: an absolute threshold (grey levels, summed over channels)."""
    majority_px: Annotated[int, Field(ge=1, le=31)] = 5
    appearance_extend: bool = True
    """Add foreground-coloured regions touching the MAD outliers (flat occluders have a low MAD)."""
    parallax_baseline_m: Annotated[float, Field(ge=0.0)] = 0.5
    """Where frames.json says where each frame was seen from (``viewpoint_m``, or the capture's
    pose), the background model's motion cue compares each frame with the two most
    overlapping frames seen from at least this far away — a burst from one place, or a pan
    about one centre, shows no parallax, so against its neighbours in order a tree in front
    of the wall looks as still as the wall. 0: neighbours in order only (a video)."""
    parallax_occluders: bool = True
    """Where frames.json gives the capture geometry (measured captures: the cameras, the
    wall, the canvas on it), find what stands in front of the wall in every view by its
    parallax between viewpoints at least ``parallax_baseline_m`` apart
    (:mod:`facadebot.mosaic.parallax`: moving against the cameras as a thing a metre or more
    in front does, by dense flow and, between views far apart, a plane sweep) — a tree by the
    facade that the median keeps, since no frame sees behind
    it — and let stage 2 rebuild it (the rebuild check keeps it: the parallax is its
    evidence). Without the geometry: nothing."""
    keep_background_median: bool = True
    """Stage 2 leaves the waiting pixels whose median looks like background (appearance model)
    as the median instead of rebuilding them by CPT: on real, not quite planar scenes parallax
    flags background that the median has right. False: plain CPT on everything left, as in
    the paper."""
    max_inpaint_steps: Annotated[int, Field(ge=0)] | None = 3000
    """At most this many exemplar patches in stage 2 (each costs ~10–30 ms): a huge hole —
    a wall seen through a tree in every frame — keeps the median beyond it, with a warning,
    rather than holding a worker for minutes. None: no limit."""
    keep_background_p_app: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.25
    """With ``keep_background_median``: a waiting pixel keeps the median where the median's
    colour has an appearance likelihood of background of at least this, and is rebuilt by
    CPT only below it (0.25: three times likelier foreground than background, the evidence
    that also adds a region to the target). Chosen by ``python bench/mosaic.py --choose`` on
    the same sequences as the outlier rule, over 0.08–0.25."""
    tau_back: Annotated[float, Field(gt=0.0, lt=1.0)] = 0.5
    """Timeline patches less likely than this to be background are not copied (stage 1)."""
    rebuild_check: bool = True
    """Keep a rebuilt region only where the frames support it (:mod:`facadebot.mosaic.regions`):
    a region CPT synthesised where, around it, at least two frames saw past the median (an
    occluder moving off the wall); a region stage 1 recovered where a second frame saw the
    same background. Elsewhere — parallax of a set-back roof, a pole, rain on glass — the
    median comes back (provenance ``kept_median``). False: every rebuild is kept, as in the
    paper."""
    rebuild_min_evidence: Annotated[float, Field(ge=0.0, le=1.0)] = 0.40
    """With ``rebuild_check``: the least share of a region's evidence pixels for its rebuild
    to stay (the CMP far tree: 0.51–0.83 for CPT, 0.83–0.91 for stage 1; parallax on the real
    sequences: at most 0.30 for CPT, 0.26 for stage 1, a rendered bay 3 m behind its wall at
    most 0.38 — set between them with those sequences in view; 0.45 until a lattice region
    over NE49's wall-3 tree, at 0.44, was refused: its majority-occluded region 14.65 dB
    against 18.87 rebuilt, every bench row and demo wall the same at both)."""
    lattice: bool = True
    """Stage 2 uses the facade's lattice (:mod:`facadebot.mosaic.lattice`): the periods along
    and across the wall measured on the median mosaic's known pixels (masked normalised
    autocorrelation); a hole is filled first from the same lattice position in the repeats
    that were seen (the best-agreeing ``lattice_repeats``' per-pixel median), then by CPT whose
    exemplars lie at lattice offsets, then by plain CPT (provenance ``lattice`` for the first
    two). A wall that does not repeat (no axis scoring ``lattice_min_score``) gets plain CPT.
    False: the paper's CPT stage."""
    lattice_min_score: Annotated[float, Field(gt=0.0, le=1.0)] = 0.2
    """An axis repeats when its autocorrelation peak's score (:mod:`facadebot.mosaic.lattice`:
    its prominence above the trough between the repeats, weighed by the overlap) reaches
    this: 0.22–0.76 on the axes of the CMP and procedural facades the bench renders that
    repeat, at most 0.16 on 40 seeds of plaster-like noise with stains and a shopfront
    (``tests/test_mosaic_lattice.py``). Set between those by hand, with the bench's CMP
    sequences in view (so their figures are not an independent test of it)."""
    lattice_min_period_px: Annotated[int, Field(ge=2)] = 16
    """The shortest period looked for (px): bricks and tiles repeat more finely than the bays
    and storeys that matter for a hole."""
    lattice_repeats: Annotated[int, Field(ge=1, le=16)] = 3
    """At most this many repeats (the best-agreeing around the pixel) vote in a lattice
    copy's per-pixel median."""
    patch_size_px: Annotated[int, Field(ge=3, le=101)] = 11
    search_radius_px: Annotated[int, Field(ge=1)] = 150
    tile_px: Annotated[int, Field(ge=64)] = 512
    max_memory_mb: Annotated[int, Field(ge=64)] = 2048

    @model_validator(mode="after")
    def _patch(self) -> Self:
        if self.outlier_quantile is not None and self.mad_threshold is not None:
            raise rule("outlier_quantile", "set outlier_quantile or mad_threshold, not both")
        if self.patch_size_px % 2 == 0:
            raise rule("patch_size_px", f"must be odd (got {self.patch_size_px})")
        if self.majority_px % 2 == 0:
            raise rule("majority_px", f"must be odd (got {self.majority_px})")
        if self.search_radius_px <= self.patch_size_px:
            raise rule(
                "search_radius_px",
                "must be greater than mosaic.patch_size_px "
                f"(got {self.search_radius_px} <= {self.patch_size_px})",
            )
        return self


class EkfSection(Section):
    """The pose EKF: motion model, sensor noise, gates, staleness and health limits."""

    motion: Literal["truck", "free"] = "truck"
    """``truck``: velocity turns with the yaw rate and sideways speed is ~0 (non-holonomic);
    ``free``: constant velocity, heading independent (a copter, a person with a phone)."""
    accel_noise_mps2: Annotated[float, Field(gt=0.0)] = 0.5
    accel_noise_per_mps: Annotated[float, Field(ge=0.0)] = 0.2
    """Process noise grows with speed: σ_a = accel_noise_mps2 + accel_noise_per_mps·|v|, the
    σ of continuous white-noise acceleration (spectral density σ_a², m²/s³)."""
    yaw_accel_noise_radps2: Annotated[float, Field(gt=0.0)] = 1.0
    gyro_bias_walk_radps: Annotated[float, Field(ge=0.0)] = 1e-4
    """Random walk of the gyro bias, rad/s per √s."""
    gps_uere_m: Annotated[float, Field(gt=0.0)] = 1.5
    """1-σ range error; a plain fix without GST sigmas gets σ = HDOP · gps_uere_m."""
    gps_speed_sigma_mps: Annotated[float, Field(gt=0.0)] = 0.3
    gps_velocity_min_speed_mps: Annotated[float, Field(ge=0.0)] = 1.0
    """GPS course and speed are fused only above this speed (course is noise when slow)."""
    heading_sigma_deg: Annotated[float, Field(gt=0.0)] = 3.0
    heading_bias_sigma_deg: Annotated[float, Field(gt=0.0)] = 5.0
    """Initial 1-σ of the heading source's slowly varying offset (a state of the filter)."""
    heading_bias_walk_deg: Annotated[float, Field(ge=0.0)] = 0.05
    """Random walk of that offset, degrees per √s."""
    declination_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 0.0
    """Magnetic declination, east positive, added to compass headings."""
    heading_offset_deg: Annotated[float | None, Field(ge=-180.0, le=180.0)] = None
    """Mounting yaw of the compass or IMU relative to the vehicle's forward axis. Unset: the
    filter uses 0 and estimates it from the GPS course over the first
    ``heading_calibration_distance_m`` driven (then applies it, and reports it)."""
    heading_calibration_distance_m: PositiveFloat = 15.0
    """Distance driven (straight-ish, at speed) over which the heading offset is estimated."""
    gps_latency_s: Annotated[float | None, Field(ge=0.0, le=2.0)] = None
    """Age of a GPS fix when it is stamped (receiver output and link). The fix is compared with
    the position that long ago (p − latency·v). Unset: 0 in the filter; ``facadebot ekf
    replay`` estimates it from the log (GPS course against the heading in turns)."""
    adaptive_process_noise: bool = True
    """Grow the process noise while GPS innovations run above their χ² bound (a motion model
    that does not fit: a fast vehicle, a hard turn), and shrink it back when they fit."""
    imu_accel_noise_mps2: Annotated[float, Field(gt=0.0)] = 0.8
    """σ of the acceleration error when the IMU's accelerations drive the prediction (spectral
    density σ², m²/s³), instead of ``accel_noise_mps2`` + ``accel_noise_per_mps``·|v|."""
    lateral_slip_deg: Annotated[float, Field(ge=0.0, lt=45.0)] = 3.0
    """The truck's sideways speed σ grows with speed by |v|·tan(this): tyres slip at speed."""
    gyro_sigma_radps: Annotated[float, Field(gt=0.0)] = 0.02
    wheel_sigma_mps: Annotated[float, Field(gt=0.0)] = 0.1
    lateral_sigma_mps: Annotated[float, Field(gt=0.0)] = 0.1
    """The truck's sideways-speed pseudo-measurement (ignored for ``free`` motion)."""
    gate_probability: Annotated[float, Field(gt=0.5, lt=1.0)] = 0.9999
    """Measurements whose Mahalanobis distance exceeds this χ² quantile are rejected."""
    max_delay_s: Annotated[float, Field(ge=0.0)] = 0.25
    """Measurements older than the filter by at most this are fused at the filter's time."""
    gps_timeout_s: PositiveFloat = 2.0
    heading_timeout_s: PositiveFloat = 1.0
    nis_window: Annotated[int, Field(ge=3, le=1000)] = 20
    position_sigma_degraded_m: PositiveFloat = 5.0
    position_sigma_failed_m: PositiveFloat = 25.0
    hdop_max: PositiveFloat = 5.0
    min_satellites: Annotated[int, Field(ge=0)] = 5
    imu_mount_ypr_deg: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: [0.0, 0.0, 0.0]
    )
    """Yaw, pitch, roll of the IMU in the vehicle frame (as ROS static_transform_publisher)."""

    @model_validator(mode="after")
    def _limits(self) -> Self:
        if self.position_sigma_failed_m <= self.position_sigma_degraded_m:
            raise rule(
                "position_sigma_failed_m",
                "must be greater than ekf.position_sigma_degraded_m "
                f"(got {self.position_sigma_failed_m} <= {self.position_sigma_degraded_m})",
            )
        return self


# --------------------------------------------------------------------------- robot devices


class SerialDevice(Section):
    port: str
    baud: int = 9600
    timeout_s: PositiveFloat = 2.0
    """Silence longer than this marks the device lost."""

    @model_validator(mode="after")
    def _baud(self) -> Self:
        _check_baud(self.baud)
        return self


def _check_baud(baud: int) -> None:
    if baud not in STANDARD_BAUDS:
        listed = ", ".join(map(str, STANDARD_BAUDS))
        raise rule("baud", f"must be one of {listed} (got {baud})")


class GpsDevice(SerialDevice):
    port: str = "/dev/ttyACM0"


class PtzDevice(SerialDevice):
    port: str = "/dev/ttyUSB0"
    address: Annotated[int, Field(ge=1, le=7)] = 1
    """VISCA camera address on the daisy chain."""
    pan_counts_per_deg: PositiveFloat = 14.4
    """Position counts per degree of pan for the camera model (see its VISCA manual)."""
    tilt_counts_per_deg: PositiveFloat = 14.4
    move_timeout_s: PositiveFloat = 30.0


class CanBusDevice(Section):
    interface: Literal["socketcan", "slcan", "virtual", "udp_multicast"] = "socketcan"
    channel: str = "can0"
    bitrate: Literal[125_000, 250_000, 500_000, 1_000_000] = 1_000_000
    node_id: Annotated[int, Field(ge=1, le=127)] = 100
    esc_index: Annotated[int, Field(ge=0, le=19)] = 0
    """Index of the drive ESC in ``uavcan.equipment.esc.RawCommand.cmd``."""
    servo_actuator_id: Annotated[int, Field(ge=0, le=255)] = 0
    command_rate_hz: Annotated[float, Field(ge=10.0, le=400.0)] = 50.0
    node_timeout_s: PositiveFloat = 3.0
    """A node whose NodeStatus is older than this is lost."""
    hop_limit: Annotated[int, Field(ge=0, le=255)] = 0
    """``udp_multicast`` only: the frames' IPv4 TTL / IPv6 hop limit. 0 keeps them on this
    host; raise it only to bridge CAN between machines on a LAN on purpose."""
    port: Port = 43113
    """``udp_multicast`` only: the UDP port. Buses on one host are told apart by it, not by
    their group (Linux delivers a multicast datagram to every socket on its port)."""
    stream_priority: Annotated[int, Field(ge=0, le=99)] = 10
    """SCHED_FIFO priority of the 50 Hz command stream's thread (0: the normal scheduler).
    Needs CAP_SYS_NICE or an RLIMIT_RTPRIO at least this high (the onboard unit's
    ``LimitRTPRIO=``); refused, the thread runs at normal priority and says so once."""


class MavlinkDevice(Section):
    url: str = "udpin:0.0.0.0:14552"
    """pymavlink connection string of the orientation sensor board."""
    timeout_s: PositiveFloat = 1.0


class VideoDevice(Section):
    source: str = "/dev/video0"
    """V4L2 device, device index, video file or stream URL (``http://…/stream.mjpg``, ``rtsp://…``)."""
    timeout_s: PositiveFloat = 2.0
    """No frame for this long marks the camera lost (and the source is reopened)."""
    open_timeout_s: PositiveFloat = 3.0
    """Stream URLs: FFMPEG's open timeout (CAP_PROP_OPEN_TIMEOUT_MSEC)."""
    read_timeout_s: PositiveFloat = 2.0
    """Stream URLs: FFMPEG's read timeout (CAP_PROP_READ_TIMEOUT_MSEC); a frozen server costs
    this long, not FFMPEG's default 30 s."""


class DevicesSection(Section):
    gps: GpsDevice = GpsDevice()
    ptz: PtzDevice = PtzDevice()
    can: CanBusDevice = CanBusDevice()
    imu: MavlinkDevice = MavlinkDevice()
    video: VideoDevice = VideoDevice()

    @model_validator(mode="after")
    def _distinct_ports(self) -> Self:
        if self.gps.port == self.ptz.port:
            raise rule("ptz.port", f"must differ from devices.gps.port (both {self.ptz.port!r})")
        return self


class GcsSection(Section):
    """MAVLink link to the ground station; the robot shows up as a rover (README "Ground
    station": URLs, signing, the mode, command and parameter tables, failsafe)."""

    enabled: bool = True
    """False: no ground-station link (the robot is watched and stopped another way)."""
    url: str = "udpout:127.0.0.1:14550"
    """``udpout:HOST:PORT`` (send to a ground station listening there, as QGroundControl
    and MAVProxy do on 14550), ``udpin:HOST:PORT`` (listen; reply to whoever sent a valid
    message) or a serial device of a telemetry radio (``/dev/ttyUSB0``, with ``baud``)."""
    baud: int = 57600
    """Serial URLs only: the telemetry radio's baud rate."""
    system_id: Annotated[int, Field(ge=1, le=255)] = 1
    component_id: Annotated[int, Field(ge=1, le=255)] = 1
    """1 (autopilot): QGroundControl only makes a vehicle of a HEARTBEAT from component 1."""
    autopilot: Literal["generic", "ardupilot"] = "generic"
    """HEARTBEAT autopilot id: ``generic`` (0) or ``ardupilot`` (3; QGroundControl then
    shows Rover mode names but expects ArduPilot's whole parameter set)."""
    heartbeat_hz: Annotated[float, Field(gt=0.0, le=10.0)] = 1.0
    link_timeout_s: PositiveFloat = 5.0
    """No GCS heartbeat for this long is a lost link (failsafe)."""
    failsafe_enabled: bool = True
    """Whether a lost link (after a ground station was heard once) triggers
    ``failsafe_action``; parameter FS_GCS_ENABLE."""
    failsafe_action: Literal["hold", "rtl"] = "hold"
    """What the daemon does on a lost link: stop and hold, or return to the start."""
    manual_timeout_s: PositiveFloat = 1.5
    """In MANUAL, no MANUAL_CONTROL for this long sets throttle and steering neutral
    (ArduPilot's FS_TIMEOUT default)."""
    max_rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 10.0
    """Fastest telemetry rate a ground station may ask for (SET_MESSAGE_INTERVAL,
    REQUEST_DATA_STREAM)."""
    signing_key: FilePath | None = None
    """MAVLink 2 signing passphrase file (``facadebot gcs keygen``; mode 0600). Set: every
    frame sent is signed and unsigned or wrongly signed frames are ignored and counted.
    Unset: no signing — anyone on the link can command the robot."""

    @model_validator(mode="after")
    def _gcs_baud(self) -> Self:
        _check_baud(self.baud)
        return self


class SpoolSection(Section):
    """Onboard capture spool: every frame is written here before it is published."""

    dir: FilePath = Path("/var/lib/facadebot/spool")
    max_bytes: Annotated[int, Field(gt=0)] = 20 * 1024**3
    min_free_bytes: Annotated[int, Field(ge=0)] = 1024**3


class StoreSection(Section):
    """The worker's durable frame store."""

    dir: FilePath = Path("/var/lib/facadebot/frames")
    max_bytes: Annotated[int, Field(gt=0)] = 200 * 1024**3
    """Frames stored at most (image bytes); past it the worker refuses new frames, says so,
    and the robots keep them in their spools."""
    min_free_bytes: Annotated[int, Field(ge=0)] = 2 * 1024**3
    """Free space the store's filesystem keeps (mosaic outputs need room too)."""


class WorkerSection(Section):
    """The offboard worker process: identity, queues, mosaic pool, status and health."""

    id: Annotated[str, Field(pattern=ROBOT_ID)] = "worker-0"
    """Names this worker in its liveliness token and status key."""
    queue_frames: Annotated[int, Field(ge=16, le=100_000)] = 1024
    """Captures received and not yet stored, at most; when full, the newest is dropped
    unacknowledged (counted) and its robot sends it again."""
    batch_frames: Annotated[int, Field(ge=1, le=10_000)] = 64
    """Frames stored per group commit (one directory fsync, one SQLite commit, one ack)."""
    processes: Annotated[int, Field(ge=1, le=64)] = 1
    """Mosaic jobs built at once, each in its own process."""
    mosaic_timeout_s: Annotated[float, Field(gt=0.0)] = 3600.0
    """A mosaic job running longer than this is wedged: the watchdog stops being fed."""
    status_period_s: Annotated[float, Field(gt=0.0, le=3600.0)] = 2.0
    """How often the worker status is published (and STATUS= sent to systemd)."""


class ShardSection(Section):
    """Which walls this worker builds when several share the load."""

    index: Annotated[int, Field(ge=0)] = 0
    count: Annotated[int, Field(ge=1)] = 1

    @model_validator(mode="after")
    def _in_range(self) -> Self:
        if self.index >= self.count:
            raise rule("index", f"must be less than shard.count (got {self.index} >= {self.count})")
        return self


class SimSection(Section):
    """The simulator (``facadebot sim devices``): its world, sensor models, devices and clock."""

    seed: int = 0
    scenario: str = "nominal"
    """A name of ``facadebot.sim.scenarios.SCENARIOS``: occluders and scheduled faults."""
    dt_s: Annotated[float, Field(gt=0.0, le=1.0)] = 0.02
    """The vehicle model's step."""
    realtime_factor: Annotated[float, Field(gt=0.0, le=100.0)] = 1.0
    """Simulated seconds per real second. ``facadebot sim mission`` (``--speed`` overrides it)
    starts the simulator and the onboard daemon with ``FACADEBOT_TIME_SCALE`` at this value,
    so both run on one scaled clock (``facadebot.timebase``); ``facadebot sim devices`` run
    alone refuses a value its own ``FACADEBOT_TIME_SCALE`` does not match."""
    truth_rate_hz: Annotated[float, Field(gt=0.0, le=100.0)] = 10.0
    """Lines per second of ``truth.jsonl`` (events are written when they happen)."""
    # world and renderer
    render_range_m: PositiveFloat = 150.0
    """Buildings within this distance of the target are drawn."""
    texture_m_per_px: Annotated[float, Field(ge=0.002, le=0.5)] = 0.02
    """The target's facade textures (the truth for scoring)."""
    context_texture_m_per_px: Annotated[float, Field(ge=0.002, le=1.0)] = 0.05
    """The other buildings' facade textures."""
    camera_rate_hz: Annotated[float, Field(gt=0.0, le=60.0)] = 10.0
    camera_noise_sigma: Annotated[float, Field(ge=0.0, le=50.0)] = 2.0
    """Sensor noise, grey levels (1 σ)."""
    camera_jpeg_quality: Annotated[int, Field(ge=10, le=100)] = 85
    illumination_sigma: Annotated[float, Field(ge=0.0, le=1.0)] = 0.08
    """Drift of the light (log gain, 1 σ) as clouds pass; auto-exposure follows it."""
    auto_exposure_s: PositiveFloat = 0.6
    """Time constant of the camera's auto-exposure."""
    # GPS
    gps_rate_hz: Annotated[float, Field(gt=0.0, le=50.0)] = 5.0
    gps_noise_m: Annotated[float, Field(ge=0.0)] = 0.02
    """White noise per axis (1 σ) under open sky; grows with HDOP in street canyons. The
    default is an RTK receiver's, what a surveying robot driving ~1 m from walls carries; a
    consumer receiver is ~1.5 m (with a 1 m bias and 3 m of multipath: give the planner a
    clearance of several metres then)."""
    gps_bias_sigma_m: Annotated[float, Field(ge=0.0)] = 0.02
    """Slowly varying error per axis (1 σ of a Gauss–Markov process)."""
    gps_bias_time_s: PositiveFloat = 60.0
    gps_multipath_range_m: Annotated[float, Field(ge=0.0)] = 10.0
    """Closer than this to a building, reflections pull the fix away from it …"""
    gps_multipath_max_m: Annotated[float, Field(ge=0.0)] = 0.3
    """… by up to this at the wall."""
    gps_dropout_per_min: Annotated[float, Field(ge=0.0)] = 0.0
    """Random losses of fix per minute (besides injected ones)."""
    gps_dropout_s: PositiveFloat = 3.0
    gps_altitude_m: float = 400.0
    # orientation board
    imu_rate_hz: Annotated[float, Field(gt=0.0, le=1000.0)] = 50.0
    """ATTITUDE and SCALED_IMU2 until the driver asks for other rates."""
    attitude_noise_deg: Annotated[float, Field(ge=0.0)] = 0.3
    gyro_noise_dps: Annotated[float, Field(ge=0.0)] = 0.2
    gyro_bias_dps: Annotated[float, Field(ge=0.0)] = 0.3
    """1 σ of the gyro's constant bias (drawn once per run)."""
    compass_noise_deg: Annotated[float, Field(ge=0.0)] = 2.0
    compass_bias_deg: Annotated[float, Field(ge=0.0)] = 2.0
    """1 σ of the compass's constant error (drawn once per run)."""
    magnetic_declination_deg: Annotated[float, Field(ge=-180.0, le=180.0)] = 0.0
    """East positive; the robot config written for the daemon gets the same ekf.declination_deg."""
    # drive train
    esc_timeout_s: PositiveFloat = 0.5
    """The ESC and servo nodes' own command timeout: silence → neutral."""
    servo_rate_dps: PositiveFloat = 300.0
    accel_mps2: PositiveFloat = 2.0
    brake_mps2: PositiveFloat = 4.0
    wheel_slip: Annotated[float, Field(ge=0.0, le=0.9)] = 0.0
    """Ground speed = wheel speed × (1 − wheel_slip)."""
    # PTZ head
    ptz_counts_per_s: PositiveFloat = 2000.0
    """Pan/tilt speed at full VISCA speed, position counts per second."""
    zoom_max_x: Annotated[float, Field(ge=1.0, le=100.0)] = 20.0
    """Optical zoom at the tele end; the field of view shrinks by 1 … this."""
    zoom_tele_counts: Annotated[int, Field(ge=1, le=0xFFFF)] = 0x4000
    # CAN
    can_channel: str = "239.74.163.2"
    """The udp_multicast group of the simulated CAN bus (frames stay on this host: TTL 0)."""
    can_port: Port = 43114
    """Its UDP port: what keeps it apart from other buses on this host (not the group)."""
    esc_node_id: Annotated[int, Field(ge=1, le=127)] = 20
    servo_node_id: Annotated[int, Field(ge=1, le=127)] = 21

    @model_validator(mode="after")
    def _rates(self) -> Self:
        for name, rate in (("gps_rate_hz", self.gps_rate_hz), ("imu_rate_hz", self.imu_rate_hz)):
            if rate * self.dt_s > 1.0 + 1e-9:
                raise rule(
                    name,
                    f"must be at most 1 / sim.dt_s = {1.0 / self.dt_s:g} Hz (got {rate:g})",
                )
        if self.esc_node_id == self.servo_node_id:
            raise rule(
                "servo_node_id", f"must differ from sim.esc_node_id (both {self.esc_node_id})"
            )
        return self


# --------------------------------------------------------------------------- onboard daemon


class ScanSection(Section):
    """How the daemon runs the scan: when it starts, how it frames and captures each span."""

    start: Literal["auto", "operator"] = "auto"
    """``auto``: arm and start scanning once every input is healthy; ``operator``: wait for
    an arm and AUTO command from the ground station."""
    overlap: Annotated[float, Field(ge=0.0, lt=0.9)] = 0.5
    """Shots across a span wider than the field of view overlap by this fraction of it."""
    frames_per_shot: Annotated[int, Field(ge=1, le=50)] = 3
    """Frames grabbed at each PTZ position (a short burst: people walking through differ)."""
    settle_s: Annotated[float, Field(ge=0.0, le=10.0)] = 0.3
    """Wait after the PTZ reports completion before the first frame (the head rings)."""
    zoom: Annotated[int, Field(ge=0, le=0x4000)] = 0
    """Lens position used for scanning (VISCA counts; the [camera] fields of view are at it)."""
    pan_limit_deg: Annotated[float, Field(gt=0.0, le=180.0)] = 170.0
    """The head's pan range (±); a shot beyond it is clamped to it, with a warning."""
    tilt_rows_max: Annotated[int, Field(ge=1, le=6)] = 3
    """A wall whose top is above the view at the guard's tilt (close by, in an alley) gets
    more rows of shots, each tilted up by fov_v × (1 − overlap), until its top is framed —
    at most this many rows; 1: one row at the guard's tilt only."""
    tilt_max_deg: Annotated[float, Field(gt=0.0, le=90.0)] = 60.0
    """The head's highest tilt (no row is aimed above it)."""
    tilt_rows_min_seen: Annotated[float, Field(ge=0.0, le=1.0)] = 0.66
    """No further rows where the guard's row already sees this share of the wall's height
    from the ground (each row costs a head move, a settle and a burst at every guard, and
    the worker registers every frame: on the demo's Hall A, 0 — every wall topped — doubled
    the frames and made the 72-frame wall's mosaic the mission's longest job). 0: always
    frame the top."""
    shot_retries: Annotated[int, Field(ge=0, le=10)] = 2
    """A shot whose PTZ move or frame fails is tried this many more times, then its guard is skipped."""
    joint_overlap_m: Annotated[float, Field(ge=0.0, le=20.0)] = 1.5
    """Where a guard's span meets another guard's on the same wall with less wall than this in
    common, both are widened by half the shortfall, so that the two guards' frames share at
    least this much — what the worker's registration needs to join them, and more than a tree
    at the joint hides (GOODNESSGREEDY's spans tile a wall and often just touch). It costs a
    shot per row where a widened span no longer fits the shots it had (on the demo's Hall A,
    about a sixth more frames: 210 and 213 against 180). 0: the spans as planned."""


class NavigationSection(Section):
    """Path following: pure pursuit on the bicycle model, speed profile, arrival, stuck."""

    lookahead_min_m: PositiveFloat = 2.0
    lookahead_time_s: Annotated[float, Field(ge=0.0)] = 1.5
    """Look-ahead distance = max(lookahead_min_m, speed × lookahead_time_s)."""
    arrival_tolerance_m: PositiveFloat = 0.5
    decel_mps2: PositiveFloat = 1.0
    """Speed profile into the guard: v ≤ √(2 · decel · remaining distance)."""
    lateral_accel_mps2: PositiveFloat = 1.5
    """Speed in curves: v ≤ √(lateral_accel / curvature)."""
    min_speed_mps: PositiveFloat = 0.15
    """Crawl speed near the guard, so that the last centimetres are driven."""
    speed_gain: Annotated[float, Field(ge=0.0)] = 0.5
    """Throttle correction per m/s of speed error (feedforward: speed / max_speed)."""
    stuck_time_s: PositiveFloat = 10.0
    stuck_progress_m: PositiveFloat = 1.0
    """No progress of this much along the path within stuck_time_s is stuck (keep it above
    the pose's noise)."""
    max_replans: Annotated[int, Field(ge=0, le=10)] = 2
    """Stuck: re-plan the path this many times, then skip the guard with the reason."""
    backup_m: Annotated[float, Field(ge=0.0, le=5.0)] = 1.0
    """Stuck: first reverse this far (turning the nose toward the path), then re-plan from
    there — the way out of a nose-in corner a forward-only truck cannot turn in. 0: never
    reverse (an ESC without reverse)."""
    backup_speed_mps: PositiveFloat = 0.3
    backup_time_s: PositiveFloat = 8.0
    """A back-up that has not covered ``backup_m`` by then ends there (blocked behind too)."""
    corner_cut_m: Annotated[float, Field(ge=0.0)] = 0.25
    """The chord to the look-ahead point may pass this much closer to a building than
    planning.clearance_m; where it would pass closer (a corner of the path round a building),
    the look-ahead — and with it the speed, v ≤ look-ahead / lookahead_time_s — shrinks until
    it does not. Pure pursuit cuts every corner by a fraction of its look-ahead: at 3 m/s the
    4.5 m look-ahead cut a building's corner to 0.36 m."""


DriverName = Literal["gps", "imu", "esc", "ptz", "camera"]


def _every_driver() -> list[DriverName]:
    return ["gps", "imu", "esc", "ptz", "camera"]


class FailsafeSection(Section):
    """When the robot holds (ArduPilot-like defaults), and when it may go on."""

    required_drivers: list[DriverName] = Field(default_factory=_every_driver)
    """Drivers whose loss (link lost or silent) puts the robot in hold."""
    ekf_failed: bool = True
    """Hold while the EKF's position health is failed."""
    geofence_tolerance_m: Annotated[float, Field(ge=0.0)] = 0.5
    """Hold when the pose is closer to a building than planning.clearance_m less this (the
    position's noise near walls: multipath pulls a fix by decimetres)."""
    site_margin_m: Annotated[float, Field(ge=0.0)] = 5.0
    """Hold when the pose is further than this outside the site (the free space within
    planning.d_max_m of the target): room for a turn at a guard on the site's edge."""
    loop_stall_s: Annotated[float, Field(gt=0.0, le=5.0)] = 0.2
    """A main loop that has not run for this long is stalled (seen by a watchdog thread)."""
    resume_after_s: Annotated[float, Field(ge=0.0)] = 2.0
    """A condition must be healthy this long before the robot may go on."""
    resume: Literal["auto", "operator"] = "auto"
    """``auto``: resume by itself; ``operator``: stay in hold until a continue command."""
    fence_recovery: Literal["back_away", "hold"] = "back_away"
    """A geofence breach while driving, with every other condition healthy: ``back_away``
    drives slowly (navigation.backup_speed_mps), forward or in reverse, whichever leads
    away, straight out of the fence and ``fence_recovery_margin_m`` beyond it, then holds
    as usual (ArduPilot's fence actions let a rover return inside); ``hold``: neutral where
    it stands — nothing can make the condition healthy again but the operator."""
    fence_recovery_margin_m: Annotated[float, Field(ge=0.0, le=2.0)] = 0.3
    """How far past the fence's limit the recovery drives (so noise does not re-trip it)."""
    fence_recovery_time_s: PositiveFloat = 10.0
    """A recovery that is not out by then (or that has not come 0.1 m back from its deepest
    point in 3 s) stops and holds."""


class RuntimeSection(Section):
    """The onboard process itself."""

    state_dir: FilePath = Path("/var/lib/facadebot/state")
    """Coverage, planner, guards and mission history, rewritten atomically after each change."""
    startup_timeout_s: PositiveFloat = 10.0
    """READY=1 is sent once every driver has made its first connection attempt, or after this."""
    pose_rate_hz: Annotated[float, Field(ge=20.0, le=200.0)] = 50.0
    """The EKF publishes the pose at most this often (after fused measurements, and at
    least at 20 Hz by prediction when measurements are sparse)."""
    shutdown_timeout_s: Annotated[float, Field(gt=0.0, le=10.0)] = 1.5
    """SIGTERM: neutral, PTZ stop and the capture in progress must finish within this."""


# --------------------------------------------------------------------------- processes


class RobotWorldSection(WorldSection):
    """On the robot the footprint file is required: it must scan a real building."""

    footprints: FilePath


class RobotConfig(Section):
    """``robot.toml``: the onboard daemon."""

    world: RobotWorldSection
    planning: PlanningSection = PlanningSection()
    camera: CameraSection = CameraSection()
    vehicle: VehicleSection = VehicleSection()
    ekf: EkfSection = EkfSection()
    scan: ScanSection = ScanSection()
    navigation: NavigationSection = NavigationSection()
    failsafe: FailsafeSection = FailsafeSection()
    runtime: RuntimeSection = RuntimeSection()
    devices: DevicesSection = DevicesSection()
    gcs: GcsSection = GcsSection()
    zenoh: ZenohSection = ZenohSection()
    spool: SpoolSection = SpoolSection()
    capture: CaptureSection = CaptureSection()
    logging: LoggingSection = LoggingSection()


class SimConfig(Section):
    """``sim.toml``: the simulator standing in for the robot and its world."""

    world: WorldSection = WorldSection()
    planning: PlanningSection = PlanningSection(clearance_m=1.0)
    """The simulated truck keeps 1 m from walls: its body is 0.55 × 0.30 m and the GPS is
    pulled up to [sim] gps_multipath_max_m off near them."""
    camera: CameraSection = CameraSection()
    vehicle: VehicleSection = VehicleSection(motor_rpm_per_mps=3000.0)
    """The simulated truck's ESC reports its motor's rpm, 3000 per m/s."""
    ekf: EkfSection = EkfSection()
    sim: SimSection = SimSection()
    zenoh: ZenohSection = ZenohSection()
    logging: LoggingSection = LoggingSection()


class WorkerConfig(Section):
    """``worker.toml``: the offboard mosaic worker."""

    zenoh: ZenohSection = ZenohSection()
    worker: WorkerSection = WorkerSection()
    store: StoreSection = StoreSection()
    shard: ShardSection = ShardSection()
    mosaic: MosaicSection = MosaicSection()
    logging: LoggingSection = LoggingSection()


class ToolsConfig(Section):
    """``tools.toml``: settings of ``facadebot plan``, ``mosaic`` and ``world``."""

    world: WorldSection = WorldSection()
    planning: PlanningSection = PlanningSection()
    camera: CameraSection = CameraSection()
    mosaic: MosaicSection = MosaicSection()
    ekf: EkfSection = EkfSection()


AnyConfig = RobotConfig | SimConfig | WorkerConfig | ToolsConfig

KINDS: dict[str, type[Section]] = {
    "robot": RobotConfig,
    "sim": SimConfig,
    "worker": WorkerConfig,
    "tools": ToolsConfig,
}
"""Config kind → top-level model. A file's kind is its name's first word unless given."""
