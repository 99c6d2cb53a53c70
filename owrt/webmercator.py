"""Web Mercator (the spherical EPSG:3857 of map tiles) between lon/lat in degrees and world coordinates.

World coordinates run from 0 to ``n`` west to east and north to south: ``n = 2**zoom`` counts
tiles, ``n = tile_px * 2**zoom`` pixels. Tile z/x/y covers [x, x + 1) x [y, y + 1) at ``n = 2**z``.
"""

from __future__ import annotations

import numpy as np


def to_world(longitude, latitude, n: float) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) in [0, n] of (lon, lat) in degrees."""
    x = (np.asarray(longitude) + 180.0) / 360.0 * n
    lat = np.radians(np.asarray(latitude))
    y = (1.0 - np.log(np.tan(lat) + 1.0 / np.cos(lat)) / np.pi) / 2.0 * n
    return x, y


def to_lonlat(x, y, n: float) -> tuple[np.ndarray, np.ndarray]:
    """(lon, lat) in degrees of world (x, y) in [0, n]."""
    longitude = np.asarray(x) / n * 360.0 - 180.0
    latitude = np.degrees(np.arctan(np.sinh(np.pi * (1 - 2 * np.asarray(y) / n))))
    return longitude, latitude
