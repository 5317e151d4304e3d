"""Figures of the building world and of a plan (matplotlib, drawn off-screen to PNG).

One palette for every figure (and the GeoJSON styles of the exports): the same thing has the
same colour in ``world.png``, ``plan.png`` and the goodness maps. The target is purple —
never a colour of the coverage scale (red empty → green full) the buckets are drawn in."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from facadebot.errors import InputError
from facadebot.world.buildings import Building, World, polygon_walls

TARGET = "#7b5ea7"
TARGET_EDGE = "#3f2a66"
NEIGHBOUR = "#f0a050"
OTHER = "#b8b8b8"
BLOCK_EDGE = "#222222"
BAND_FILL, BAND_EDGE = "#dbe9f6", "#4a7fb0"
PATH = "#1f5fbf"
UNCOVERABLE = (0.5, 0.5, 0.5, 1.0)
LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "fontsize": 7, "framealpha": 0.9}
"""Legends go beside the map, where they hide no building or label."""


def coverage_rgba(fraction: float) -> tuple[float, float, float, float]:
    """A bucket's colour: red (empty) → yellow → green (full)."""
    f = min(max(fraction, 0.0), 1.0)
    return (min(1.0, 2 * (1 - f)), min(1.0, 2 * f), 0.2, 1.0)


def draw_world(
    world: World, out: str | Path, *, d_max_m: float = 50.0, title: str | None = None
) -> Path:
    """Draw footprints, blocks, the target with outward normals, its neighbours and the d_max band."""
    plt = _pyplot()
    out = Path(out)
    fig, ax = plt.subplots(figsize=(11, 9), dpi=120)
    has_target = world.target_index is not None
    near = {b.index for b in world.neighbours(world.target, d_max_m)} if has_target else set()
    if has_target:
        add_polygon(
            ax,
            world.target.footprint.buffer(d_max_m),
            facecolor=BAND_FILL,
            edgecolor=BAND_EDGE,
            linestyle="--",
            linewidth=1.0,
            label=f"within d_max = {d_max_m:g} m",
        )
    for b in world.buildings:
        if b.index != world.target_index:
            color = NEIGHBOUR if b.index in near else OTHER
            add_polygon(ax, b.footprint, facecolor=color, edgecolor="#555555", linewidth=0.6)
    if has_target:
        _draw_target(ax, world)
    members_per_block = np.bincount(world.block_of, minlength=len(world.blocks))
    for k, block in enumerate(world.blocks):
        if members_per_block[k] > 1:
            add_polygon(ax, block, facecolor="none", edgecolor=BLOCK_EDGE, linewidth=1.6)
    for b in world.buildings:
        if b.index != world.target_index and (b.index in near or not has_target):
            _label(ax, b, f"{b.name or b.ident}\n{b.height_m:g} m")
    # Legend proxies: the patches themselves carry no labels.
    _footprint_legend(ax)
    ax.plot([], [], color=BLOCK_EDGE, linewidth=1.6, label="merged block (touching footprints)")
    focus = world.target.footprint.buffer(d_max_m * 1.15) if has_target else None
    bounds = focus.bounds if focus is not None else _all_bounds(world)
    _map_axes(ax, bounds)
    lat0, lon0 = world.frame.origin_lat_deg, world.frame.origin_lon_deg
    ax.set_title(
        title
        or f"{world.source.name}: {len(world.buildings)} buildings, "
        f"{len(world.blocks)} blocks\norigin {lat0:.6f}°, {lon0:.6f}°",
        fontsize=10,
    )
    ax.legend(**LEGEND)
    _scale_bar(ax, bounds)
    return _save(fig, out)


def _pyplot() -> Any:
    """matplotlib's pyplot on the off-screen Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, out: Path) -> Path:
    """Write ``fig`` to ``out`` exactly (a PNG, whatever the name says) and close it."""
    import matplotlib.pyplot as plt

    try:
        fig.tight_layout()
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, format="png", bbox_inches="tight")  # the legend beside the map
    except OSError as err:
        raise InputError(f"{out}: cannot write the figure: {err.strerror or err}") from err
    finally:
        plt.close(fig)
    return out


def _map_axes(ax: Any, bounds: tuple[float, float, float, float]) -> None:
    """Equal-aspect local-frame axes over ``bounds`` (x0, y0, x1, y1), labelled, with a grid."""
    ax.set_xlim(bounds[0], bounds[2])
    ax.set_ylim(bounds[1], bounds[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.grid(True, linewidth=0.3, alpha=0.5)


def _draw_target(ax: Any, world: World) -> None:
    """The target's footprint, its facade walls' outward normals and its label."""
    target = world.target
    add_polygon(ax, target.footprint, facecolor=TARGET, edgecolor=TARGET_EDGE, linewidth=1.0)
    facade = world.target_facade()
    mid = (facade.start + facade.end) / 2.0
    arrow = min(6.0, max(2.0, target.perimeter_m / 80.0))
    ax.quiver(
        mid[:, 0],
        mid[:, 1],
        facade.normal[:, 0],
        facade.normal[:, 1],
        color=TARGET_EDGE,
        angles="xy",
        scale_units="xy",
        scale=1.0 / arrow,
        width=0.002,
        headwidth=4,
    )
    shared = polygon_walls(target.footprint).length_m.sum() - facade.length_m.sum()
    _label(ax, target, f"{target.name or target.ident}\n(target, {target.height_m:g} m)", bold=True)
    note = f"\n({shared:.1f} m of wall shared: not facade)" if shared > 0.05 else ""
    ax.plot([], [], color=TARGET_EDGE, marker=">", label=f"outward normals of the facade{note}")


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


def add_polygon(ax: Any, geom: Any, **style: Any) -> None:
    """Draw a shapely (Multi)Polygon, holes included, as matplotlib patches."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath

    for poly in getattr(geom, "geoms", [geom]):
        verts: list[Any] = []
        codes: list[Any] = []
        for ring in (poly.exterior, *poly.interiors):
            xy = np.asarray(ring.coords)
            verts.extend(xy)
            codes.extend([MplPath.MOVETO] + [MplPath.LINETO] * (len(xy) - 2) + [MplPath.CLOSEPOLY])
        ax.add_patch(PathPatch(MplPath(np.asarray(verts), codes), **style))


