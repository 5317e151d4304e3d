"""Scoring a simulated mission against the simulator's truth: mission.json, track.csv, report.html.

What is measured, and how:

- **Captures**: *taken* is the daemon's own count (its state file, restarts included),
  *stored* the frames the worker's store holds, *in spool* those the robot still holds;
  *lost* = taken − stored − in spool (a capture is lost only if it is in neither).
- **Coverage against the truth**: every stored frame is re-rendered from the *true* camera
  pose at its time (the simulator's truth log: position, yaw, pan, tilt), and each bucket of
  the planner's facade (the daemon's own scene, ``[planning]``) counts as captured when at
  least two of three points on its centre line (¼, ½, ¾ of the wall's height) land in some
  frame on that wall — or on an occluder in front of it: a tree hides the wall from one view,
  not from the scan. Coverage is the captured share of the *coverable* facade (buckets some
  position can see), per wall and overall.
- **Mosaics**: each wall's ``mosaic.png`` and ``median.png`` are rectified onto the wall —
  texture pixel → wall (s, z) → the reference frame's pixels through the true camera
  (:func:`facadebot.camera_geometry.wall_to_image`) → the canvas (the mosaic's own
  ``to_canvas``) — and compared with the truth texture where the canvas saw the wall: PSNR and
  SSIM, and the same in the *majority-occluded* region (texels hidden by an occluder in more
  of the frames the mosaic kept that saw them than not, from the same true renders); the same
  PSNRs again after one least-squares gain per channel (``exposure_matched``: the camera's
  auto-exposure, not the mosaic, sets the wall's brightness); and each kept frame's
  registration against the true cameras (``registration_error_px``). Each frame's true camera
  is the pose the simulator rendered it from (the truth log's ``frame`` lines).
- **Path**: planned = the paths the navigator was given (the daemon's log), driven = the
  simulated odometer.
"""

from __future__ import annotations

import base64
import contextlib
import csv
import io
import json
import math
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from facadebot.camera_geometry import CameraPose, Intrinsics, camera_pose, wall_to_image
from facadebot.capture.message import CaptureMeta
from facadebot.config import SimConfig, load_config
from facadebot.config.schema import RobotConfig
from facadebot.mosaic.quality import psnr, ssim
from facadebot.planning.plan import candidates, goodness_params
from facadebot.planning.scene import build_scene as planning_scene
from facadebot.world import FacadeWall, World

from .mission import MissionRun, store_walls
from .render import Renderer
from .scenarios import scenario
from .scene import Scene, SceneParams, build_scene
from .site import sim_world

FloatArray = npt.NDArray[np.float64]
RENDER_SCALE = 0.25
"""Truth renders for coverage and occlusion at a quarter of the camera's resolution."""
OCCLUSION_GRID_M = 0.1
"""Texel size of the occlusion count (the majority-occluded region)."""
OCCLUDERS = {"near_tree", "far_tree", "sign", "car", "person"}
REGISTRATION_LIMIT_PX = 1.5
"""A kept frame placed farther than this from the truth is counted as misplaced (its own px)."""


# --------------------------------------------------------------------------- truth


STATE_KEYS = ("t_s", "x_m", "y_m", "yaw_rad", "pan_rad", "tilt_rad")


