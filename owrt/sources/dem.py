"""Elevation sources: GeoTIFF and SRTM .hgt/.hgt.zip (rasterio) and terrarium tiles.

GDAL's SRTMHGT driver reads .hgt and .hgt.zip (it checks the name and the size); owrt adds only a
check that GDAL's merge cannot make: .hgt tiles of one scene share one resolution (merge would
resample the others). Against the numpy reader it replaced, heights are identical on the real
tiles and a read takes 1 to 6 ms longer (plus rasterio's import, about 0.15 s, once).
Terrarium tiles come as PNG files (``{z}_{x}_{y}.png``, optionally prefixed), a directory of them,
or a PMTiles archive of PNG or WebP tiles.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import re
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import shapely

from owrt import webmercator
from owrt.errors import SourceDataError
from owrt.sources import file_provenance

EARTH_RADIUS_M = 6378137.0
VOID_BELOW_M = -1000.0  # SRTM voids are -32768; real land never sits this low
TERRARIUM_NAME = re.compile(r"(?:^|_)(\d+)_(\d+)_(\d+)\.png$")  # z_x_y.png, optionally prefixed
AWS_TERRAIN_TILES_URL = "https://s3.amazonaws.com/elevation-tiles-prod/"
AWS_TERRAIN_TILES = {
    "provider": "AWS Terrain Tiles (Mapzen)",
    "licence": "open data (see tilezen/joerd attribution)",
    "attribution": "Terrain Tiles (Mapzen/AWS open data; see tilezen/joerd attribution)",
}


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


def _neighbourhood_sum(values: np.ndarray) -> np.ndarray:
    """Sum over each cell's 3x3 neighbourhood (itself included), zero beyond the edges."""
    padded = np.pad(values, 1)
    rows, cols = values.shape
    return sum(padded[r : r + rows, c : c + cols] for r in range(3) for c in range(3))


def fill_voids(elevation_m: np.ndarray, void: np.ndarray) -> tuple[np.ndarray, int]:
    """Fill void cells with the mean of their valid 8-neighbours, growing inwards; returns count."""
    count = int(void.sum())
    if count == void.size:
        raise SourceDataError("terrain_source", "the elevation data has no valid cell in the scene square")
    z = np.where(void, 0.0, elevation_m).astype(float)  # voids stay 0 until filled
    valid = ~void
    while not valid.all():
        weight = _neighbourhood_sum(valid.astype(float))
        total = _neighbourhood_sum(z)
        grow = ~valid & (weight > 0)
        z[grow] = total[grow] / weight[grow]
        valid = valid | grow
    return z, count


HGT_NAME = re.compile(r"([NS])(\d{2})([EW])(\d{3})", re.IGNORECASE)  # the SW corner, as in N43E007


def _open(stack: contextlib.ExitStack, path: str):
    """The rasterio dataset of a file (closed with ``stack``): a GeoTIFF, the GeoTIFF inside a .zip, or
    an SRTM .hgt (or the .hgt inside a .zip). GDAL's SRTMHGT driver knows a tile only by its exact name
    (N43E007.hgt, at a zip's root): a tile named otherwise (srtm-N43E007.hgt, sub/N43E007.hgt in a zip)
    is read under its corner's name from memory."""
    import rasterio
    from rasterio.io import MemoryFile

    member = None
    if path.lower().endswith(".zip"):
        wanted = (".hgt",) if _file_kind(path) == ".hgt" else (".tif", ".tiff")
        with zipfile.ZipFile(path) as archive:
            member = next((n for n in archive.namelist() if n.lower().endswith(wanted)), None)
        if member is None:
            raise SourceDataError("terrain_source", f"{path} holds no {wanted[0]} file")
    if _file_kind(path) != ".hgt":
        return stack.enter_context(rasterio.open(f"/vsizip/{path}/{member}" if member else path))
    corner = HGT_NAME.search(Path(member or path).name) or HGT_NAME.search(Path(path).name)
    if corner is None:
        raise SourceDataError("terrain_source", f"{path}: an .hgt file is named by its SW corner, like N43E007.hgt")
    canonical = f"{corner.group(0).upper()}.hgt"
    if member is None and Path(path).name.upper() == canonical.upper():
        return stack.enter_context(rasterio.open(path))
    if member is not None and member.upper() == canonical.upper():
        return stack.enter_context(rasterio.open(f"/vsizip/{path}/{member}"))
    if member is None:
        data = Path(path).read_bytes()
    else:
        with zipfile.ZipFile(path) as archive:
            data = archive.read(member)
    memory = stack.enter_context(MemoryFile(data, filename=canonical))
    return stack.enter_context(memory.open())


