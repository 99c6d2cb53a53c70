"""Elevation sources: GeoTIFF, SRTM .hgt/.hgt.zip (rasterio) and terrarium PNG tile directories."""

from __future__ import annotations

import dataclasses
import math
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage

from owrt.errors import SourceDataError
from owrt.sources import file_provenance

EARTH_RADIUS_M = 6378137.0
VOID_BELOW_M = -1000.0  # SRTM voids are -32768; real land never sits this low
TERRARIUM_NAME = re.compile(r"(?:^|_)(\d+)_(\d+)_(\d+)\.png$")  # z_x_y.png, optionally prefixed


@dataclasses.dataclass
class Dem:
    """An elevation grid and how to find a (lon, lat) in it.

    ``to_pixel(lon, lat)`` gives fractional (row, col) where integers are pixel centres.
    """

    elevation_m: np.ndarray
    to_pixel: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    void_count: int
    source_resolution_m: float
    provenance: dict

    def sample(self, longitude, latitude, field: str = "terrain_source") -> np.ndarray:
        """Bilinear elevation in metres at pixel-centre convention."""
        row, col = self.to_pixel(np.asarray(longitude, float), np.asarray(latitude, float))
        rows, cols = self.elevation_m.shape
        if row.min() < -1e-6 or col.min() < -1e-6 or row.max() > rows - 1 + 1e-6 or col.max() > cols - 1 + 1e-6:
            raise SourceDataError(field, "the elevation data does not cover the whole scene square")
        row = np.clip(row, 0, rows - 1)
        col = np.clip(col, 0, cols - 1)
        r0 = np.minimum(np.floor(row).astype(int), max(rows - 2, 0))
        c0 = np.minimum(np.floor(col).astype(int), max(cols - 2, 0))
        fr, fc = row - r0, col - c0
        r1, c1 = np.minimum(r0 + 1, rows - 1), np.minimum(c0 + 1, cols - 1)
        z = self.elevation_m
        top = z[r0, c0] * (1 - fc) + z[r0, c1] * fc
        bottom = z[r1, c0] * (1 - fc) + z[r1, c1] * fc
        return top * (1 - fr) + bottom * fr


def fill_voids(elevation_m: np.ndarray, void: np.ndarray) -> tuple[np.ndarray, int]:
    """Fill void cells with the mean of their valid 8-neighbours, growing inwards; returns count."""
    count = int(void.sum())
    if count == void.size:
        raise SourceDataError("terrain_source", "the elevation data has no valid cell in the scene square")
    z = np.where(void, 0.0, elevation_m).astype(float)
    valid = ~void
    kernel = np.ones((3, 3))
    while not valid.all():
        weight = ndimage.convolve(valid.astype(float), kernel, mode="constant")
        total = ndimage.convolve(np.where(valid, z, 0.0), kernel, mode="constant")
        grow = ~valid & (weight > 0)
        z[grow] = total[grow] / weight[grow]
        valid = valid | grow
    return z, count


def _rasterio_path(path: str) -> str:
    if path.lower().endswith(".zip"):
        with zipfile.ZipFile(path) as archive:
            members = [n for n in archive.namelist() if n.lower().endswith((".hgt", ".tif", ".tiff"))]
        if not members:
            raise SourceDataError("terrain_source", f"{path} holds no .hgt or .tif file")
        return f"/vsizip/{path}/{members[0]}"
    return path