@dataclass
class Truth:
    """The simulator's truth log: states at ~10 Hz, the pose of every camera frame served
    (``frame`` lines; none in a log from before they were written) and events."""

    mono_ns: npt.NDArray[np.int64]
    t_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    pan_rad: FloatArray
    tilt_rad: FloatArray
    lat: FloatArray
    lon: FloatArray
    driven_m: FloatArray
    events: list[dict[str, Any]]
    frame_sent_ns: npt.NDArray[np.int64] = field(
        default_factory=lambda: np.zeros(0, dtype=np.int64)
    )
    frames: dict[str, FloatArray] = field(default_factory=dict)
    """Per served frame, :data:`STATE_KEYS`, in the order of ``frame_sent_ns``."""

    @classmethod
    def read(cls, path: Path) -> Truth:
        rows: list[dict[str, Any]] = []
        frames: list[dict[str, Any]] = []
        events: list[dict[str, Any]] = []
        by_type = {"state": rows, "frame": frames}
        for line in path.read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            by_type.get(row.get("type"), events).append(row)
        if not rows:
            raise ValueError(f"{path}: no truth states")

        def col(key: str, source: list[dict[str, Any]] = rows) -> FloatArray:
            return np.array([r[key] for r in source], dtype=np.float64)

        def angles(source: list[dict[str, Any]]) -> dict[str, FloatArray]:
            return {
                "t_s": col("t_s", source),
                "x_m": col("x_m", source),
                "y_m": col("y_m", source),
                "yaw_rad": np.unwrap(np.radians(col("yaw_deg", source))),
                "pan_rad": np.unwrap(np.radians(col("pan_deg", source))),
                "tilt_rad": np.radians(col("tilt_deg", source)),
            }

        frames.sort(key=lambda r: r["sent_ns"])
        return cls(
            np.array([r["mono_ns"] for r in rows], dtype=np.int64),
            **angles(rows),
            lat=col("lat"),
            lon=col("lon"),
            driven_m=col("driven_m"),
            events=events,
            frame_sent_ns=np.array([r["sent_ns"] for r in frames], dtype=np.int64),
            frames=angles(frames) if frames else {},
        )

    def at(self, mono_ns: int) -> dict[str, float]:
        """The state at ``mono_ns`` (linear between log rows)."""
        t = float(mono_ns)
        grid = self.mono_ns.astype(float)
        return {name: float(np.interp(t, grid, getattr(self, name))) for name in STATE_KEYS}

    def frame_at(self, received_ns: int) -> dict[str, float]:
        """The pose of the camera frame a client received at ``received_ns``: the last one
        served before it. Where the log has no frame lines, or none before, the state at
        ``received_ns`` — which a head starting to move within the 10 Hz states' step
        blurs into the frame (seen: 1–2.5° of pan on the last frame of a burst)."""
        i = int(np.searchsorted(self.frame_sent_ns, received_ns, side="right")) - 1
        if i < 0:
            return self.at(received_ns)
        return {name: float(self.frames[name][i]) for name in STATE_KEYS}


def true_camera(truth: Truth, meta: CaptureMeta) -> tuple[CameraPose, float]:
    """The camera that took the frame ``meta`` describes, and its simulated time."""
    s = truth.frame_at(meta.t_mono_ns)
    pose = camera_pose(
        s["x_m"],
        s["y_m"],
        s["yaw_rad"],
        s["pan_rad"],
        s["tilt_rad"],
        mount_height_m=meta.camera.mount_height_m,
        mount_forward_m=meta.camera.mount_forward_m,
    )
    return pose, s["t_s"]


def scaled(k: Intrinsics, f: float) -> Intrinsics:
    return Intrinsics(
        k.fx * f,
        k.fy * f,
        (k.cx + 0.5) * f - 0.5,
        (k.cy + 0.5) * f - 0.5,
        max(1, round(k.width * f)),
        max(1, round(k.height * f)),
    )


# --------------------------------------------------------------------------- per frame


@dataclass
class FrameView:
    """One stored frame, seen again from the true camera."""

    meta: CaptureMeta
    pose: CameraPose
    t_s: float
    ids: npt.NDArray[np.int16]
    """Surface ids of the true render at RENDER_SCALE."""


def project_ids(view: FrameView, k: Intrinsics, points: FloatArray) -> npt.NDArray[np.int16]:
    """The surface id under each world point in the view (−2 outside the frame)."""
    cam = view.pose.to_camera(points)
    z = cam[:, 2]
    out = np.full(len(points), -2, dtype=np.int16)
    front = z > 1e-3
    u = np.full(len(points), -1.0)
    v = np.full(len(points), -1.0)
    u[front] = k.fx * cam[front, 0] / z[front] + k.cx
    v[front] = k.fy * cam[front, 1] / z[front] + k.cy
    inside = front & (u >= 0) & (v >= 0) & (u <= k.width - 1) & (v <= k.height - 1)
    out[inside] = view.ids[np.round(v[inside]).astype(int), np.round(u[inside]).astype(int)]
    return out


