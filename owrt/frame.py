"""SceneFrame: WGS84 <-> topocentric east-north-up at the scene centre.

The transform is PROJ's ``cart`` + ``topocentric`` pipeline (recorded in provenance), written out
in numpy: geodetic to geocentric, then the rotation of the offset from the centre into east,
north, up; the inverse solves the geodetic latitude by fixed-point steps from Bowring's
estimate. It matches PROJ within 1e-6 m (tests/unit/test_frame.py); numpy keeps pyproj's
0.1 s import out of every compile.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np

METRES_PER_DEGREE = 111_320.0  # of latitude, and of longitude at the equator (enough for an error bound)
MAX_HEIGHT_M = 9_000.0
WGS84_A_M = 6_378_137.0
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)  # first eccentricity squared
LATITUDE_STEPS = 3  # fixed-point steps after Bowring's estimate: each shrinks the error by about e2 (0.0067)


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
    def of_directory(cls, directory: Path) -> SceneFrame:
        """The frame a compiled scene directory's ``scene_info.json`` states."""
        info = json.loads((Path(directory) / "scene_info.json").read_text())
        centre = info["center"]
        return cls(centre["latitude"], centre["longitude"], centre["height_m"], info["radius_m"])

    @functools.cached_property
    def _rotation(self) -> tuple[np.ndarray, np.ndarray]:
        """The centre's geocentric position and the rows east, north, up of the rotation into the frame."""
        phi, lam = np.radians(self.latitude), np.radians(self.longitude)
        rotation = np.array(
            [
                [-np.sin(lam), np.cos(lam), 0.0],
                [-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)],
                [np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)],
            ]
        )
        return np.array(_geocentric(self.longitude, self.latitude, self.height_m)), rotation

    @property
    def proj_pipeline(self) -> str:
        """The same transform as a PROJ pipeline, for reproducing it with PROJ."""
        return (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad +step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={self.latitude!r} +lon_0={self.longitude!r} "
            f"+h_0={self.height_m!r}"
        )

    def covers(self, east, north) -> bool:
        """Whether every (east, north) lies in the scene square, |x|, |y| <= radius_m."""
        return bool(np.all(np.abs(east) <= self.radius_m) and np.all(np.abs(north) <= self.radius_m))

    def to_local(self, longitude, latitude, height_m=None):
        """(lon, lat[, h]) in degrees and metres -> (east, north, up) in metres.

        Without ``height_m`` the points are taken on the ellipsoid (h = 0); their east and
        north do not depend on the frame's ``height_m``, which only shifts ``up``.
        """
        lon, lat, h = np.broadcast_arrays(
            np.asarray(longitude, float),
            np.asarray(latitude, float),
            np.asarray(0.0 if height_m is None else height_m, float),
        )
        centre, rotation = self._rotation
        offset = np.stack(_geocentric(lon, lat, h)) - centre.reshape((3,) + (1,) * lon.ndim)
        return tuple(np.tensordot(rotation, offset, axes=1))

    def to_geographic(self, x, y, z=None):
        """(east, north[, up]) in metres -> (longitude, latitude, height_m)."""
        x = np.asarray(x, dtype=float)
        y = np.asarray(y, dtype=float)
        z = np.zeros(np.broadcast(x, y).shape) if z is None else np.asarray(z, dtype=float)
        centre, rotation = self._rotation
        local = np.stack(np.broadcast_arrays(x, y, z))
        return _geodetic(*(np.tensordot(rotation.T, local, axes=1) + centre.reshape((3,) + (1,) * (local.ndim - 1))))

    def lattice_to_geographic(self, axis_m: np.ndarray, step: int = 16, tolerance_m: float = 1e-3):
        """(lon, lat, up_0, up_per_m) at every vertex (axis_m[j], axis_m[i]) of a square lattice, flattened row by row.

        ``lon``, ``lat`` are those of (east, north, 0); a point at height h above the ellipsoid
        there lies at up = up_0 + up_per_m * h (topocentric is affine in geocentric coordinates,
        so up is exactly linear in h). The transform runs on every ``step``-th vertex only and the
        rest is bilinear between them; checked at the middle of every lattice cell, it falls back
        to the transform everywhere when that is off by more than ``tolerance_m`` (near the poles).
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
            "proj_pipeline": self.proj_pipeline,
        }


def _geocentric(longitude, latitude, height_m):
    """WGS84 geodetic (degrees, metres) -> geocentric x, y, z in metres."""
    phi, lam = np.radians(latitude), np.radians(longitude)
    normal = WGS84_A_M / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)  # prime vertical radius of curvature
    return (
        (normal + height_m) * np.cos(phi) * np.cos(lam),
        (normal + height_m) * np.cos(phi) * np.sin(lam),
        (normal * (1 - WGS84_E2) + height_m) * np.sin(phi),
    )


def _geodetic(x, y, z):
    """Geocentric x, y, z in metres -> WGS84 (longitude, latitude, height_m)."""
    b = WGS84_A_M * (1 - WGS84_F)
    p = np.hypot(x, y)
    theta = np.arctan2(z * WGS84_A_M, p * b)  # Bowring's estimate
    phi = np.arctan2(
        z + WGS84_E2 / (1 - WGS84_E2) * b * np.sin(theta) ** 3, p - WGS84_E2 * WGS84_A_M * np.cos(theta) ** 3
    )
    for _ in range(LATITUDE_STEPS):
        normal = WGS84_A_M / np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)
        phi = np.arctan2(z + WGS84_E2 * normal * np.sin(phi), p)
    height = p * np.cos(phi) + z * np.sin(phi) - WGS84_A_M * np.sqrt(1 - WGS84_E2 * np.sin(phi) ** 2)
    return np.degrees(np.arctan2(y, x)), np.degrees(phi), height


def _bilinear(fields: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """``fields`` (k, r, c) at every (row, col) of the fractional index lattice ``rows`` x ``cols``: (k, len(rows),
    len(cols))."""
    return _lerp(_lerp(fields, cols, axis=2), rows, axis=1)


def _lerp(fields: np.ndarray, index: np.ndarray, axis: int) -> np.ndarray:
    """Linear interpolation of ``fields`` (at least two samples along ``axis``) at the fractional ``index``."""
    i0 = np.clip(np.floor(index).astype(int), 0, fields.shape[axis] - 2)
    shape = [1] * fields.ndim
    shape[axis] = len(index)
    low = np.take(fields, i0, axis=axis)
    return low + (np.take(fields, i0 + 1, axis=axis) - low) * (index - i0).reshape(shape)
