"""``report.html`` of a simulated mission: one self-contained page (figures inlined as PNG), to
open offline in any browser.

Figures: the map (buildings, the target, the guards the daemon chose, the true driven track
coloured by time), coverage of the facade over time, each wall's mosaic beside its truth
texture and its plain median (all rectified onto the wall; the majority-occluded region
outlined), and the timeline of the mission's states, failsafes and faults. The palette is
the planning figures' (:mod:`facadebot.planning.figures`).
"""

from __future__ import annotations

import base64
import html
import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from facadebot.planning.figures import NEIGHBOUR, OTHER, PATH, TARGET, TARGET_EDGE
from facadebot.world import World

from .mission import MissionRun

STATE_ROWS = [
    "idle",
    "armed",
    "planning",
    "driving",
    "capturing",
    "hold",
    "failsafe",
    "returning",
    "manual",
    "complete",
]
GUARD = re.compile(r"guard: \((-?[\d.]+), (-?[\d.]+)\) m")


def _png(fig: Any) -> str:
    from .report import figure_png

    return figure_png(fig)


def map_figure(world: World, truth: Any, report: dict[str, Any]) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    target = world.target
    near = {b.index for b in world.neighbours(target, 60.0)}
    for b in world.buildings:
        colour = TARGET if b.index == target.index else NEIGHBOUR if b.index in near else OTHER
        for poly in getattr(b.footprint, "geoms", [b.footprint]):
            x, y = poly.exterior.xy
            ax.fill(x, y, color=colour, alpha=0.55, lw=0)
            ax.plot(x, y, color=TARGET_EDGE if b.index == target.index else "#555555", lw=0.7)
    guards = []
    for t in report["transitions"]:
        m = GUARD.search(t["msg"])
        if m and t["to"] == "driving":
            guards.append((float(m.group(1)), float(m.group(2))))
    sc = ax.scatter(truth.x_m, truth.y_m, c=truth.t_s, s=2, cmap="viridis", label="driven (truth)")
    if guards:
        g = np.array(guards)
        ax.plot(g[:, 0], g[:, 1], ls=":", color=PATH, lw=0.8, label="guards in visiting order")
        ax.scatter(
            g[:, 0],
            g[:, 1],
            marker="^",
            s=45,
            color=PATH,
            edgecolor="white",
            zorder=5,
            label="guards",
        )
        for k, (x, y) in enumerate(guards):
            ax.annotate(str(k + 1), (x, y), textcoords="offset points", xytext=(4, 4), fontsize=7)
    ax.scatter(
        [truth.x_m[0]], [truth.y_m[0]], marker="o", s=60, color="black", label="start", zorder=6
    )
    fig.colorbar(sc, ax=ax, label="time (s)", shrink=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(f"{target.label}: guards and the driven track")
    ax.legend(loc="upper left", bbox_to_anchor=(1.25, 1.0), fontsize=7)
    out = _png(fig)
    plt.close(fig)
    return out


def coverage_figure(coverage_times: list[tuple[float, float]]) -> str:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 2.6))
    if coverage_times:
        t, f = zip(*coverage_times, strict=True)
        ax.step([0.0, *t], [0.0, *(100 * np.array(f))], where="post", color=PATH)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("facade captured (%)")
    ax.set_ylim(0, 102)
    ax.set_title("coverable facade captured, measured against the truth")
    ax.grid(alpha=0.3)
    out = _png(fig)
    plt.close(fig)
    return out


def timeline_figure(report: dict[str, Any], truth: Any) -> str:
    import datetime as dt

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 2.8))
    rows = report["transitions"]
    if rows:
        t0 = dt.datetime.fromisoformat(rows[0]["ts"].replace("Z", "+00:00"))
        ts = [
            (dt.datetime.fromisoformat(r["ts"].replace("Z", "+00:00")) - t0).total_seconds()
            for r in rows
        ]
        ys = [STATE_ROWS.index(r["to"]) if r["to"] in STATE_ROWS else -1 for r in rows]
        ax.step(ts, ys, where="post", color=PATH, lw=1.2)
        for f in report["failsafe_events"]:
            t = (dt.datetime.fromisoformat(f["ts"].replace("Z", "+00:00")) - t0).total_seconds()
            ax.axvline(t, color="#c03030", alpha=0.5, lw=0.8)
    for ev in truth.events:
        if ev.get("event") in ("fault", "harness") or "fault" in str(ev.get("event")):
            ax.axvline(ev.get("t_s", 0.0), color="#e0a020", ls="--", lw=0.8)
    ax.set_yticks(range(len(STATE_ROWS)), STATE_ROWS, fontsize=7)
    ax.set_xlabel("time since the first transition (s)")
    ax.set_title("mission states (red: a failsafe tripped; dashed: a fault injected)")
    ax.grid(alpha=0.3)
    out = _png(fig)
    plt.close(fig)
    return out