def _read_rasters(paths: tuple[str, ...], bounds, margin_px: int = 2) -> Dem:
    import rasterio
    from rasterio.errors import RasterioIOError
    from rasterio.merge import merge
    from rasterio.warp import transform_bounds

    try:
        datasets = [rasterio.open(_rasterio_path(p)) for p in paths]
    except (RasterioIOError, zipfile.BadZipFile, OSError) as exc:
        raise SourceDataError("terrain_source", f"cannot read elevation file: {exc}") from exc
    try:
        crs = datasets[0].crs
        west, south, east, north = transform_bounds("EPSG:4326", crs, *bounds)
        dx, dy = abs(datasets[0].res[0]), abs(datasets[0].res[1])
        nodata = datasets[0].nodata
        covered = shapely.union_all([shapely.box(*d.bounds) for d in datasets])
        if not covered.contains(shapely.box(west, south, east, north)):
            raise SourceDataError("terrain_source", "the elevation data does not cover the whole scene square")
        # bounds on the source's own pixel edges, so that merge copies pixels and never resamples
        x0, y0 = datasets[0].transform.c, datasets[0].transform.f
        west = x0 + (math.floor((west - x0) / dx) - margin_px) * dx
        east = x0 + (math.ceil((east - x0) / dx) + margin_px) * dx
        north = y0 - (math.floor((y0 - north) / dy) - margin_px) * dy
        south = y0 - (math.ceil((y0 - south) / dy) + margin_px) * dy
        array, transform = merge(
            datasets, bounds=(west, south, east, north), res=(dx, dy),
            nodata=nodata if nodata is not None else -32768, dtype="float64",
        )
    except (rasterio.errors.RasterioError, ValueError) as exc:
        raise SourceDataError("terrain_source", f"cannot read elevation file: {exc}") from exc
    finally:
        for dataset in datasets:
            dataset.close()
    z = array[0]
    void = ~np.isfinite(z) | (z < VOID_BELOW_M) | ((z == nodata) if nodata is not None else False)
    z, voids = fill_voids(z, void)
    inverse = ~transform
    if crs.to_epsg() == 4326:
        project = None
    else:
        from pyproj import Transformer

        project = Transformer.from_crs("EPSG:4326", crs, always_xy=True)

    def to_pixel(lon, lat):
        x, y = (lon, lat) if project is None else project.transform(lon, lat)
        col, row = inverse @ (x, y)
        return np.asarray(row) - 0.5, np.asarray(col) - 0.5

    mid_lat = math.radians((bounds[1] + bounds[3]) / 2)
    if crs.is_geographic:
        resolution = math.radians(dy) * EARTH_RADIUS_M
        resolution = min(resolution, math.radians(dx) * EARTH_RADIUS_M * math.cos(mid_lat))
    else:
        resolution = min(dx, dy)
    srtm = any(".hgt" in p.lower() for p in paths)
    provenance = {
        "provider": "SRTM" if srtm else "GeoTIFF",
        "format": "hgt" if srtm else "geotiff",
        "licence": "public domain" if srtm else None,
        "attribution": "SRTM: NASA / USGS" if srtm else None,
        "crs": crs.to_string(),
        "source_resolution_m": resolution,
        "files": file_provenance(paths),
    }
    return Dem(z, to_pixel, voids, resolution, provenance)


def _mercator_pixels(lon, lat, zoom: int, tile_px: int = 256):
    """Global Web-Mercator pixel coordinates (x, y) of ``tile_px`` tiles at ``zoom``."""
    scale = tile_px * 2**zoom
    x = (np.asarray(lon) + 180.0) / 360.0 * scale
    lat_rad = np.radians(np.asarray(lat))
    y = (1.0 - np.log(np.tan(lat_rad) + 1.0 / np.cos(lat_rad)) / math.pi) / 2.0 * scale
    return x, y