def _read_rasters(paths: tuple[str, ...], bounds, margin_px: int = 2) -> Dem:
    """GeoTIFF or SRTM .hgt files, merged over ``bounds`` plus a margin on their own pixel grid."""
    import rasterio
    from rasterio.errors import RasterioIOError
    from rasterio.merge import merge
    from rasterio.warp import transform_bounds

    hgt = _file_kind(paths[0]) == ".hgt"
    with contextlib.ExitStack() as stack:  # every dataset opened is closed, also when a later one fails
        try:
            datasets = [_open(stack, p) for p in paths]
        except (RasterioIOError, zipfile.BadZipFile, OSError) as exc:
            hint = " (an SRTM .hgt is a square grid of 16-bit samples named by its SW corner, like N43E007.hgt)"
            raise SourceDataError("terrain_source", f"cannot read elevation file: {exc}{hint if hgt else ''}") from exc
        if hgt and len({d.res for d in datasets}) > 1:
            raise SourceDataError("terrain_source", ".hgt tiles of one scene must be of one resolution")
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
            array, transform = merge(  # where tiles share an edge, the first one wins
                datasets,
                bounds=(west, south, east, north),
                res=(dx, dy),
                nodata=nodata if nodata is not None else -32768,
                dtype="float64",
            )
        except SourceDataError:
            raise
        except (rasterio.errors.RasterioError, ValueError) as exc:
            raise SourceDataError("terrain_source", f"cannot read elevation file: {exc}") from exc
    z = array[0]
    void = ~np.isfinite(z) | (z < VOID_BELOW_M) | ((z == nodata) if nodata is not None else False)
    z, voids = fill_voids(z, void)
    inverse = ~transform
    if crs.to_epsg() == 4326:
        project = None
    else:
        import pyproj  # only for a DEM in a projected CRS

        project = pyproj.Transformer.from_crs("EPSG:4326", crs, always_xy=True)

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
    srtm = ("SRTM", "hgt", "public domain", "SRTM: NASA / USGS")
    provider, kind, licence, attribution = srtm if hgt else ("GeoTIFF", "geotiff", None, None)
    provenance = {
        "provider": provider,
        "format": kind,
        "reader": f"rasterio {rasterio.__version__}, GDAL {rasterio.__gdal_version__}"
        + ("" if project is None else f", pyproj {pyproj.__version__}"),
        "licence": licence,
        "attribution": attribution,
        "crs": crs.to_string(),
        "source_resolution_m": resolution,
        "files": file_provenance(paths),
    }
    return Dem(z, to_pixel, voids, resolution, provenance)