def wall_points(wall: FacadeWall, s: FloatArray, z: FloatArray) -> FloatArray:
    a = np.array([*wall.start, 0.0])
    d = np.array([*wall.direction, 0.0])
    return np.asarray(a + np.outer(s, d) + np.outer(z, [0.0, 0.0, 1.0]), dtype=float)


# --------------------------------------------------------------------------- the report


@dataclass
class WallScore:
    id: int
    frames: int
    mosaic: str | None
    coverage: float | None
    psnr_db: float | None = None
    ssim: float | None = None
    median_psnr_db: float | None = None
    median_ssim: float | None = None
    majority_occluded_m2: float = 0.0
    psnr_majority_db: float | None = None
    median_psnr_majority_db: float | None = None
    registration_px: list[float] = field(default_factory=list)
    """Each kept frame's placement against the truth (:func:`registration_errors`)."""
    exposure_matched: dict[str, Any] = field(default_factory=dict)
    """The PSNRs again after one gain per channel (:func:`exposure_matched`), and the gains."""
    images: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        def r(v: float | None, n: int = 2) -> float | None:
            return None if v is None or not math.isfinite(v) else round(v, n)

        return {
            "id": self.id,
            "frames": self.frames,
            "mosaic": self.mosaic,
            "coverage": r(self.coverage, 4),
            "psnr_db": r(self.psnr_db),
            "ssim": r(self.ssim, 4),
            "median_psnr_db": r(self.median_psnr_db),
            "median_ssim": r(self.median_ssim, 4),
            "majority_occluded_m2": round(self.majority_occluded_m2, 2),
            "psnr_majority_occluded_db": r(self.psnr_majority_db),
            "median_psnr_majority_occluded_db": r(self.median_psnr_majority_db),
            "registration_error_px": (
                {
                    "median": r(float(np.median(self.registration_px))),
                    "max": r(max(self.registration_px)),
                    "frames_over_1_5": sum(e > REGISTRATION_LIMIT_PX for e in self.registration_px),
                }
                if self.registration_px
                else None
            ),
            "exposure_matched": (
                {k: (r(v) if isinstance(v, float) else v) for k, v in self.exposure_matched.items()}
                or None
            ),
        }


