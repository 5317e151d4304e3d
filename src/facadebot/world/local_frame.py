"""The local metric frame every position in facadebot lives in.

x is east and y is north, in metres, with the origin near the site (by default the target
building's centroid). The map is a transverse Mercator projection tangent at the origin
(scale factor 1 on the origin's meridian): conformal, and within 1 km of the origin its scale
differs from 1 by less than 1.3e-8 and grid north from true north by less than 1e-3 degrees,
so for a ground robot it is the local ENU tangent plane. Geodetic coordinates appear only at
the edges of the system, always through one :class:`LocalFrame`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pyproj import CRS, Transformer

from facadebot.errors import InputError

FloatArray = npt.NDArray[np.float64]

WGS84 = CRS.from_epsg(4326)


@dataclass(frozen=True)
class LocalFrame:
    """A local east/north metric frame with its origin at (``origin_lat_deg``, ``origin_lon_deg``)."""

    origin_lat_deg: float
    origin_lon_deg: float
    crs: CRS = field(init=False, repr=False, compare=False)
    _to_local: Transformer = field(init=False, repr=False, compare=False)
    _to_wgs84: Transformer = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (-90.0 < self.origin_lat_deg < 90.0) or not (-180.0 <= self.origin_lon_deg <= 180.0):
            raise InputError(
                f"local frame origin must be a latitude in (-90, 90) and a longitude in "
                f"[-180, 180] degrees (got {self.origin_lat_deg}, {self.origin_lon_deg})"
            )
        crs = CRS.from_proj4(self.proj)
        object.__setattr__(self, "crs", crs)
        object.__setattr__(self, "_to_local", Transformer.from_crs(WGS84, crs, always_xy=True))
        object.__setattr__(self, "_to_wgs84", Transformer.from_crs(crs, WGS84, always_xy=True))

    @property
    def proj(self) -> str:
        """The frame as a PROJ string (transverse Mercator, scale 1, tangent at the origin)."""
        return (
            f"+proj=tmerc +lat_0={self.origin_lat_deg:.12f} +lon_0={self.origin_lon_deg:.12f} "
            "+k_0=1 +x_0=0 +y_0=0 +ellps=WGS84 +towgs84=0,0,0 +units=m +no_defs"
        )

    def from_wgs84(
        self, lon_deg: npt.ArrayLike, lat_deg: npt.ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """WGS84 longitude/latitude in degrees → local x (east), y (north) in metres."""
        x, y = self._to_local.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
        return np.asarray(x, float), np.asarray(y, float)

    def to_wgs84(self, x_m: npt.ArrayLike, y_m: npt.ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Local x (east), y (north) in metres → WGS84 longitude, latitude in degrees."""
        lon, lat = self._to_wgs84.transform(np.asarray(x_m, float), np.asarray(y_m, float))
        return np.asarray(lon, float), np.asarray(lat, float)

    def transformer_from(self, source: CRS) -> Transformer:
        """A transformer from ``source`` coordinates (x/lon first) into this frame."""
        return Transformer.from_crs(source, self.crs, always_xy=True)

    def describe(self) -> dict[str, Any]:
        """What an output file needs to go back to WGS84."""
        return {
            "origin_lat_deg": self.origin_lat_deg,
            "origin_lon_deg": self.origin_lon_deg,
            "proj": self.proj,
        }
