"""Independent pieces of the mosaic's work side by side, in threads.

The pipeline's heavy calls — KLT, SIFT, RANSAC and ECC in OpenCV, sorting and partitioning
in NumPy — release the GIL, and its pieces are independent: the pairs of frames registered,
the canvas tiles whose timelines are sorted. :func:`parallel_map` runs them :data:`THREADS`
at a time and returns their results in order, the same results as one at a time.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

import cv2

THREADS = max(1, min(4, os.cpu_count() or 1))
"""How many pieces run at once: the machine's cores, at most 4 (:func:`share_cores`)."""


def share_cores(processes: int) -> int:
    """For one of ``processes`` mosaic processes on this machine (the worker's pool): its
    share of the cores as :data:`THREADS`, and OpenCV's own threads off where that share is
    one core — with two processes on two cores, each with two threads of ours and two of
    OpenCV's, a 74 m wall's registration took 105 s where alone it takes 29 s. Returns the
    threads."""
    global THREADS
    THREADS = max(1, min(4, (os.cpu_count() or 1) // max(1, processes)))
    if THREADS == 1:
        cv2.setNumThreads(1)
    return THREADS


_T = TypeVar("_T")
_R = TypeVar("_R")


def parallel_map(fn: Callable[[_T], _R], items: Sequence[_T]) -> list[_R]:
    """``[fn(x) for x in items]``, :data:`THREADS` at a time."""
    if THREADS == 1 or len(items) < 2:
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=min(THREADS, len(items))) as pool:
        return list(pool.map(fn, items))