def score(run: MissionRun) -> dict[str, Any]:
    """Score ``run`` and write mission.json, track.csv and report.html into its folder."""
    out = run.options.out
    assert run.robot_config is not None
    robot = load_config(run.robot_config, kind="robot")
    assert isinstance(robot, RobotConfig)
    sim_config = (
        SimConfig()
        if run.options.sim_config is None
        else load_config(run.options.sim_config, "sim")
    )
    assert isinstance(sim_config, SimConfig)
    devices = run.devices
    sim_section = sim_config.sim.model_copy(update={"seed": devices["seed"]})
    world = sim_world(robot.world.footprints, robot.world)
    start = devices["start"]
    scene = build_scene(
        world,
        scenario(devices["scenario"]),
        SceneParams.from_section(sim_section),
        keep_clear=((start["x_m"], start["y_m"]),),
    )
    truth = Truth.read(Path(devices["truth"]))
    k = Intrinsics.from_fov(
        robot.camera.fov_h_deg,
        robot.camera.fov_v_deg,
        robot.camera.width_px,
        robot.camera.height_px,
    )
    renderer = Renderer(scene)
    walls_status = store_walls(run.store) if run.store is not None else []
    views_by_wall: dict[int, list[FrameView]] = {}
    passes = store_passes(run.store, robot.capture.robot_id) if run.store is not None else {}
    for w in walls_status:  # the pass the worker mosaicked, where there is one
        mosaic_dir = w["mosaic"].get("dir")
        if mosaic_dir:
            passes[int(w["wall"])] = Path(mosaic_dir).parent
    small = scaled(k, RENDER_SCALE)
    stored = stored_metas(run.store, robot.capture.robot_id) if run.store is not None else {}
    for wall_id, metas in stored.items():
        views = []
        for meta in metas:
            pose, t_s = true_camera(truth, meta)
            views.append(FrameView(meta, pose, t_s, renderer.render(pose, small, t_s).ids))
        views_by_wall[wall_id] = views
    coverage, coverage_times = measure_coverage(world, robot, scene, views_by_wall, small)
    walls = []
    for wall in scene.walls.walls:
        # The mosaic is scored with the frames of its pass (the newest), coverage with every
        # stored frame: a mission cut short has frames stored in passes never completed.
        in_pass = set()
        if wall.id in passes:
            doc = json.loads((passes[wall.id] / "frames" / "frames.json").read_text())
            in_pass = {int(entry["capture"]["seq"]) for entry in doc["frames"]}
        views = [v for v in views_by_wall.get(wall.id, []) if v.meta.seq in in_pass]
        ws = WallScore(wall.id, len(views), None, coverage["walls"].get(wall.id))
        if wall.id in passes and (passes[wall.id] / "mosaic" / "mosaic.png").is_file():
            score_mosaic(ws, scene, wall, passes[wall.id], truth, k, views, small)
        walls.append(ws)
    report = _report(run, robot, world, truth, coverage, walls, walls_status)
    (out / "mission.json").write_text(json.dumps(report, indent=1) + "\n")
    write_track(truth, out / "track.csv")
    from .report_html import write_html

    write_html(out / "report.html", report, run, world, truth, walls, coverage_times)
    return report


def stored_metas(store: Path, robot_id: str) -> dict[int, list[CaptureMeta]]:
    """Every frame the worker's store holds for the robot, by wall in sequence order (its
    index, read-only: the worker may still have it open)."""
    index = store / "index.sqlite3"
    if not index.is_file():
        return {}
    found: dict[int, list[CaptureMeta]] = {}
    with contextlib.closing(sqlite3.connect(f"{index.as_uri()}?mode=ro", uri=True)) as db:
        rows = db.execute(
            "SELECT wall, meta FROM frames WHERE robot = ? ORDER BY seq", (robot_id,)
        ).fetchall()
    for wall, meta in rows:
        found.setdefault(int(wall), []).append(CaptureMeta.from_json(meta))
    return found


def store_passes(store: Path, robot_id: str) -> dict[int, Path]:
    """Each wall's newest pass in the worker's store with its ``frames.json`` — written when
    the pass is complete, whether or not its mosaic is built yet: coverage is what was
    captured and stored, not what was mosaicked."""
    walls = store / "robots" / robot_id / "walls"
    found: dict[int, Path] = {}
    for frames_json in sorted(walls.glob("*/passes/*/frames/frames.json")):
        wall = frames_json.parents[3].name
        if wall.isdigit():
            found[int(wall)] = frames_json.parents[1]  # sorted: the newest pass wins
    return found


