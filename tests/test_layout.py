"""The package layout's import rules hold (README "Layout"; the package docstring).

Each package may import only the packages its row names; the pure libraries import no
asyncio and no zenoh; nothing imports the CLI. Read from the source (AST), so a violation
anywhere — even inside a function — fails here.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import facadebot

SRC = Path(facadebot.__file__).parent
EVERYWHERE = {"errors", "log", "camera_geometry"}
"""Leaf modules any package may use (camera_geometry: numpy only)."""
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "timebase": set(),  # the process's clock: not for the pure libraries, which have none
    "messages": set(),
    "log": set(),
    "camera_geometry": set(),
    "config": set(),
    "world": {"config"},
    "planning": {"world", "config", "messages"},
    "mosaic": {"config", "messages"},
    "estimation": {"world", "drivers", "config", "messages"},
    "drivers": {"config", "messages", "timebase"},
    "capture": {"config", "messages", "timebase"},
    "runtime": {
        "world",
        "planning",
        "mosaic",
        "estimation",
        "drivers",
        "capture",
        "config",
        "messages",
        "timebase",
    },
    "worker": {"capture", "mosaic", "config", "messages", "timebase"},
    "sim": {"world", "planning", "drivers", "capture", "config", "messages", "mosaic", "timebase"},
    "cli": {"*"},
}
PURE = {"world", "planning", "mosaic", "estimation"}
ESTIMATION_MAY_USE = {"drivers.gps_decoder", "drivers.nmea", "drivers.ubx", "drivers.sirf"}
"""The drivers' pure codecs (the log readers decode recorded receiver bytes)."""


def imports() -> dict[str, set[str]]:
    """Module (dotted, under facadebot) → every module name it imports."""
    found: dict[str, set[str]] = defaultdict(set)
    for path in SRC.rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        module = ".".join(parts)
        package = parts[:-1]
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package[: len(package) - node.level + 1]
                    name = ".".join(base + ([node.module] if node.module else []))
                    found[module].add("facadebot." + name)
                elif node.module == "facadebot":  # from facadebot import timebase
                    found[module].update(f"facadebot.{alias.name}" for alias in node.names)
                elif node.module:
                    found[module].add(node.module)
            elif isinstance(node, ast.Import):
                found[module].update(alias.name for alias in node.names)
    return found


def top(module: str) -> str:
    return module.split(".")[0]


def test_every_package_imports_only_what_its_row_allows() -> None:
    problems = []
    for module, names in sorted(imports().items()):
        own = top(module)
        if own == "__init__":
            continue  # the package's own __init__ (its version)
        assert own in ALLOWED, f"facadebot.{own} is not in the layout table: add its row"
        allowed = ALLOWED[own]
        for name in sorted(names):
            if not name.startswith("facadebot.") or name == "facadebot.":
                continue
            inner = name.removeprefix("facadebot.")
            other = top(inner)
            if (
                other in (own, "", "__init__", "__version__")
                or other in EVERYWHERE
                or "*" in allowed
            ):
                continue
            if other not in allowed:
                problems.append(f"facadebot.{module} imports {name}")
            elif own == "estimation" and other == "drivers" and inner not in ESTIMATION_MAY_USE:
                problems.append(f"facadebot.{module} imports {name} (not a pure codec)")
    assert problems == []


def test_the_pure_libraries_use_no_asyncio_or_zenoh_and_nothing_imports_the_cli() -> None:
    problems = []
    for module, names in sorted(imports().items()):
        for name in names:
            if top(module) in PURE and top(name) in ("asyncio", "zenoh"):
                problems.append(f"facadebot.{module} (pure) imports {name}")
            if top(module) != "cli" and name.startswith("facadebot.cli"):
                problems.append(f"facadebot.{module} imports {name}")
    assert problems == []