def terrarium_tiles(bounds, zoom: int) -> list[tuple[int, int]]:
    """(x, y) of the tiles at ``zoom`` covering ``bounds`` (lon/lat) with a pixel to spare."""
    west, south, east, north = bounds
    (x0, y0), (x1, y1) = _mercator_pixels(west, north, zoom), _mercator_pixels(east, south, zoom)
    tx0, ty0, tx1, ty1 = int((x0 - 1) // 256), int((y0 - 1) // 256), int((x1 + 1) // 256), int((y1 + 1) // 256)
    return [(x, y) for x in range(tx0, tx1 + 1) for y in range(ty0, ty1 + 1)]


def decode_terrarium(data: bytes, label: str) -> np.ndarray:
    """Elevation in metres of one terrarium PNG (R * 256 + G + B / 256 - 32768)."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            rgb = np.asarray(image.convert("RGB"), dtype=float)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise SourceDataError("terrain_source", f"{label} is not a readable PNG tile: {exc}") from exc
    if rgb.ndim != 3 or rgb.shape[0] != rgb.shape[1] or rgb.shape[0] < 2:
        raise SourceDataError("terrain_source", f"{label} is {rgb.shape[1]}x{rgb.shape[0]} px, not a square tile")
    return rgb[..., 0] * 256 + rgb[..., 1] + rgb[..., 2] / 256 - 32768


def terrarium_dem(zoom: int, tiles: dict[tuple[int, int], np.ndarray], provenance: dict) -> Dem:
    """Mosaic decoded tiles of one zoom into a :class:`Dem` (Web-Mercator pixel centres)."""
    xs, ys = [x for x, _ in tiles], [y for _, y in tiles]
    tx0, ty0 = min(xs), min(ys)
    tile_px = next(iter(tiles.values())).shape[0]
    mosaic = np.zeros(((max(ys) - ty0 + 1) * tile_px, (max(xs) - tx0 + 1) * tile_px))
    for (x, y), elevation in tiles.items():
        if elevation.shape != (tile_px, tile_px):
            raise SourceDataError("terrain_source", f"tile {zoom}/{x}/{y}: tiles of one zoom must be of one size")
        mosaic[(y - ty0) * tile_px:(y - ty0 + 1) * tile_px, (x - tx0) * tile_px:(x - tx0 + 1) * tile_px] = elevation

    def to_pixel(lon, lat):
        px, py = _mercator_pixels(lon, lat, zoom, tile_px)
        return py - ty0 * tile_px - 0.5, px - tx0 * tile_px - 0.5

    lat_mid = _mercator_latitude((ty0 + (max(ys) + 1)) / 2, zoom)
    resolution = 2 * math.pi * EARTH_RADIUS_M / (tile_px * 2**zoom) * math.cos(math.radians(lat_mid))
    z, voids = fill_voids(mosaic, mosaic < VOID_BELOW_M)
    provenance = {
        "provider": "terrarium tiles", "format": "terrarium-png", "zoom": zoom, "tile_px": tile_px,
        "tiles": [f"{zoom}/{x}/{y}" for x, y in sorted(tiles)], "source_resolution_m": resolution,
        "licence": "open data (see tilezen/joerd attribution)",
        "attribution": "Terrain Tiles (Mapzen/AWS open data; see tilezen/joerd attribution)",
        **provenance,
    }
    return Dem(z, to_pixel, voids, resolution, provenance)


def _mercator_latitude(tile_y: float, zoom: int) -> float:
    """Latitude in degrees of a (fractional) tile row."""
    return math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * tile_y / 2**zoom))))


def _read_terrarium(directory: str, bounds) -> Dem:
    found: dict[int, dict[tuple[int, int], Path]] = {}
    for child in Path(directory).rglob("*.png"):
        parts = child.relative_to(directory).with_suffix("").parts
        match = TERRARIUM_NAME.search(child.name) if len(parts) == 1 else None
        if match:
            z, x, y = map(int, match.groups())
        elif len(parts) == 3 and all(p.isdigit() for p in parts):
            z, x, y = map(int, parts)
        else:
            continue
        found.setdefault(z, {})[(x, y)] = child
    for zoom in sorted(found, reverse=True):
        needed = terrarium_tiles(bounds, zoom)
        if all(key in found[zoom] for key in needed):
            break
    else:
        raise SourceDataError("terrain_source", f"no zoom level in {directory} has every tile covering the scene")
    paths = [found[zoom][key] for key in needed]
    tiles = {key: decode_terrarium(path.read_bytes(), str(path)) for key, path in zip(needed, paths)}
    return terrarium_dem(zoom, tiles, {"files": file_provenance(paths)})


def read_dem(paths: tuple[str, ...], bounds: tuple[float, float, float, float]) -> Dem:
    """Elevation over ``bounds`` (lon/lat) from raster files or one terrarium tile directory."""
    if len(paths) == 1 and Path(paths[0]).is_dir():
        return _read_terrarium(paths[0], bounds)
    return _read_rasters(paths, bounds)
