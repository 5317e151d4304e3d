"""Coverage buckets: how much goodness each stretch of facade has received so far.

Every bucket has a threshold: the configured total goodness ``bucket_goodness`` (1.0 by
default: one head-on, perfectly framed view of the whole bucket, or two views half as good),
capped at the most that the best single candidate position deposits into that bucket, so
that every bucket some position sees can be filled, and a bucket that can only be seen badly
(say a wall facing a narrow gap) is full once it has been seen as well as it can be. A chosen
guard deposits its rays' contributions until the bucket is full; after that, rays into it add
nothing.

A bucket no candidate position sees at all is *uncoverable*; coverage is the fraction of the
*coverable* facade length whose buckets are full, and the uncoverable length is reported
beside it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from facadebot.errors import InputError

from .scene import Buckets

FloatArray = npt.NDArray[np.float64]
SEEN_EPS = 1e-6
"""A bucket with less than this from every candidate counts as unseen."""
FULL_REL = 1e-6


def buckets_fingerprint(buckets: Buckets) -> str:
    """A short hash of the bucket layout, so coverage is never restored onto other buckets."""
    data = np.concatenate(
        [buckets.wall.astype(float), buckets.s0_m, buckets.s1_m, buckets.center.ravel()]
    ).round(4)
    return hashlib.sha256(data.tobytes()).hexdigest()[:16]


@dataclass
class Coverage:
    """Per-bucket totals against thresholds; ``deposit`` is the only mutation."""

    threshold: FloatArray
    total: FloatArray
    width_m: FloatArray
    coverable: npt.NDArray[np.bool_]
    fingerprint: str

    @classmethod
    def for_candidates(
        cls, buckets: Buckets, contributions: npt.NDArray[np.float32], bucket_goodness: float
    ) -> Coverage:
        """Thresholds from the candidates' (n × B) contributions (see the module docstring)."""
        if bucket_goodness <= 0:
            raise InputError(f"bucket_goodness must be positive (got {bucket_goodness})")
        best = (
            contributions.max(axis=0)
            if len(contributions)
            else np.zeros(len(buckets), dtype=np.float32)
        ).astype(float)
        coverable = best > SEEN_EPS
        threshold = np.where(coverable, np.minimum(bucket_goodness, best), 0.0)
        return cls(
            threshold,
            np.zeros(len(buckets)),
            buckets.width_m.copy(),
            coverable,
            buckets_fingerprint(buckets),
        )

    @property
    def remaining(self) -> FloatArray:
        return np.asarray(np.maximum(self.threshold - self.total, 0.0), dtype=float)

    def gain(self, contributions: npt.ArrayLike) -> FloatArray:
        """What each row of (n × B) contributions would add to unfilled buckets."""
        g = np.asarray(contributions, dtype=float).reshape(-1, len(self.threshold))
        return np.asarray(np.minimum(g, self.remaining[None, :]).sum(axis=1), dtype=float)

    def deposit(self, contribution: npt.ArrayLike) -> float:
        """Add one guard's contributions, capped at each threshold; return what was added."""
        c = np.asarray(contribution, dtype=float).reshape(-1)
        before = self.total.copy()
        self.total = np.minimum(self.total + c, self.threshold)
        return float((self.total - before).sum())

    @property
    def full(self) -> npt.NDArray[np.bool_]:
        return self.coverable & (self.total >= self.threshold * (1.0 - FULL_REL))

    @property
    def fraction(self) -> float:
        """Covered fraction of the coverable facade length (1.0 when nothing is coverable)."""
        coverable_length = float(self.width_m[self.coverable].sum())
        if coverable_length == 0:
            return 1.0
        return float(self.width_m[self.full].sum()) / coverable_length

    @property
    def uncoverable_length_m(self) -> float:
        return float(self.width_m[~self.coverable].sum())

    def to_dict(self) -> dict[str, Any]:
        return {
            "fingerprint": self.fingerprint,
            "threshold": self.threshold.tolist(),
            "total": self.total.tolist(),
            "coverable": self.coverable.tolist(),
            "width_m": self.width_m.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], buckets: Buckets) -> Coverage:
        """Restore saved coverage; it must have been saved for these very buckets."""
        expected = buckets_fingerprint(buckets)
        if data.get("fingerprint") != expected:
            raise InputError(
                f"saved coverage is for another bucket layout (fingerprint "
                f"{data.get('fingerprint')!r}, this scene has {expected!r}): the world, "
                "target or bucket width changed"
            )
        return cls(
            np.array(data["threshold"], float),
            np.array(data["total"], float),
            np.array(data["width_m"], float),
            np.array(data["coverable"], bool),
            expected,
        )