def _footprint_patches(ax: Any, world: World, d_max_m: float | None = None) -> None:
    """Every footprint in the palette: the target, its neighbours within ``d_max_m`` (when
    given), the others."""
    near = (
        {b.index for b in world.neighbours(world.target, d_max_m)}
        if d_max_m is not None and world.target_index is not None
        else set()
    )
    for b in world.buildings:
        if b.index == world.target_index:
            face, edge = TARGET, TARGET_EDGE
        else:
            face, edge = (NEIGHBOUR if b.index in near else OTHER), "#555555"
        add_polygon(ax, b.footprint, facecolor=face, edgecolor=edge, linewidth=0.5, zorder=2)


def _footprint_legend(ax: Any) -> None:
    ax.fill([], [], color=TARGET, label="target")
    ax.fill([], [], color=NEIGHBOUR, label="neighbours within d_max")
    ax.fill([], [], color=OTHER, label="other buildings")


def draw_plan(plan: Any, out: str | Path) -> Path:
    """Footprints, candidates shaded by Γ(q), buckets by fill, the guards with the directions
    they capture and the path in visiting order (cf. the paper's Fig. 4)."""
    plt = _pyplot()
    out = Path(out)
    world, scene, cov = plan.world, plan.scene, plan.coverage
    fig, ax = plt.subplots(figsize=(12, 9), dpi=120)
    _footprint_patches(ax, world, scene.d_max_m)
    sc = ax.scatter(
        plan.samples[:, 0],
        plan.samples[:, 1],
        c=plan.sample_goodness,
        s=6,
        cmap="viridis",
        zorder=1,
        label=f"candidates ({len(plan.samples)}), shaded by Γ(q)",
    )
    fig.colorbar(
        sc,
        ax=ax,
        location="bottom",
        shrink=0.5,
        pad=0.07,
        label="Γ(q), mean goodness over the rays",
    )
    _draw_buckets(ax, scene, cov)
    _draw_views(ax, plan)
    _draw_route(ax, plan)
    _footprint_legend(ax)
    x0, y0, x1, y1 = scene.free.bounds
    _map_axes(ax, (x0 - 5, y0 - 5, x1 + 5, y1 + 5))
    target = world.target
    ax.set_title(
        f"{plan.method} plan for {target.name or target.ident}: coverage "
        f"{100 * cov.fraction:.1f} % of {scene.facade_length_m - cov.uncoverable_length_m:.0f} m "
        f"coverable ({cov.uncoverable_length_m:.1f} m uncoverable)",
        fontsize=10,
    )
    ax.legend(**LEGEND)
    return _save(fig, out)


def _draw_buckets(ax: Any, scene: Any, cov: Any) -> None:
    """Each bucket as a thick line just outside its wall, red (empty) → green (full), grey
    where no candidate sees it."""
    from matplotlib.collections import LineCollection

    segments, colors = [], []
    for b in range(len(scene.buckets)):
        w = scene.walls[int(scene.buckets.wall[b])]
        direction = (w.end - w.start) / w.length_m
        offset = w.normal * 0.6
        segments.append(
            [
                w.start + direction * scene.buckets.s0_m[b] + offset,
                w.start + direction * scene.buckets.s1_m[b] + offset,
            ]
        )
        colors.append(
            coverage_rgba(float(cov.total[b] / cov.threshold[b]))
            if cov.coverable[b]
            else UNCOVERABLE
        )
    ax.add_collection(LineCollection(segments, colors=colors, linewidths=3.5, zorder=3))
    ax.plot([], [], color=coverage_rgba(1.0), linewidth=3.5, label="bucket full")
    ax.plot([], [], color=coverage_rgba(0.5), linewidth=3.5, label="bucket half full")
    ax.plot([], [], color=coverage_rgba(0.0), linewidth=3.5, label="bucket empty")
    ax.plot([], [], color=UNCOVERABLE, linewidth=3.5, label="uncoverable")


