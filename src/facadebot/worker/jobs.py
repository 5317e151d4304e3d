"""A wall's mosaic job, run in a pool process so the worker's subscriber keeps up.

:func:`build_pass_mosaic` takes a picklable :class:`MosaicJob` (the pass's stored frames,
their metadata, its folder, the ``[mosaic]`` section), lays out the pass folder — hard links
to the stored frames and a ``frames.json`` with each frame's predicted ``to_reference``
(:mod:`.prediction`) — and runs :func:`facadebot.mosaic.pipeline.build_mosaic` and
:func:`facadebot.mosaic.outputs.write_outputs` on it. The outputs are written into
``mosaic.partial/`` and renamed to ``mosaic/``, so a folder named ``mosaic`` is always
complete; a job killed half-way is simply run again (the worker resumes it after a restart).
Anyone can rerun one by hand: ``facadebot mosaic PASS/frames -o out``.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from facadebot.capture.message import CaptureMeta
from facadebot.capture.spool import write_atomic
from facadebot.config.schema import MosaicSection
from facadebot.errors import InputError
from facadebot.mosaic.frames import read_frames
from facadebot.mosaic.outputs import write_outputs
from facadebot.mosaic.pipeline import build_mosaic

from .prediction import frames_json


@dataclass(frozen=True)
class MosaicJob:
    robot: str
    wall: int
    pass_seq: int
    frames: list[tuple[str, str]]
    """(stored image file, its CaptureMeta JSON), in seq order."""
    folder: str
    """The pass's folder: frames/ and mosaic/ go inside."""
    mosaic: dict[str, Any]
    """``[mosaic]`` as a dict (MosaicSection.model_dump)."""


def prepare_pass_folder(job: MosaicJob) -> Path:
    """The pass's ``frames/`` folder: a hard link (or copy) of each frame, and frames.json."""
    frames_dir = Path(job.folder) / "frames"
    frames_dir.mkdir(parents=True, exist_ok=True)
    names, metas = [], []
    for source, meta_json in job.frames:
        name = Path(source).name
        target = frames_dir / name
        if not target.exists():
            try:
                os.link(source, target)
            except OSError:  # another filesystem, or no hard links there
                shutil.copyfile(source, target)
        names.append(name)
        metas.append(CaptureMeta.from_json(meta_json))
    doc = frames_json(metas, names, robot=job.robot, wall=job.wall, pass_seq=job.pass_seq)
    write_atomic(frames_dir / "frames.json", (json.dumps(doc, indent=1) + "\n").encode())
    return frames_dir


def peak_rss_mb() -> float:
    """This process's peak resident memory so far, MiB (Linux reports KiB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / (1024 * 1024) if sys.platform == "darwin" else peak / 1024


def build_pass_mosaic(job: MosaicJob) -> dict[str, Any]:
    """Build the pass's mosaic into ``FOLDER/mosaic``; returns what the report needs.
    Raises InputError when the frames cannot make a mosaic (fewer than 2 readable, …)."""
    t0 = time.perf_counter()
    if len(job.frames) < 2:
        raise InputError(f"pass {job.pass_seq}: {len(job.frames)} frame(s); a mosaic needs 2")
    frames_dir = prepare_pass_folder(job)
    cfg = MosaicSection.model_validate(job.mosaic)
    frame_set = read_frames(frames_dir)
    result = build_mosaic(
        frame_set.frames,
        cfg,
        reference=frame_set.reference,
        priors=frame_set.priors(),
        prior_covariances=frame_set.prior_covariances(),
        rectification=frame_set.rectification,
        viewpoints=frame_set.viewpoints(),
        geometry=frame_set.wall_geometry(),
        cameras=frame_set.cameras(),
    )
    folder = Path(job.folder)
    partial, final = folder / "mosaic.partial", folder / "mosaic"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    summary = write_outputs(result, frame_set, cfg, partial)
    shutil.rmtree(final, ignore_errors=True)
    os.replace(partial, final)
    errors = [
        f["metadata_error_px"] for f in summary["frames"] if f["metadata_error_px"] is not None
    ]
    return {
        "dir": str(final),
        "frames_used": len(summary["frames"]),
        "frames_dropped": len(summary["dropped_frames"]),
        "canvas_px": (summary["canvas"]["width"], summary["canvas"]["height"]),
        "metadata_error_px": float(statistics.median(errors)) if errors else None,
        "warnings": tuple(summary["warnings"]),
        "build_s": time.perf_counter() - t0,
        "peak_rss_mb": peak_rss_mb(),
    }
