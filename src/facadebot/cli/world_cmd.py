"""``facadebot world``: inspect, draw, export and generate building worlds."""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from facadebot.config import (
    CameraSection,
    PlanningSection,
    ToolsConfig,
    WorldSection,
    load_config,
    validate_config,
)
from facadebot.errors import InputError
from facadebot.world.buildings import World, build_world, origin_distortion
from facadebot.world.footprints import read_footprints

from .common import EXIT_OK, HelpFormatter, output_file, print_json, table

log = logging.getLogger(__name__)
ORIGIN_DISTORTION_WARN = 1e-3
"""Warn when a given origin stretches or shrinks lengths at the buildings by more than this."""

FORMATS = "GeoJSON (WGS84 or a named projected CRS), OSM XML (.osm, .osm.bz2) or local-frame JSON"


def register(commands: Any) -> None:
    world = commands.add_parser(
        "world",
        help="inspect, draw and generate building worlds",
        formatter_class=HelpFormatter,
        description=f"Load building footprints ({FORMATS}), repair them, and show the world "
        "the planner will see.",
        epilog="examples:\n  facadebot world sample -o campus.geojson\n"
        "  facadebot world info campus.geojson --target 'Hall A'\n"
        "  facadebot world show map.osm.bz2 --target way/29716669 -o world.png",
    )
    sub = world.add_subparsers(dest="world_command", metavar="SUBCOMMAND", required=True)

    info = sub.add_parser(
        "info",
        help="table of the buildings in a footprint file",
        formatter_class=HelpFormatter,
        description="List every building (id, name, perimeter, area, vertices, height, "
        "neighbours within d_max) and every feature the loader skipped or repaired.",
        epilog="examples:\n  facadebot world info map.osm --target 29716669\n"
        "  facadebot world info campus.geojson --json | jq '.buildings[0]'",
    )
    world_args(info)
    info.add_argument("--json", action="store_true", help="machine-readable output")
    info.set_defaults(run=_info)

    show = sub.add_parser(
        "show",
        help="draw the footprints, the target and its d_max band",
        formatter_class=HelpFormatter,
        description="Draw the footprints, merged blocks, the target with its walls' outward "
        "normals, its neighbours within d_max and the d_max band, to a PNG.",
        epilog="example:\n  facadebot world show map.osm --target 'Draper Lab' -o world.png",
    )
    world_args(show)
    show.add_argument("-o", "--output", type=Path, default=Path("world.png"), help="PNG to write")
    show.set_defaults(run=_show)

    export = sub.add_parser(
        "export",
        help="write the repaired world as WGS84 GeoJSON",
        formatter_class=HelpFormatter,
        description="Write the repaired, oriented footprints back in WGS84 lon/lat as GeoJSON, "
        "with each building's height, role and block.",
        epilog="example:\n  facadebot world export map.osm --target 29716669 -o world.geojson",
    )
    world_args(export)
    export.add_argument("-o", "--output", type=Path, required=True, help="GeoJSON file to write")
    export.set_defaults(run=_export)

    sample = sub.add_parser(
        "sample",
        help="generate the sample campus as GeoJSON",
        formatter_class=HelpFormatter,
        description="Generate a campus block (a courtyard target with a touching annex and "
        "occluding neighbours) as WGS84 GeoJSON, like a user's footprint file.",
        epilog="example:\n  facadebot world sample -o campus.geojson --seed 3",
    )
    sample.add_argument(
        "-o",
        "--output",
        type=Path,
        default=Path("sample_world.geojson"),
        help="GeoJSON file to write",
    )
    sample.add_argument("--seed", type=int, default=0, help="varies sizes and orientation")
    sample.set_defaults(run=_sample)


def world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "file",
        type=Path,
        nargs="?",
        help="footprint file; default: world.footprints of --config, else the sample campus",
    )
    p.add_argument(
        "--config",
        type=Path,
        help="a tools, sim or robot config to take [world] and [planning] from",
    )
    p.add_argument("-t", "--target", help="OSM id (29716669, way/29716669), #index, or name")
    p.add_argument(
        "--origin",
        metavar="LAT,LON",
        help="local frame origin in degrees; default: target centroid",
    )
    p.add_argument(
        "--d-max-m", type=float, help="neighbour and band distance (default 50, or the config's)"
    )
    p.add_argument(
        "--default-height-m", type=float, help="height of untagged buildings (default 15)"
    )