def measure_coverage(
    world: World,
    robot: RobotConfig,
    scene: Scene,
    views_by_wall: dict[int, list[FrameView]],
    k: Intrinsics,
) -> tuple[dict[str, Any], list[tuple[float, float]]]:
    """Per-wall and overall share of the coverable facade captured (module docstring), and
    the overall share over time [(t_s, fraction)]."""
    plan_scene = planning_scene(
        world,
        d_max_m=robot.planning.d_max_m,
        clearance_m=robot.planning.clearance_m,
        bucket_width_m=robot.planning.bucket_width_m,
    )
    params = goodness_params(robot.planning, robot.camera)
    coverable = candidates(plan_scene, params, robot.planning).coverage.coverable
    b = plan_scene.buckets
    walls = {w.id: w for w in scene.walls.walls}
    seen = np.zeros(len(b), dtype=bool)
    first_seen = np.full(len(b), math.inf)
    for wall_id, views in views_by_wall.items():
        wall = walls[wall_id]
        mask = b.wall == wall_id
        idx = np.nonzero(mask)[0]
        if not len(idx):
            continue
        s = (b.s0_m[idx] + b.s1_m[idx]) / 2.0
        heights = np.array([0.25, 0.5, 0.75]) * wall.height_m
        pts = np.concatenate([wall_points(wall, s, np.full(len(s), h)) for h in heights])
        wall_surface = scene.truth[wall_id].surface
        for view in views:
            ids = project_ids(view, k, pts).reshape(3, len(idx))
            labels = np.vectorize(lambda i: scene.labels.get(int(i), ""))(ids)
            hit = (ids == wall_surface) | np.isin(labels, list(OCCLUDERS))
            ok = hit.sum(axis=0) >= 2
            newly = idx[ok & ~seen[idx]]
            first_seen[newly] = np.minimum(first_seen[newly], view.t_s)
            seen[idx[ok]] = True
    width = b.width_m
    per_wall = {}
    for wall_id in walls:
        m = (b.wall == wall_id) & coverable
        if m.any():
            per_wall[wall_id] = float(width[m & seen].sum() / width[m].sum())
    total = float(width[coverable].sum())
    overall = float(width[coverable & seen].sum() / total) if total else 1.0
    over_time, acc = [], 0.0
    order = np.argsort(first_seen)
    for i in order:
        if not (coverable[i] and seen[i]):
            continue
        acc += float(width[i])
        over_time.append((float(first_seen[i]), acc / total if total else 1.0))
    return {
        "overall": round(overall, 4),
        "walls": {int(k2): round(v, 4) for k2, v in per_wall.items()},
        "coverable_length_m": round(total, 2),
    }, over_time


def texture_to_canvas(
    wall: FacadeWall, m_per_px: float, k: Intrinsics, pose: CameraPose, to_canvas: FloatArray
) -> FloatArray:
    """H: truth-texture pixel → mosaic canvas pixel, through the reference frame's true camera."""
    # texture pixel (u, v) → wall (s, z): s = (u + ½)·m, z = H − (v + ½)·m
    t = np.array(
        [
            [m_per_px, 0.0, 0.5 * m_per_px],
            [0.0, -m_per_px, wall.height_m - 0.5 * m_per_px],
            [0, 0, 1],
        ]
    )
    h = to_canvas @ wall_to_image(k, pose, wall.start, wall.end) @ t
    return np.asarray(h / h[2, 2], dtype=float)