def terrarium_tiles(bounds, zoom: int) -> list[tuple[int, int]]:
    """(x, y) of the tiles at ``zoom`` covering ``bounds`` (lon/lat) with a pixel to spare."""
    west, south, east, north = bounds
    (x0, y0), (x1, y1) = (
        webmercator.to_world(west, north, 256 * 2**zoom),
        webmercator.to_world(east, south, 256 * 2**zoom),
    )
    tx0, ty0, tx1, ty1 = int((x0 - 1) // 256), int((y0 - 1) // 256), int((x1 + 1) // 256), int((y1 + 1) // 256)
    return [(x, y) for x in range(tx0, tx1 + 1) for y in range(ty0, ty1 + 1)]


def decode_terrarium(data: bytes, label: str) -> np.ndarray:
    """Elevation in metres of one terrarium PNG or WebP tile (R * 256 + G + B / 256 - 32768)."""
    import io

    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(io.BytesIO(data)) as image:
            rgb = np.asarray(image.convert("RGB"), dtype=float)
    except (UnidentifiedImageError, OSError, ValueError) as exc:
        raise SourceDataError("terrain_source", f"{label} is not a readable PNG or WebP tile: {exc}") from exc
    if rgb.ndim != 3 or rgb.shape[0] != rgb.shape[1] or rgb.shape[0] < 2:
        raise SourceDataError("terrain_source", f"{label} is {rgb.shape[1]}x{rgb.shape[0]} px, not a square tile")
    return rgb[..., 0] * 256 + rgb[..., 1] + rgb[..., 2] / 256 - 32768


def terrarium_dem(zoom: int, tiles: dict[tuple[int, int], np.ndarray], provenance: dict) -> Dem:
    """Mosaic decoded tiles of one zoom into a :class:`Dem` (Web-Mercator pixel centres).

    ``provenance`` names the provider; without one it is "unknown", except for tiles fetched
    from the AWS Terrain Tiles bucket (``url_template``), which are credited to Mapzen/AWS.
    """
    import PIL

    xs, ys = [x for x, _ in tiles], [y for _, y in tiles]
    tx0, ty0 = min(xs), min(ys)
    tile_px = next(iter(tiles.values())).shape[0]
    mosaic = np.zeros(((max(ys) - ty0 + 1) * tile_px, (max(xs) - tx0 + 1) * tile_px))
    for (x, y), elevation in tiles.items():
        if elevation.shape != (tile_px, tile_px):
            raise SourceDataError("terrain_source", f"tile {zoom}/{x}/{y}: tiles of one zoom must be of one size")
        mosaic[(y - ty0) * tile_px : (y - ty0 + 1) * tile_px, (x - tx0) * tile_px : (x - tx0 + 1) * tile_px] = elevation

    def to_pixel(lon, lat):
        px, py = webmercator.to_world(lon, lat, tile_px * 2**zoom)
        return py - ty0 * tile_px - 0.5, px - tx0 * tile_px - 0.5

    lat_mid = float(webmercator.to_lonlat(0.0, (ty0 + (max(ys) + 1)) / 2, 2**zoom)[1])
    resolution = 2 * math.pi * EARTH_RADIUS_M / (tile_px * 2**zoom) * math.cos(math.radians(lat_mid))
    z, voids = fill_voids(mosaic, mosaic < VOID_BELOW_M)
    aws = provenance.get("url_template", "").startswith(AWS_TERRAIN_TILES_URL)
    provenance = {
        "provider": "unknown",
        "format": "terrarium-png",
        "reader": f"Pillow {PIL.__version__}",
        "zoom": zoom,
        "tile_px": tile_px,
        "tiles": [f"{zoom}/{x}/{y}" for x, y in sorted(tiles)],
        "source_resolution_m": resolution,
        "licence": None,
        "attribution": None,
        **(AWS_TERRAIN_TILES if aws else {}),
        **provenance,
    }
    return Dem(z, to_pixel, voids, resolution, provenance)


def _covering_tiles(zooms, get: Callable, bounds, label: str):
    """(zoom, tile keys, what ``get(zoom, x, y)`` gave) at the finest of ``zooms`` with every tile over ``bounds``."""
    for zoom in sorted(zooms, reverse=True):
        needed = terrarium_tiles(bounds, zoom)
        found = [get(zoom, x, y) for x, y in needed]
        if all(f is not None for f in found):
            return zoom, needed, found
    raise SourceDataError("terrain_source", f"no zoom level in {label} has every tile covering the scene")


def _tile_files(paths, directory: str | None = None) -> dict[int, dict[tuple[int, int], Path]]:
    """``{zoom: {(x, y): path}}`` of terrarium PNGs named [prefix_]z_x_y.png, or z/x/y.png under ``directory``.

    Given files must be so named; other files under ``directory`` are skipped.
    """
    found: dict[int, dict[tuple[int, int], Path]] = {}
    for path in map(Path, paths):
        parts = path.relative_to(directory).with_suffix("").parts if directory else (path.stem,)
        match = TERRARIUM_NAME.search(path.name) if len(parts) == 1 else None
        if match:
            z, x, y = map(int, match.groups())
        elif len(parts) == 3 and all(p.isdigit() for p in parts):
            z, x, y = map(int, parts)
        elif directory:
            continue
        else:
            raise SourceDataError("terrain_source", f"{path}: a terrarium tile file is named z_x_y.png")
        found.setdefault(z, {})[(x, y)] = path
    return found


def _read_tile_files(found: dict[int, dict[tuple[int, int], Path]], bounds, label: str) -> Dem:
    """A mosaic of terrarium PNG files at the finest zoom covering ``bounds``."""
    zoom, needed, paths = _covering_tiles(found, lambda z, x, y: found[z].get((x, y)), bounds, label)
    tiles = {key: decode_terrarium(path.read_bytes(), str(path)) for key, path in zip(needed, paths)}
    return terrarium_dem(zoom, tiles, {"files": file_provenance(paths)})


def _read_pmtiles(path: str, bounds) -> Dem:
    """A mosaic of the terrarium tiles (PNG or WebP) of a PMTiles v3 archive at the finest zoom covering ``bounds``.

    The provider, attribution, name and description are the archive's own metadata.
    """
    from pmtiles.reader import MmapSource, Reader
    from pmtiles.tile import MagicNumberNotFound, SpecVersionUnsupported, TileType

    try:
        with open(path, "rb") as handle:
            reader = Reader(MmapSource(handle))
            header, metadata = reader.header(), reader.metadata()
            if header["tile_type"] not in (TileType.PNG, TileType.WEBP):
                raise SourceDataError(
                    "terrain_source", f"{path} holds {header['tile_type'].name} tiles, not PNG or WebP"
                )
            zooms = range(header["min_zoom"], header["max_zoom"] + 1)
            zoom, needed, blobs = _covering_tiles(zooms, reader.get, bounds, path)
    except SourceDataError:
        raise
    except (OSError, ValueError, EOFError, MagicNumberNotFound, SpecVersionUnsupported) as exc:
        raise SourceDataError("terrain_source", f"{path} is not a readable PMTiles v3 archive: {exc!r}") from exc
    tiles = {(x, y): decode_terrarium(blob, f"{path} tile {zoom}/{x}/{y}") for (x, y), blob in zip(needed, blobs)}
    attribution = metadata.get("attribution")
    return terrarium_dem(
        zoom,
        tiles,
        {
            "provider": metadata.get("name")
            or (re.sub(r"<[^>]*>", "", attribution).strip() if attribution else "unknown"),
            "format": f"terrarium-{header['tile_type'].name.lower()}-pmtiles",
            "attribution": attribution,
            "name": metadata.get("name"),
            "description": metadata.get("description"),
            "files": file_provenance([path]),
        },
    )


def _file_kind(path: str) -> str:
    """Which reader a file goes to, from its name."""
    name = Path(path).name.lower()
    if name.endswith(".pmtiles"):
        return "PMTiles"
    if name.endswith(".png"):
        return "terrarium PNG"
    return ".hgt" if ".hgt" in name else "GeoTIFF"


def read_dem(paths: tuple[str, ...], bounds: tuple[float, float, float, float]) -> Dem:
    """Elevation over ``bounds`` (lon/lat) from files of one kind.

    GeoTIFF, SRTM .hgt (or .hgt.zip), terrarium PNG tiles (or one directory of them), or one
    PMTiles archive of terrarium tiles.
    """
    if len(paths) == 1 and Path(paths[0]).is_dir():
        return _read_tile_files(_tile_files(Path(paths[0]).rglob("*.png"), paths[0]), bounds, paths[0])
    kinds = {_file_kind(p) for p in paths}
    if len(kinds) > 1:
        mixed = ", ".join(sorted(kinds))
        raise SourceDataError("terrain_source", f"elevation files of one scene must be of one kind, not {mixed}")
    kind = kinds.pop()
    if kind == "PMTiles":
        if len(paths) > 1:
            raise SourceDataError("terrain_source", "give one PMTiles archive, not several")
        return _read_pmtiles(paths[0], bounds)
    if kind == "terrarium PNG":
        return _read_tile_files(_tile_files(paths), bounds, ", ".join(paths))
    return _read_rasters(paths, bounds)
