"""Figures of the building world (matplotlib, drawn off-screen to PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .world import Building, World, polygon_walls


def draw_world(
    world: World, out: str | Path, *, d_max_m: float = 50.0, title: str | None = None
) -> Path:
    """Draw footprints, blocks, the target with outward normals, its neighbours and the d_max band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    out = Path(out)
    fig, ax = plt.subplots(figsize=(9, 9), dpi=120)
    has_target = world.target_index is not None
    near = {b.index for b in world.neighbours(world.target, d_max_m)} if has_target else set()

    def patch(geom: Any, **kw: Any) -> None:
        for poly in getattr(geom, "geoms", [geom]):
            verts: list[Any] = []
            codes: list[Any] = []
            for ring in (poly.exterior, *poly.interiors):
                xy = np.asarray(ring.coords)
                verts.extend(xy)
                codes.extend(
                    [MplPath.MOVETO] + [MplPath.LINETO] * (len(xy) - 2) + [MplPath.CLOSEPOLY]
                )
            ax.add_patch(PathPatch(MplPath(np.asarray(verts), codes), **kw))

    if has_target:
        band = world.target.footprint.buffer(d_max_m)
        patch(
            band,
            facecolor="#dbe9f6",
            edgecolor="#4a7fb0",
            linestyle="--",
            linewidth=1.0,
            label=f"within d_max = {d_max_m:g} m",
        )
    for b in world.buildings:
        if b.index == world.target_index:
            continue
        color = "#f0a050" if b.index in near else "#b8b8b8"
        patch(b.footprint, facecolor=color, edgecolor="#555555", linewidth=0.6)
    if has_target:
        target = world.target
        patch(target.footprint, facecolor="#d64541", edgecolor="#7a1512", linewidth=1.0)
        facade = world.target_facade()
        mid = (facade.start + facade.end) / 2.0
        arrow = min(6.0, max(2.0, target.perimeter_m / 80.0))
        ax.quiver(
            mid[:, 0],
            mid[:, 1],
            facade.normal[:, 0],
            facade.normal[:, 1],
            color="#7a1512",
            angles="xy",
            scale_units="xy",
            scale=1.0 / arrow,
            width=0.002,
            headwidth=4,
        )
        shared = polygon_walls(target.footprint).length_m.sum() - facade.length_m.sum()
        _label(
            ax, target, f"{target.name or target.ident}\n(target, {target.height_m:g} m)", bold=True
        )
        if shared > 0.05:
            ax.plot(
                [], [], color="#7a1512", label=f"outward normals ({shared:.1f} m of wall shared)"
            )
    members_per_block = np.bincount(world.block_of, minlength=len(world.blocks))
    for k, block in enumerate(world.blocks):
        if members_per_block[k] > 1:
            patch(block, facecolor="none", edgecolor="#222222", linewidth=1.6)
    for b in world.buildings:
        if b.index != world.target_index and (b.index in near or not has_target):
            _label(ax, b, f"{b.name or b.ident}\n{b.height_m:g} m")

    # Legend proxies, then a view around what matters.
    ax.fill([], [], color="#d64541", label="target")
    ax.fill([], [], color="#f0a050", label="neighbours within d_max")
    ax.fill([], [], color="#b8b8b8", label="other buildings")
    ax.plot([], [], color="#222222", linewidth=1.6, label="merged block (touching footprints)")
    focus = world.target.footprint.buffer(d_max_m * 1.15) if has_target else None
    bounds = focus.bounds if focus is not None else _all_bounds(world)
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    lat0, lon0 = world.frame.origin_lat_deg, world.frame.origin_lon_deg
    ax.set_title(
        title
        or f"{world.source.name}: {len(world.buildings)} buildings, "
        f"{len(world.blocks)} blocks\norigin {lat0:.6f}°, {lon0:.6f}°",
        fontsize=10,
    )
    ax.legend(loc="upper right", fontsize=7, framealpha=0.9)
    _scale_bar(ax, bounds)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def _label(ax: Any, b: Building, text: str, bold: bool = False) -> None:
    p = b.footprint.representative_point()
    ax.annotate(
        text,
        (p.x, p.y),
        ha="center",
        va="center",
        fontsize=7 if not bold else 8,
        fontweight="bold" if bold else "normal",
        color="#111111",
    )


def _all_bounds(world: World) -> tuple[float, float, float, float]:
    xs = np.array([b.footprint.bounds for b in world.buildings])
    pad = 10.0
    return (
        float(xs[:, 0].min() - pad),
        float(xs[:, 1].min() - pad),
        float(xs[:, 2].max() + pad),
        float(xs[:, 3].max() + pad),
    )


def _scale_bar(ax: Any, bounds: tuple[float, float, float, float]) -> None:
    span = bounds[2] - bounds[0]
    length = float(10 ** np.floor(np.log10(span / 4)))
    if span / length > 8:
        length *= 2
    x0 = bounds[0] + 0.05 * span
    y0 = bounds[1] + 0.05 * (bounds[3] - bounds[1])
    ax.plot([x0, x0 + length], [y0, y0], color="black", linewidth=3)
    ax.annotate(
        f"{length:g} m",
        (x0 + length / 2, y0),
        textcoords="offset points",
        xytext=(0, 5),
        ha="center",
        fontsize=8,
    )