def settings(args: argparse.Namespace) -> tuple[Path | None, ToolsConfig]:
    """Footprint file and settings: the config's [world], [planning] and [camera], then flags."""
    world, planning, camera = WorldSection(), PlanningSection(), CameraSection()
    if args.config is not None:
        config = load_config(args.config)
        world = getattr(config, "world", world)
        planning = getattr(config, "planning", planning)
        camera = getattr(config, "camera", camera)
    overrides: dict[str, dict[str, Any]] = {"world": {}, "planning": {}, "camera": {}}
    if args.target is not None:
        overrides["world"]["target"] = args.target
    if args.origin is not None:
        try:
            lat, lon = (float(v) for v in args.origin.split(","))
        except ValueError as err:
            raise InputError(
                f"--origin: expected LAT,LON in degrees (got {args.origin!r})"
            ) from err
        overrides["world"].update(origin_lat_deg=lat, origin_lon_deg=lon)
    if args.default_height_m is not None:
        overrides["world"]["default_height_m"] = args.default_height_m
    for section, key in FLAG_KEYS:
        value = getattr(args, key, None)
        if value is not None:
            overrides[section][key] = value
    data = {
        "world": {**world.model_dump(exclude_none=True), **overrides["world"]},
        "planning": {**planning.model_dump(), **overrides["planning"]},
        "camera": {**camera.model_dump(), **overrides["camera"]},
    }
    merged = validate_config(ToolsConfig, data, source="command line")
    path = args.file or merged.world.footprints
    return (None if path is None else Path(path)), merged


FLAG_KEYS = [
    ("planning", "d_max_m"),
    ("planning", "d_min_m"),
    ("planning", "method"),
    ("planning", "seed"),
    ("planning", "bucket_width_m"),
    ("planning", "sample_spacing_m"),
    ("camera", "fov_h_deg"),
    ("camera", "fov_v_deg"),
]
"""Flags that override a config key of the same name (``--d-max-m`` → planning.d_max_m)."""


def open_world(args: argparse.Namespace) -> tuple[World, ToolsConfig]:
    path, config = settings(args)
    world_cfg = config.world
    origin = (
        None
        if world_cfg.origin_lat_deg is None or world_cfg.origin_lon_deg is None
        else (world_cfg.origin_lat_deg, world_cfg.origin_lon_deg)
    )
    if path is None:  # no file anywhere: the generated sample campus, as the schema documents
        from facadebot.world.footprints import geojson_footprints
        from facadebot.world.sample import sample_world

        footprints = geojson_footprints(sample_world(), "sample campus (seed 0)")
    else:
        footprints = read_footprints(path)
    world = build_world(
        footprints,
        target=world_cfg.target,
        origin=origin,
        default_height_m=world_cfg.default_height_m,
        level_height_m=world_cfg.level_height_m,
    )
    if origin is not None:
        _check_origin(world)
    return world, config


def _check_origin(world: World) -> None:
    """A given origin far from the buildings distorts every length and area: say by how much."""
    d = origin_distortion(world)
    if abs(d.ratio - 1.0) > ORIGIN_DISTORTION_WARN:
        log.warning(
            "the local frame's origin (%.6f, %.6f) is %.0f km from the buildings: lengths "
            "there are %+.1f %% off (%s: %.1f m, against %.1f m in a frame at the "
            "buildings) and areas about twice that; leave --origin out to put the origin "
            "at the target",
            world.frame.origin_lat_deg,
            world.frame.origin_lon_deg,
            d.distance_m / 1000.0,
            100.0 * (d.ratio - 1.0),
            d.measured,
            d.length_m,
            d.true_length_m,
        )