def _draw_views(ax: Any, plan: Any) -> None:
    """What each guard captures: for every wall span it covers, a light wedge from the guard to
    the span's ends on the wall — the pan direction to that span and its width."""
    from matplotlib.collections import PolyCollection

    walls = {w.id: w for w in plan.scene.walls}
    wedges = []
    for g in plan.guards:
        for span in g.spans:
            w = walls[span.wall_id]
            direction = (w.end - w.start) / w.length_m
            a, b = w.start + direction * span.s0_m, w.start + direction * span.s1_m
            wedges.append([g.xy, a, b])
    ax.add_collection(
        PolyCollection(wedges, facecolors=PATH, edgecolors="none", alpha=0.07, zorder=2.5)
    )
    ax.fill([], [], color=PATH, alpha=0.25, label="what each guard captures (one wedge per span)")


def _draw_route(ax: Any, plan: Any) -> None:
    """The path coloured from dark (start) to bright (end), the guards numbered in visiting
    order, and the particle planner's start."""
    from matplotlib.collections import LineCollection

    path = plan.path
    if len(path) > 1:
        steps = np.hypot(*np.diff(path, axis=0).T)
        along = np.concatenate([[0.0], np.cumsum(steps)])
        progress = along[:-1] / max(float(along[-1]), 1e-9)
        route = LineCollection(
            list(np.stack([path[:-1], path[1:]], axis=1)), cmap="plasma", linewidths=1.6, zorder=4
        )
        route.set_array(progress)
        route.set_clim(0.0, 1.0)
        ax.add_collection(route)
    ax.plot(
        [], [], color=PATH, linewidth=1.6, label=f"path {plan.path_length_m:.0f} m (dark → bright)"
    )
    gx = np.array([g.x_m for g in plan.guards])
    gy = np.array([g.y_m for g in plan.guards])
    ax.scatter(
        gx,
        gy,
        s=28,
        color=PATH,
        edgecolor="white",
        linewidth=0.8,
        zorder=5,
        label=f"guards ({len(plan.guards)}), numbered in visiting order",
    )
    import matplotlib.patheffects as effects

    halo = [effects.withStroke(linewidth=2.0, foreground="white")]
    for i, (x, y) in enumerate(zip(gx, gy, strict=True)):
        ax.annotate(
            str(i + 1),
            (x, y),
            textcoords="offset points",
            xytext=(3, 3),
            fontsize=6.5,
            fontweight="bold",
            zorder=6,
            path_effects=halo,
        )
    if plan.start is not None:
        ax.scatter(
            [plan.start[0]],
            [plan.start[1]],
            marker="*",
            s=120,
            color="#111111",
            zorder=6,
            label="start",
        )


def draw_goodness_terms(
    scene: Any, params: Any, out_dir: str | Path, resolution_m: float = 1.0
) -> list[Path]:
    """Γ(q) on a grid, with only visibility, only foreshortening, only framing, and all (cf. Fig. 2 c–e)."""
    plt = _pyplot()
    from .goodness import evaluate_rays

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    x0, y0, x1, y1 = scene.free.bounds
    xs = np.arange(x0 + resolution_m / 2, x1, resolution_m)
    ys = np.arange(y0 + resolution_m / 2, y1, resolution_m)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    free = scene.in_free_space(pts)
    rays = evaluate_rays(scene, pts[free], params)
    scoring = (rays.bucket >= 0).astype(float)
    masked = "on the rays that see the facade, 0 on the others"
    terms = {
        "visibility": ("line of sight × range × incidence (share of rays)", scoring.mean(axis=1)),
        "foreshortening": (
            f"foreshortening −r·n, {masked}",
            rays.foreshortening.mean(axis=1),
        ),
        "framing": (f"vertical framing, {masked}", rays.framing.mean(axis=1)),
        "combined": ("combined goodness Γ(q) (the product)", rays.goodness.mean(axis=1)),
    }
    written = []
    for name, (title, values) in terms.items():
        grid = np.full(len(pts), np.nan)
        grid[free] = values
        top = float(np.nanmax(grid)) if np.isfinite(grid).any() else 1.0
        fig, ax = plt.subplots(figsize=(9, 7), dpi=110)
        im = ax.imshow(
            grid.reshape(gx.shape),
            origin="lower",
            extent=(x0, x1, y0, y1),
            cmap="magma",
            vmin=0.0,
            vmax=max(top, 1e-9),
        )
        fig.colorbar(
            im, ax=ax, shrink=0.7, label=f"mean over the rays (this map's scale: 0–{top:.2f})"
        )
        _footprint_patches(ax, scene.world, scene.d_max_m)
        _map_axes(ax, (x0, y0, x1, y1))
        ax.grid(False)
        ax.set_title(f"{title}\n{resolution_m:g} m grid; each map on its own scale", fontsize=10)
        written.append(_save(fig, out_dir / f"goodness_{name}.png"))
    return written