def score_mosaic(
    ws: WallScore,
    scene: Scene,
    wall: FacadeWall,
    folder: Path,
    truth: Truth,
    k: Intrinsics,
    views: Sequence[FrameView],
    small: Intrinsics,
) -> None:
    mosaic_dir = folder / "mosaic"
    ws.mosaic = str(mosaic_dir / "mosaic.png")
    summary = json.loads((mosaic_dir / "mosaic.json").read_text())
    frames_doc = json.loads((folder / "frames" / "frames.json").read_text())
    by_file = {
        e["file"]: CaptureMeta.from_json(json.dumps(e["capture"])) for e in frames_doc["frames"]
    }
    ref = summary["reference"]
    ref_meta = by_file[ref["file"]]
    ref_pose, _t = true_camera(truth, ref_meta)
    to_canvas = np.array(summary["frames"][ref["index"]]["to_canvas"], dtype=float)
    tex = scene.truth[wall.id]
    h = texture_to_canvas(wall, tex.m_per_px, k, ref_pose, to_canvas)
    size = (tex.image.shape[1], tex.image.shape[0])
    flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    mosaic = cv2.imread(str(mosaic_dir / "mosaic.png"), cv2.IMREAD_COLOR)
    median = cv2.imread(str(mosaic_dir / "median.png"), cv2.IMREAD_COLOR)
    if mosaic is None or median is None:
        return
    seen = (median.max(axis=2) > 0).astype(np.uint8) * 255
    rect_mosaic = cv2.warpPerspective(mosaic, h, size, flags=flags)
    rect_median = cv2.warpPerspective(median, h, size, flags=flags)
    region = cv2.warpPerspective(seen, h, size, flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP) > 0
    region = cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    if region.sum() < 100:
        return
    ws.registration_px = registration_errors(summary, by_file, truth, wall)
    ws.psnr_db = psnr(rect_mosaic, tex.image, region)
    ws.ssim = ssim(rect_mosaic, tex.image, region)
    ws.median_psnr_db = psnr(rect_median, tex.image, region)
    ws.median_ssim = ssim(rect_median, tex.image, region)
    # The majority is counted over the frames the mosaic kept — those its median is of: a
    # frame it dropped (too coarse a view, unregistrable) hides nothing from either.
    dropped = {d["file"] for d in summary["dropped_frames"]}
    kept = {int(e["capture"]["seq"]) for e in frames_doc["frames"] if e["file"] not in dropped}
    kept_views = [v for v in views if v.meta.seq in kept]
    majority = majority_occluded(scene, wall, kept_views, small, tex.image.shape[:2], tex.m_per_px)
    majority &= region
    ws.majority_occluded_m2 = float(majority.sum()) * tex.m_per_px**2
    if majority.sum() >= 100:
        ws.psnr_majority_db = psnr(rect_mosaic, tex.image, majority)
        ws.median_psnr_majority_db = psnr(rect_median, tex.image, majority)
    matched_mosaic, mosaic_gain = exposure_matched(rect_mosaic, tex.image, region)
    matched_median, median_gain = exposure_matched(rect_median, tex.image, region)
    ws.exposure_matched = {
        "mosaic_gain": [round(g, 4) for g in mosaic_gain],
        "median_gain": [round(g, 4) for g in median_gain],
        "psnr_db": psnr(matched_mosaic, tex.image, region),
        "median_psnr_db": psnr(matched_median, tex.image, region),
    }
    if majority.sum() >= 100:
        ws.exposure_matched["psnr_majority_occluded_db"] = psnr(matched_mosaic, tex.image, majority)
        ws.exposure_matched["median_psnr_majority_occluded_db"] = psnr(
            matched_median, tex.image, majority
        )
    ws.images = {
        "mosaic": rect_mosaic,
        "median": rect_median,
        "truth": tex.image,
        "region": region,
        "majority": majority,
    }


def exposure_matched(
    image: npt.NDArray[np.uint8], truth: npt.NDArray[np.uint8], mask: npt.NDArray[np.bool_]
) -> tuple[npt.NDArray[np.uint8], list[float]]:
    """``image`` times one least-squares gain per channel against ``truth`` over ``mask``, and
    the gains: the camera's auto-exposure, not the mosaic, sets how bright the wall comes out
    (the demo's walls come out between 16 % brighter and 30 % darker than the truth texture)."""
    x = image.astype(np.float64)
    t = truth.astype(np.float64)
    gains = []
    for c in range(x.shape[2]):
        xc, tc = x[..., c][mask], t[..., c][mask]
        denom = float((xc * xc).sum())
        gains.append(float((xc * tc).sum()) / denom if denom > 0 else 1.0)
    out = np.clip(x * np.array(gains) + 0.5, 0, 255).astype(np.uint8)
    return out, gains


