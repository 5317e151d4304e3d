"""Benchmark: loading footprint files into a World, and the local-frame projection.

Each row is measured in this run next to its baseline:

- world build (read, project, repair, merge) per file, against a naive load (ElementTree or
  json, shapely polygons, plain ``unary_union``, no repair) of the same file;
- projecting N points through :class:`LocalFrame` (one vectorised call) against a per-point
  pyproj loop, with the round-trip error.

Real files come from ``FACADEBOT_DATA/footprints``; rows for missing files are left out.
Run: ``make bench`` (or ``python bench/world.py``).
"""

from __future__ import annotations

import json
import os
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from pyproj import Transformer
from shapely.geometry import Polygon

from benchutil import markdown_table, median_time_and_peak
from facadebot.world.buildings import build_world, load_world
from facadebot.world.footprints import geojson_footprints
from facadebot.world.local_frame import LocalFrame
from facadebot.world.sample import sample_world


def naive_osm(path: Path) -> Any:
    root = ET.parse(path).getroot()
    nodes = {
        n.get("id"): (float(n.get("lon", 0)), float(n.get("lat", 0))) for n in root.iter("node")
    }
    polys = []
    for way in root.iter("way"):
        if any(t.get("k") == "building" for t in way.iter("tag")):
            refs = [nd.get("ref") for nd in way.iter("nd")]
            if len(refs) >= 4 and all(r in nodes for r in refs):
                polys.append(Polygon([nodes[r] for r in refs]))
    return shapely.unary_union(polys)


def naive_geojson(path: Path) -> Any:
    doc = json.loads(path.read_text())
    return shapely.unary_union([shapely.geometry.shape(f["geometry"]) for f in doc["features"]])


def world_rows(data: Path | None) -> list[list[str]]:
    rows = []
    files: list[tuple[str, Callable[[], Any], Callable[[], Any] | None]] = [
        (
            "sample campus (generated)",
            lambda: build_world(geojson_footprints(sample_world(), "sample"), target="Hall A"),
            None,
        ),
    ]
    if data is not None:
        fp = data / "footprints"
        mit = fp / "mit_kendall_tech_square.osm"
        bav = fp / "osmnx_planet_10.068_48.135_10.071_48.137.osm"
        geo = fp / "mit_kendall_buildings.geojson"
        files += [
            (mit.name, lambda: load_world(mit, target="29716669"), lambda: naive_osm(mit)),
            (bav.name, lambda: load_world(bav), lambda: naive_osm(bav)),
            (geo.name, lambda: load_world(geo, target="Draper Lab"), lambda: naive_geojson(geo)),
        ]
    for name, ours, baseline in files:
        t, mem, world = median_time_and_peak(ours)
        row = [
            name,
            str(len(world.buildings)),
            str(len(world.blocks)),
            str(len(world.issues)),
            f"{t * 1000:.1f}",
            f"{mem:.0f}",
        ]
        if baseline is None:
            row += ["-", "-"]
        else:
            try:
                tb, memb, _ = median_time_and_peak(baseline)
                row += [f"{tb * 1000:.1f}", f"{memb:.0f}"]
            except shapely.errors.GEOSException as err:
                row += [f"fails: {type(err).__name__}", "-"]
        rows.append(row)
    return rows


def projection_rows() -> list[list[str]]:
    frame = LocalFrame(42.36425, -71.0915)
    rng = np.random.default_rng(0)
    rows = []
    for n in (1_000, 100_000, 1_000_000):
        x = rng.uniform(-500, 500, n)
        y = rng.uniform(-500, 500, n)
        t, mem, (lon, lat) = median_time_and_peak(lambda x=x, y=y: frame.to_wgs84(x, y), repeat=3)
        x2, y2 = frame.from_wgs84(lon, lat)
        err_mm = float(np.max(np.hypot(x2 - x, y2 - y))) * 1000
        loop_n = min(n, 2_000)
        tr = Transformer.from_crs(frame.crs, "EPSG:4326", always_xy=True)
        t0 = time.perf_counter()
        for i in range(loop_n):
            tr.transform(float(x[i]), float(y[i]))
        loop = (time.perf_counter() - t0) / loop_n * n
        rows.append(
            [
                f"{n:,}",
                f"{t * 1000:.2f}",
                f"{loop * 1000:.1f}",
                f"{loop / t:.0f}x",
                f"{err_mm:.2e}",
                f"{mem:.0f}",
            ]
        )
    return rows


def main() -> None:
    root = os.environ.get("FACADEBOT_DATA")
    data = Path(root) if root and Path(root, "footprints").is_dir() else None
    print("## World build (read + project + repair + merge), median of 5\n")
    print(
        markdown_table(
            [
                "file",
                "buildings",
                "blocks",
                "issues",
                "ours ms",
                "ours peak KiB",
                "naive load ms",
                "naive peak KiB",
            ],
            world_rows(data),
        )
    )
    if data is None:
        print("\n(real files skipped: FACADEBOT_DATA/footprints not found)")
    print("\n## Local frame projection, local → WGS84, median of 3\n")
    print(
        markdown_table(
            [
                "points",
                "vectorised ms",
                "per-point loop ms (extrapolated)",
                "speed-up",
                "round trip max error mm",
                "peak KiB",
            ],
            projection_rows(),
        )
    )


if __name__ == "__main__":
    main()
