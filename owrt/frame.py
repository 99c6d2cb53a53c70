"""SceneFrame: WGS84 <-> topocentric east-north-up at the scene centre (pyproj)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pyproj import Transformer


@dataclasses.dataclass(frozen=True)
class SceneFrame:
    """East-north-up frame at (``latitude``, ``longitude``), z = 0 at ``height_m``.

    ``height_m`` is the modelled terrain elevation of the centre. Heights are those of the
    elevation source (metres above its vertical datum), treated as heights above the WGS84
    ellipsoid for the local transform: the geoid offset is constant over a scene and cancels.
    The scene region is the square of side ``2 * radius_m`` around the centre.
    """

    latitude: float
    longitude: float
    height_m: float
    radius_m: float

    @functools.cached_property
    def _transformer(self) -> Transformer:
        pipeline = (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.latitude!r} "
            f"+lon_0={self.longitude!r} +h_0={self.height_m!r}"
        )
        return Transformer.from_pipeline(pipeline)

    def to_local(self, longitude, latitude, height_m=None):
        """(lon, lat[, h]) in degrees and metres -> (east, north, up) in metres.

        Without ``height_m`` the points are taken on the ellipsoid (h = 0); their east and
        north do not depend on the frame's ``height_m``, which only shifts ``up``.
        """
        lon = np.asarray(longitude, dtype=float)
        lat = np.asarray(latitude, dtype=float)
        h = np.zeros(np.broadcast(lon, lat).shape) if height_m is None else np.asarray(height_m, float)
        return self._transformer.transform(lon, lat, h)

    def to_geographic(self, x, y, z=None):
        """(east, north[, up]) in metres -> (longitude, latitude, height_m)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        z = np.zeros(np.broadcast(x, y).shape) if z is None else np.asarray(z, dtype=float)
        return self._transformer.transform(x, y, z, direction="INVERSE")

    def lonlat_bounds(self, margin_m: float = 0.0) -> tuple[float, float, float, float]:
        """(west, south, east, north) in degrees enclosing the square grown by ``margin_m``."""
        half = self.radius_m + margin_m
        edge = np.linspace(-half, half, 65)
        xs = np.concatenate([edge, np.full_like(edge, half), edge[::-1], np.full_like(edge, -half)])
        ys = np.concatenate([np.full_like(edge, -half), edge, np.full_like(edge, half), edge[::-1]])
        lon, lat, _ = self.to_geographic(xs, ys)
        return float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())

    def as_dict(self) -> dict:
        """The frame contract as recorded in provenance."""
        return {
            "type": "topocentric_enu",
            "ellipsoid": "WGS84",
            "origin": {"latitude": self.latitude, "longitude": self.longitude, "height_m": self.height_m},
            "z_zero": "modelled terrain elevation at the centre",
            "axes": {"x": "east", "y": "north", "z": "up"},
            "units": "m",
            "region": {"shape": "square", "half_side_m": self.radius_m},
            "proj_pipeline": self._transformer.definition,
        }
