"""SceneFrame: WGS84 <-> topocentric east-north-up at the scene centre (pyproj)."""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np
from pyproj import Transformer


METRES_PER_DEGREE = 111_320.0  # of latitude, and of longitude at the equator (enough for an error bound)
MAX_HEIGHT_M = 9_000.0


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

    @classmethod
    def of_directory(cls, directory: Path) -> "SceneFrame":
        """The frame a compiled scene directory's ``scene_info.json`` states."""
        info = json.loads((Path(directory) / "scene_info.json").read_text())
        centre = info["center"]
        return cls(centre["latitude"], centre["longitude"], centre["height_m"], info["radius_m"])

    @functools.cached_property
    def _transformer(self) -> Transformer:
        pipeline = (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.latitude!r} "
            f"+lon_0={self.longitude!r} +h_0={self.height_m!r}"
        )
        return Transformer.from_pipeline(pipeline)

    def covers(self, east, north) -> bool:
        """Whether every (east, north) lies in the scene square, |x|, |y| <= radius_m."""
        return bool(np.all(np.abs(east) <= self.radius_m) and np.all(np.abs(north) <= self.radius_m))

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

    def lattice_to_geographic(self, axis_m: np.ndarray, step: int = 16, tolerance_m: float = 1e-3):
        """(lon, lat, up_0, up_per_m) at every vertex (axis_m[j], axis_m[i]) of a square lattice, flattened row by row.

        ``lon``, ``lat`` are those of (east, north, 0); a point at height h above the ellipsoid
        there lies at up = up_0 + up_per_m * h (topocentric is affine in geocentric coordinates,
        so up is exactly linear in h). pyproj runs on every ``step``-th vertex only and the rest
        is bilinear between them; checked at the middle of every lattice cell, it falls back to
        pyproj everywhere when that is off by more than ``tolerance_m`` (near the poles).
        """
        n = len(axis_m)
        coarse = np.unique(np.append(np.arange(0, n, step), n - 1))
        lon, lat, up_0, up_per_m = self._lonlat_up(*(a.ravel() for a in np.meshgrid(axis_m[coarse], axis_m[coarse])))
        lon = np.degrees(np.unwrap(np.radians(lon).reshape(len(coarse), -1), axis=1)).ravel()  # across 180 degrees
        fields = np.stack([lon, lat, up_0, up_per_m]).reshape(4, len(coarse), len(coarse))
        middle = (axis_m[coarse[:-1]] + axis_m[coarse[1:]]) / 2
        check = np.stack(self._lonlat_up(*(a.ravel() for a in np.meshgrid(middle, middle))))
        at = np.arange(len(middle)) + 0.5
        guess = _bilinear(fields, at, at).reshape(4, -1)
        error = np.abs(guess - check)
        error[0] = np.abs((error[0] + 180.0) % 360.0 - 180.0) * np.cos(np.radians(check[1]))
        metres = np.array([METRES_PER_DEGREE, METRES_PER_DEGREE, 1.0, MAX_HEIGHT_M])  # up_per_m: at the highest ground
        if len(middle) and (error * metres[:, None]).max() > tolerance_m:
            return self._lonlat_up(*(a.ravel() for a in np.meshgrid(axis_m, axis_m)))
        index = np.interp(np.arange(n), coarse, np.arange(len(coarse)))
        lon, lat, up_0, up_per_m = _bilinear(fields, index, index).reshape(4, -1)
        return (lon + 180.0) % 360.0 - 180.0, lat, up_0, up_per_m

    def _lonlat_up(self, east, north):
        lon, lat, _ = self.to_geographic(east, north)
        up_0 = self.to_local(lon, lat, np.zeros(len(lon)))[2]
        return lon, lat, up_0, self.to_local(lon, lat, np.ones(len(lon)))[2] - up_0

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


def _bilinear(fields: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``fields`` (k, r, c) at every (row, col) of the fractional index lattice ``rows`` x ``cols``: (k, len(rows), len(cols))."""
    return _lerp(_lerp(fields, cols, axis=2), rows, axis=1)


def _lerp(fields: np.ndarray, index: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of ``fields`` (at least two samples along ``axis``) at the fractional ``index``."""
    i0 = np.clip(np.floor(index).astype(int), 0, fields.shape[axis] - 2)
    shape = [1] * fields.ndim
    shape[axis] = len(index)
    low = np.take(fields, i0, axis=axis)
    return low + (np.take(fields, i0 + 1, axis=axis) - low) * (index - i0).reshape(shape)