def wall_figure(wall: Any) -> str | None:
    images = wall.images
    if not images:
        return None
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3.4))
    outline = images["majority"].astype(np.uint8)
    contours, _ = cv2.findContours(outline, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    for ax, key, title in zip(
        axes,
        ("mosaic", "truth", "median"),
        (
            f"mosaic: {wall.psnr_db:.1f} dB" if wall.psnr_db is not None else "mosaic",
            "truth texture",
            f"plain median: {wall.median_psnr_db:.1f} dB"
            if wall.median_psnr_db is not None
            else "median",
        ),
        strict=True,
    ):
        img = images[key].copy()
        if key != "truth":
            img[~images["region"]] = (img[~images["region"]] * 0.3).astype(np.uint8)
        cv2.drawContours(img, contours, -1, (0, 0, 255), 3)
        ax.imshow(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"wall {wall.id} (red outline: majority-occluded; dimmed: not seen)", fontsize=10)
    out = _png(fig)
    plt.close(fig)
    return out


def write_html(
    path: Path,
    report: dict[str, Any],
    run: MissionRun,
    world: World,
    truth: Any,
    walls: list[Any],
    coverage_times: list[tuple[float, float]],
) -> None:
    e = html.escape
    cap = report["captures"]
    cov = report["coverage"]
    rows = "".join(
        f"<tr><td>{w['id']}</td><td>{w['frames']}</td><td>{_pct(w['coverage'])}</td>"
        f"<td>{_db(w['psnr_db'])}</td><td>{_db(w['median_psnr_db'])}</td>"
        f"<td>{_db(w['psnr_majority_occluded_db'])}</td><td>{_db(w['median_psnr_majority_occluded_db'])}</td>"
        f"<td>{w['majority_occluded_m2']:.1f}</td></tr>"
        for w in report["walls"]
    )
    # The figures are also written as PNG files beside the page (map.png, wall_N.png), for a
    # README or a report of one's own.
    wall_pngs = {w.id: png for w in walls if (png := wall_figure(w)) is not None}
    map_png = map_figure(world, truth, report)
    (path.parent / "map.png").write_bytes(base64.b64decode(map_png))
    for wall_id, png in wall_pngs.items():
        (path.parent / f"wall_{wall_id}.png").write_bytes(base64.b64decode(png))
    wall_imgs = "".join(
        f'<img alt="wall {wall_id}" src="data:image/png;base64,{png}">'
        for wall_id, png in wall_pngs.items()
    )
    events = "".join(
        f"<tr><td>{e(t['ts'][11:23])}</td><td>{e(t['from'])} → {e(t['to'])}</td><td>{e(t['msg'])}</td></tr>"
        for t in report["transitions"]
    )
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>facadebot simulated mission: {e(report["target"])}</title>
<style>body{{font-family:sans-serif;max-width:1150px;margin:1em auto;color:#222}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #ccc;padding:2px 6px;text-align:right}}
th{{background:#eee}}img{{max-width:100%;display:block;margin:0.6em 0}}
.events td{{text-align:left}}</style></head><body>
<h1>Simulated mission: {e(report["target"])}</h1>
<p>Scenario <b>{e(str(report["scenario"]))}</b> (seed {report["seed"]}), outcome <b>{e(report["outcome"])}</b>.
Mission {_s(report["timings_s"]["mission"])}, every mosaic done at {_s(report["timings_s"]["mosaics_done"])}.
Path planned {report["path"]["planned_m"]:.0f} m, driven {report["path"]["driven_m"]:.0f} m;
{report["guards"]["chosen"]} guards chosen, {report["guards"]["reached"]} reached.</p>
<p>Captures: {cap["taken"]} taken, {cap["stored"]} stored by the worker, {cap["in_spool"]} still in the spool,
<b>{cap["lost"]} lost</b>. Coverage of the coverable facade, measured against the truth:
<b>{_pct(cov["overall"])}</b> of {cov["coverable_length_m"]:.0f} m.</p>
<img alt="map" src="data:image/png;base64,{map_png}">
<img alt="coverage over time" src="data:image/png;base64,{coverage_figure(coverage_times)}">
<h2>Walls</h2>
<table><tr><th>wall</th><th>frames</th><th>coverage</th><th>mosaic PSNR</th><th>median PSNR</th>
<th>mosaic PSNR, majority-occluded</th><th>median PSNR, majority-occluded</th><th>majority-occluded m²</th></tr>{rows}</table>
{wall_imgs}
<h2>Timeline</h2>
<img alt="timeline" src="data:image/png;base64,{timeline_figure(report, truth)}">
<table class="events"><tr><th>time (UTC)</th><th>state</th><th>why</th></tr>{events}</table>
<p>Logs of every process: <code>{e(str(run.options.out / "logs"))}</code>; the numbers: <code>mission.json</code>.</p>
</body></html>
"""
    path.write_text(page)


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f} %"


def _db(v: float | None) -> str:
    return "—" if v is None else f"{v:.1f} dB"


def _s(v: float | None) -> str:
    return "—" if v is None else f"{v:.0f} s"