def world_summary(world: World, d_max_m: float) -> dict[str, Any]:
    counts = world.neighbour_counts(d_max_m)
    buildings = []
    for b, n in zip(world.buildings, counts, strict=True):
        buildings.append(
            {
                "id": b.ident,
                "file_index": b.file_index,
                "name": b.name,
                "perimeter_m": round(b.perimeter_m, 3),
                "area_m2": round(b.area_m2, 2),
                "vertices": b.n_vertices,
                "height_m": round(b.height_m, 2),
                "height_source": b.height_source,
                "block": world.block_of[b.index],
                "neighbours_within_d_max": n,
                "target": b.index == world.target_index,
            }
        )
    summary: dict[str, Any] = {
        "file": str(world.source),
        "format": world.format,
        "frame": world.frame.describe(),
        "d_max_m": d_max_m,
        "buildings": buildings,
        "blocks": len(world.blocks),
        "issues": [{"id": i.ident, "message": i.message} for i in world.issues],
        "target": None,
    }
    if world.target_index is not None:
        facade = world.target_facade()
        summary["target"] = {
            "id": world.target.ident,
            "name": world.target.name,
            "facade_length_m": round(float(facade.length_m.sum()), 3),
            "shared_wall_m": round(
                max(0.0, world.target.perimeter_m - float(facade.length_m.sum())), 3
            ),
            "walls": len(facade),
        }
    return summary


def _info(args: argparse.Namespace) -> int:
    world, config = open_world(args)
    planning = config.planning
    summary = world_summary(world, planning.d_max_m)
    if args.json:
        print_json(summary)
        return EXIT_OK
    lat0, lon0 = world.frame.origin_lat_deg, world.frame.origin_lon_deg
    print(
        f"{world.source} ({world.format}): {len(world.buildings)} buildings in "
        f"{len(world.blocks)} blocks; local frame origin {lat0:.7f}°, {lon0:.7f}°"
    )
    rows = []
    for b in summary["buildings"]:
        rows.append(
            [
                "*" if b["target"] else "",
                b["id"],
                f"#{b['file_index']}",
                (b["name"] or "")[:28],
                f"{b['perimeter_m']:.1f}",
                f"{b['area_m2']:.1f}",
                str(b["vertices"]),
                f"{b['height_m']:g} ({b['height_source']})",
                str(b["neighbours_within_d_max"]),
            ]
        )
    header = [
        "",
        "id",
        "#",
        "name",
        "perimeter m",
        "area m²",
        "vertices",
        "height m",
        f"neighbours ≤{planning.d_max_m:g} m",
    ]
    print(table(rows, header, right={4, 5, 6, 8}))
    if summary["target"]:
        t = summary["target"]
        print(
            f"\ntarget {t['id']} ({t['name'] or 'no name'}): {t['facade_length_m']:.1f} m of facade "
            f"in {t['walls']} walls, {t['shared_wall_m']:.1f} m shared with touching buildings"
        )
    if world.issues:
        print(f"\n{len(world.issues)} feature(s) skipped or repaired:")
        for issue in world.issues:
            print(f"  {issue}")
    return EXIT_OK


def _show(args: argparse.Namespace) -> int:
    from facadebot.planning.figures import draw_world

    output = output_file(args.output, (".png",), "the world figure")
    world, config = open_world(args)
    out = draw_world(world, output, d_max_m=config.planning.d_max_m)
    print(f"wrote {out}")
    return EXIT_OK


def _export(args: argparse.Namespace) -> int:
    output_file(args.output, (".geojson", ".json"), "the world")
    world, _config = open_world(args)
    write_json(args.output, world.to_geojson())
    print(f"wrote {args.output} ({len(world.buildings)} buildings)")
    return EXIT_OK


def _sample(args: argparse.Namespace) -> int:
    from facadebot.world.sample import sample_world

    output_file(args.output, (".geojson", ".json"), "the sample campus")
    write_json(args.output, sample_world(args.seed))
    print(f"wrote {args.output}")
    return EXIT_OK


def write_json(path: Path, obj: Any) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(obj, indent=1) + "\n", encoding="utf-8")
    except OSError as err:
        raise InputError(f"{path}: cannot write: {err.strerror or err}") from err
