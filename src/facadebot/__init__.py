"""facadebot: view planning, capture and facade mosaicing for a small ground robot.

The package layout and its import rules are described in DESIGN.md at the repository's
steering level; in short: ``config`` and ``messages`` import nothing of ours, ``planning``
and ``mosaic`` are pure libraries, ``runtime`` wires them to I/O, and nothing imports ``cli``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("facadebot")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"

__all__ = ["__version__"]