def registration_errors(
    summary: dict[str, Any], by_file: dict[str, CaptureMeta], truth: Truth, wall: FacadeWall
) -> list[float]:
    """Each kept frame's placement error against the truth, in the frame's own pixels (as
    bench/mosaic.py measures registration): the largest, over a 9 × 9 grid of the frame's
    pixels that see the wall itself (within its length and height: a pixel on the ground or
    the sky constrains no registration), of the distance between the pixel and where the
    mosaic's H puts the canvas point the true cameras map it to (through the wall's plane
    into the reference frame, then the reference's own ``to_canvas``) — in mosaic pixels
    the same error is larger where the frame sees the wall obliquely. The reference's own is
    0 by construction: every other frame is measured relative to it."""

    def wall_to_pixels(meta: CaptureMeta) -> FloatArray:
        pose, _t = true_camera(truth, meta)
        return wall_to_image(meta.camera.intrinsics(), pose, wall.start, wall.end)

    ref = summary["reference"]
    to_canvas = np.array(summary["frames"][ref["index"]]["to_canvas"], dtype=float)
    wall_to_canvas = to_canvas @ wall_to_pixels(by_file[ref["file"]])
    errors = []
    for frame in summary["frames"]:
        meta = by_file[frame["file"]]
        u, v = np.meshgrid(
            np.linspace(0, meta.camera.width - 1, 9), np.linspace(0, meta.camera.height - 1, 9)
        )
        pixels = np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
        on_wall = np.linalg.inv(wall_to_pixels(meta)) @ pixels  # (s, z, 1) up to scale
        w = on_wall[2]
        ahead = w > 1e-12  # behind the camera's horizon of the wall's plane otherwise
        sz = on_wall[:2] / np.where(ahead, w, 1.0)
        seen = (
            ahead
            & (sz[0] >= 0)
            & (sz[0] <= wall.length_m)
            & (sz[1] >= 0)
            & (sz[1] <= wall.height_m)
        )
        if not seen.any():
            continue
        # where the truth puts each point on the canvas, taken back into the frame through the
        # mosaic's own H: how far from its pixel the mosaic placed it, in the frame's pixels
        on_canvas = wall_to_canvas @ np.vstack([sz[:, seen], np.ones(int(seen.sum()))])
        back = np.linalg.inv(np.array(frame["to_canvas"], dtype=float)) @ on_canvas
        moved = back[:2] / back[2] - pixels[:2, seen]
        errors.append(float(np.linalg.norm(moved, axis=0).max()))
    return errors


def majority_occluded(
    scene: Scene,
    wall: FacadeWall,
    views: Sequence[FrameView],
    k: Intrinsics,
    shape: tuple[int, ...],
    m_per_px: float,
) -> npt.NDArray[np.bool_]:
    """Texels an occluder hid in more of the frames that saw the place than not."""
    ns = max(1, round(wall.length_m / OCCLUSION_GRID_M))
    nz = max(1, round(wall.height_m / OCCLUSION_GRID_M))
    s = (np.arange(ns) + 0.5) * wall.length_m / ns
    z = wall.height_m - (np.arange(nz) + 0.5) * wall.height_m / nz
    ss, zz = np.meshgrid(s, z)
    pts = wall_points(wall, ss.ravel(), zz.ravel())
    clear = np.zeros(len(pts), dtype=np.int32)
    hidden = np.zeros(len(pts), dtype=np.int32)
    surface = scene.truth[wall.id].surface
    occluder_ids = [i for i, label in scene.labels.items() if label in OCCLUDERS]
    for view in views:
        ids = project_ids(view, k, pts)
        clear += ids == surface
        hidden += np.isin(ids, occluder_ids)
    grid = (hidden > clear).reshape(nz, ns).astype(np.uint8)
    full = cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
    return np.asarray(full > 0)


def write_track(truth: Truth, path: Path) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["t_s", "x_m", "y_m", "lat", "lon"])
        for row in zip(truth.t_s, truth.x_m, truth.y_m, truth.lat, truth.lon, strict=True):
            t, x, y, lat, lon = row
            writer.writerow([f"{t:.2f}", f"{x:.3f}", f"{y:.3f}", f"{lat:.9f}", f"{lon:.9f}"])


def daemon_log(run: MissionRun) -> list[dict[str, Any]]:
    path = run.options.out / "logs" / "onboard.log"
    records = []
    for line in path.read_text(errors="replace").splitlines() if path.exists() else []:
        try:
            records.append(json.loads(line))
        except ValueError:
            continue
    return records


