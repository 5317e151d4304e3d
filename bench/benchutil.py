"""What every benchmark script shares: a markdown table and the timing of a call.

The scripts run as ``python bench/NAME.py`` (``make bench``), so this folder is on
``sys.path`` and ``from benchutil import …`` finds this module.
"""

from __future__ import annotations

import statistics
import time
import tracemalloc
from collections.abc import Callable
from typing import Any


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured markdown table (the bench output is pasted into README and reports);
    cells that are not text are written with ``str``."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def median_time(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    """(median wall seconds over ``repeat`` calls of ``fn``, the last call's result)."""
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), result


def median_time_and_peak(fn: Callable[[], Any], repeat: int = 5) -> tuple[float, float, Any]:
    """(median seconds, peak Python-heap KiB of one more call traced by tracemalloc, the last
    result). GEOS and PROJ allocate outside the Python heap; those bytes are not in the figure."""
    seconds, result = median_time(fn, repeat)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return seconds, peak / 2**10, result