def _report(
    run: MissionRun,
    robot: RobotConfig,
    world: World,
    truth: Truth,
    coverage: dict[str, Any],
    walls: list[WallScore],
    walls_status: list[dict[str, Any]],
) -> dict[str, Any]:
    records = daemon_log(run)
    transitions = [r for r in records if "mission_to" in r]
    failsafes = [
        {"ts": r["ts"], "condition": r["failsafe"], "msg": r["msg"]}
        for r in records
        if "failsafe" in r
    ]
    planned = 0.0
    guards = 0
    reached = 0
    for r in transitions:
        if r.get("event") == "guard":
            guards += 1
            tail = r["msg"].rsplit("path ", 1)
            if len(tail) == 2:
                planned += float(tail[1].split(" ")[0])
        if r.get("event") == "arrived" and r.get("mission_to") == "capturing":
            reached += 1
    state: dict[str, Any] = {}
    if run.state_file is not None and run.state_file.exists():
        state = json.loads(run.state_file.read_text()).get("state", {})
    taken = int(state.get("captures_total", 0))
    stored = sum(int(w["frames"]) for w in walls_status)
    spool = Path(robot.spool.dir) / "frames"
    in_spool = len(list(spool.glob("*.cap"))) if spool.is_dir() else 0
    return {
        "outcome": run.outcome,
        "target": world.target.label,
        "scenario": run.devices.get("scenario"),
        "seed": run.devices.get("seed"),
        "captures": {
            "taken": taken,
            "stored": stored,
            "in_spool": in_spool,
            "lost": max(0, taken - stored - in_spool),
        },
        "coverage": coverage,
        "walls": [w.to_dict() for w in walls],
        "path": {"planned_m": round(planned, 1), "driven_m": round(float(truth.driven_m[-1]), 1)},
        "guards": {
            "chosen": guards,
            "reached": reached,
            "skipped": len(state.get("skipped_guards", [])),
        },
        "failsafe_events": failsafes,
        "harness_events": run.harness_events,
        "transitions": [
            {"ts": r["ts"], "from": r["mission_from"], "to": r["mission_to"], "msg": r["msg"]}
            for r in transitions
        ],
        "timings_s": {
            "mission": None if run.t_complete_s is None else round(run.t_complete_s, 1),
            "mission_wall": _rounded(complete_wall_s(run)),
            "mosaics_done": None if run.t_mosaics_s is None else round(run.t_mosaics_s, 1),
            "simulated": round(float(truth.t_s[-1]), 1),
        },
        "clock": clock_report(run),
        "exit_codes": run.exit_codes,
        "restarts": run.restarts,
        "simulator": run.devices.get("summary", {}),
    }


def _rounded(value: float | None) -> float | None:
    return None if value is None else round(value, 1)


def complete_wall_s(run: MissionRun) -> float | None:
    """Real seconds from the start to the scan's completion (None: it did not complete)."""
    return run.t_scan_end_wall_s if run.t_complete_s is not None else None


def clock_report(run: MissionRun) -> dict[str, Any]:
    """The time the mission ran on: the factor asked (simulated seconds per real second), the
    factor the simulator achieved (the seconds its physics stepped per real second, over its
    whole run), what it dropped, and each process's share of one core during the scan."""
    summary = run.devices.get("summary", {})
    wall = complete_wall_s(run)
    scan_wall = run.t_scan_end_wall_s  # complete, timed out or failed
    return {
        "realtime_factor": run.clock.scale,
        "realtime_factor_achieved": summary.get("realtime_factor_achieved"),
        "scan_simulated_s": None if run.t_complete_s is None else round(run.t_complete_s, 1),
        "scan_wall_s": None if wall is None else round(wall, 1),
        "steps_dropped": summary.get("steps_dropped"),
        "frames_rendered": summary.get("frames"),
        "frames_skipped": summary.get("frames_skipped"),
        "render_ms": summary.get("render_ms"),
        "cpu_share_during_scan": {
            name: round(cpu / scan_wall, 3) for name, cpu in run.cpu_s.items()
        }
        if scan_wall
        else {},
    }


def figure_png(fig: Any) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return base64.b64encode(buf.getvalue()).decode()
