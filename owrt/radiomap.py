"""Radio maps out: the raster in the scene's own CRS, GeoTIFF (COG), PNG and statistics.

Values are taken from the solve's snapshot (never Sionna's buffers in place), averaged over
the two triangles of each measurement cell (area-weighted), and set to NaN where the cell's
receiver point lies inside a building (and, with the line of sight sampled, where no path
arrived); with several ray lattices each value has its sigma (dB), and with the line of sight
exact its source (:data:`owrt.rt.SOURCES`).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.metadata
import json
from pathlib import Path

import numpy as np
from pyproj import CRS, Transformer

import owrt
from owrt import measurement, rt
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.writer import replace_atomically

UNITS = {"path_gain": "dB", "rss": "dBm", "sinr": "dB"}
# Covered: RSS at or above -120 dBm (a narrowband receiver's sensitivity; NR's and LTE's RSRP floor lies
# near -124 to -140 dBm per resource element), a path gain at or above -150 dB (-120 dBm from owrt's
# default 30 dBm), an SINR at or above -6 dB (the lowest NR modulation and coding scheme).
COVERAGE_THRESHOLDS = {"path_gain": -150.0, "rss": -120.0, "sinr": -6.0}
MAX_PIXELS_PER_CELL = 16  # reprojected: about 4 pixels a cell at any rotation; more means a torn or distorted square
PERCENTILES = (5, 25, 50, 75, 95)
RADIO_SOFTWARE = ("sionna-rt", "mitsuba", "drjit")
SOURCE_BAND, SOURCE_UNIT = "source", "source class"  # the band stating where each cell's value comes from
# its colours, code by code (owrt.rt.SOURCES; 0 unused): LOS + rays, LOS only, rays only, profile model, building
SOURCE_COLOURS = ("#000000", "#1b9e77", "#66a61e", "#7570b3", "#d95f02", "#666666")


@dataclasses.dataclass
class Raster:
    """Bands (one per transmitter, then the strongest) x rows (south to north) x columns.

    ``sigma_db`` holds, band for band, the uncertainty of each value in dB (ray-lattice noise:
    :func:`owrt.rt.radio_map_sigma` by the delta method), or None for a map of one lattice.
    ``sources`` holds, band for band, where each cell's value comes from (the codes of
    :data:`owrt.rt.SOURCES`; the strongest band: its transmitter's), or None where the line of sight was sampled.
    """

    values_db: np.ndarray
    band_names: list[str]
    metric: str
    layout: measurement.SurfaceLayout
    frame: SceneFrame
    tags: dict
    sigma_db: np.ndarray | None = None
    sources: np.ndarray | None = None

    @property
    def units(self) -> str:
        return UNITS[self.metric]

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(west, south, east, north) of the raster in the scene frame (= the file's CRS)."""
        grid = self.layout.grid()
        west = grid.origin_m
        east = grid.origin_m + grid.cells * grid.spacing_m
        return west, west, east, east


@functools.cache
def software_versions() -> dict:
    """owrt's and the ray tracer's versions: every one of them can change a radio map."""
    return {"owrt": owrt.__version__, **{name: importlib.metadata.version(name) for name in RADIO_SOFTWARE}}


def scene_crs(frame: SceneFrame) -> CRS:
    """Orthographic on WGS84 at the centre: its easting/northing are the frame's east/north."""
    return CRS.from_proj4(
        f"+proj=ortho +lat_0={frame.latitude!r} +lon_0={frame.longitude!r} +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    )


def raster(scene, radio_map, metric: str = "path_gain") -> Raster:
    """The radio map of ``scene`` as a :class:`Raster` of ``metric`` in dB (dBm for RSS).

    The standard error in dB is that of the path gain (for SINR: of the serving signal alone).
    """
    values = rt.radio_map_values(radio_map, metric)
    directory = rt.scene_path(scene)
    layout, mesh = measurement.load(directory, rt.surface_name(radio_map))
    area = np.linalg.norm(mesh.face_normals(), axis=1) / 2
    a0, a1 = area[0::2], area[1::2]

    def cell_mean(triangles: np.ndarray) -> np.ndarray:  # [band, triangle] -> [band, cell], area-weighted
        return (triangles[:, 0::2] * a0 + triangles[:, 1::2] * a1) / (a0 + a1)

    per_cell = cell_mean(values)
    best = np.argmax(per_cell, axis=0)[None]  # the strongest transmitter of each cell
    bands = np.concatenate([per_cell, per_cell.max(axis=0, keepdims=True)])
    with np.errstate(divide="ignore", invalid="ignore"):
        db = 10 * np.log10(np.where(bands > 0, bands, np.nan)) + (30.0 if metric == "rss" else 0.0)
    db[:, layout.in_building] = np.nan
    cells = layout.cells
    sigma, gain_sigma = None, rt.radio_map_sigma(radio_map)
    if gain_sigma is not None:
        cell_gain = cell_mean(rt.radio_map_values(radio_map, "path_gain"))
        cell_sigma = np.hypot(gain_sigma[:, 0::2] * a0, gain_sigma[:, 1::2] * a1) / (a0 + a1)
        with np.errstate(divide="ignore", invalid="ignore"):
            relative = np.where(cell_gain > 0, cell_sigma / cell_gain, np.nan)
        strongest = np.take_along_axis(relative, best, 0)
        sigma = 10 / np.log(10) * np.concatenate([relative, strongest])
        sigma[np.isnan(db)] = np.nan
        sigma = sigma.reshape(len(bands), cells, cells).astype(np.float32)
    sources = rt.radio_map_sources(radio_map)
    if sources is not None:
        strongest_source = np.take_along_axis(sources, best, 0)
        sources = np.concatenate([sources, strongest_source]).reshape(len(bands), cells, cells)
    txs = rt.map_transmitters(scene, radio_map)
    info = rt.scene_info(scene)
    tags = {
        "metric": metric,
        "units": UNITS[metric],
        "scene_key": info["key"],
        "owrt_version": owrt.__version__,
        "transmitters": json.dumps(txs, sort_keys=True),
        **rt.radio_map_run(radio_map),
    }
    return Raster(
        db.reshape(len(bands), cells, cells).astype(np.float32),
        [t["name"] for t in txs] + ["strongest"],
        metric,
        layout,
        rt.scene_frame(scene),
        tags,
        sigma,
        sources,
    )


def write_geotiff(
    scene, radio_map, path, metric: str = "path_gain", crs: str | None = None, tags: dict | None = None
) -> Path:
    """A Cloud-Optimized GeoTIFF of the radio map: north-up float32, NaN nodata, one band per
    transmitter plus the strongest, then (for a map of several lattices) the same bands' sigma in
    dB named "<band> sigma", then (with the line of sight exact) the strongest band's "source" (codes
    in the tag ``sources``: :data:`owrt.rt.SOURCES`), its own tags and ``tags``, in the scene CRS (or
    reprojected to ``crs``, e.g. "EPSG:4326", by nearest neighbour with every cell keeping at least
    one pixel: see :func:`_reproject`).
    """
    import rasterio
    from rasterio.transform import from_origin

    data = raster(scene, radio_map, metric)
    west, south, east, north = data.bounds_m
    cell = data.layout.cell_size_m
    names, units = data.band_names, [data.units] * len(data.band_names)
    array = data.values_db
    if data.sigma_db is not None:
        names, units = names + [f"{n} sigma" for n in names], units + ["dB"] * len(names)
        array = np.concatenate([array, data.sigma_db])
    tags = {**data.tags, **(tags or {})}
    if data.sources is not None:
        names, units = names + [SOURCE_BAND], units + [SOURCE_UNIT]
        array = np.concatenate([array, data.sources[-1:].astype(np.float32)])
        tags["sources"] = json.dumps({str(code): name for code, name in rt.SOURCES.items()})
    array = array[:, ::-1, :]  # rows north to south
    source_crs = rasterio.crs.CRS.from_wkt(scene_crs(data.frame).to_wkt())
    transform = from_origin(west, north, cell, cell)
    if crs is not None:
        array, transform, source_crs = _reproject(array, source_crs, transform, data.layout, crs)
    return write_cog(path, array, source_crs, transform, names, units, tags)


def write_cog(path, array: np.ndarray, crs, transform, names: list[str], units: list[str], tags: dict) -> Path:
    """``array`` (bands x rows north to south x columns) as a float32 Cloud-Optimized GeoTIFF, NaN
    nodata, each band with its name and unit, ``tags`` as strings; written atomically."""
    import rasterio
    import rasterio.shutil
    from rasterio.io import MemoryFile

    profile = {
        "driver": "GTiff",
        "width": array.shape[2],
        "height": array.shape[1],
        "count": array.shape[0],
        "dtype": "float32",
        "crs": rasterio.crs.CRS.from_user_input(crs),
        "transform": transform,
        "nodata": float("nan"),
    }

    def write(target: Path) -> None:
        with MemoryFile() as memory:
            with memory.open(**profile) as dataset:
                dataset.write(array.astype(np.float32, copy=False))
                dataset.update_tags(**{k: str(v) for k, v in sorted(tags.items())})
                for band, (name, unit) in enumerate(zip(names, units), start=1):
                    dataset.set_band_description(band, name)
                    dataset.set_band_unit(band, unit)
            with memory.open() as dataset:
                rasterio.shutil.copy(
                    dataset, str(target), driver="COG", COMPRESS="DEFLATE", PREDICTOR="3", BLOCKSIZE=256
                )

    return replace_atomically(Path(path), write)


def _reproject(array: np.ndarray, source_crs, transform, layout: measurement.SurfaceLayout, crs: str):
    """``array`` (bands x rows north to south, in ``source_crs`` at ``transform``) onto a north-up grid
    in ``crs`` by a GDAL warp (:class:`rasterio.vrt.WarpedVRT`) with nearest resampling.

    Each pixel copies the value of the cell its centre falls in (NaN outside the square). GDAL finds
    that cell through a piecewise-linear approximation of the transform; its error is held to 1e-4
    of a cell here (``tolerance``; gdalwarp's and :func:`rasterio.warp.reproject`'s fixed default,
    1/8 cell, gave the neighbouring cell's value to 6% of the pixels of a 5 km square in lon/lat), so
    only a pixel whose centre lies within that of a cell edge (0.004% of them on that square) may take
    the neighbour's value. ``tolerance=0`` (exact) crashes rasterio 1.4.4's WarpedVRT; 1e-6, as exact
    as pyproj on every case measured, makes the warp itself 5 times slower. The grid is chosen here, not by
    ``calculate_default_transform`` (about one pixel a cell: it left whole rows of cells without a
    pixel). Pixels are half the smallest extent of a cell along each axis of ``crs``: a square,
    however rotated, holds an axis-aligned square of half its bounding box, so every cell keeps a
    pixel centre. A square that does not map onto one such grid (across the antimeridian, or too
    distorted) is refused.
    """
    from rasterio.io import MemoryFile
    from rasterio.transform import from_origin
    from rasterio.vrt import WarpedVRT
    from rasterio.warp import Resampling

    tolerance = 1e-4  # GDAL's approximation error, in cells (source pixels)
    target = check_crs(crs)
    axis, n = layout.grid().axis_m(), layout.cells
    to_target = Transformer.from_crs(CRS.from_wkt(source_crs.to_wkt()), CRS.from_wkt(target.to_wkt()), always_xy=True)
    x, y = to_target.transform(*np.meshgrid(axis, axis))  # the cells' corners
    pixel_x, pixel_y = (np.ptp([a[:-1, :-1], a[:-1, 1:], a[1:, :-1], a[1:, 1:]], axis=0).min() / 2 for a in (x, y))
    west, north = x.min(), y.max()
    with np.errstate(divide="ignore", invalid="ignore"):
        width, height = np.ceil((x.max() - west) / pixel_x), np.ceil((north - y.min()) / pixel_y)
    if not np.isfinite(width * height) or width * height > MAX_PIXELS_PER_CELL * n * n:
        raise InvalidSpecError(
            "crs",
            f"the scene square does not map onto one north-up grid in {crs} (it crosses the antimeridian or "
            "an edge of that CRS, or is too distorted there); write the GeoTIFF in the scene CRS (crs=None)",
        )
    out_transform = from_origin(west, north, pixel_x, pixel_y)
    source_profile = {
        "driver": "GTiff",
        "count": array.shape[0],
        "height": array.shape[1],
        "width": array.shape[2],
        "dtype": "float32",
        "crs": source_crs,
        "transform": transform,
        "nodata": float("nan"),
    }
    with MemoryFile() as memory:
        with memory.open(**source_profile) as source:
            source.write(np.ascontiguousarray(array, dtype=np.float32))
        with (
            memory.open() as source,
            WarpedVRT(
                source,
                crs=target,
                transform=out_transform,
                width=int(width),
                height=int(height),
                resampling=Resampling.nearest,
                tolerance=tolerance,
                src_nodata=float("nan"),
                nodata=float("nan"),
            ) as warped,
        ):
            out = warped.read()
    return out.astype(np.float32, copy=False), out_transform, target


def bounds_lonlat(scene, radio_map) -> tuple[float, float, float, float]:
    """(west, south, east, north) in degrees enclosing the raster; across the antimeridian west > east (as a
    GeoJSON bbox)."""
    data_layout = measurement.load_layout(rt.scene_path(scene), rt.surface_name(radio_map))
    grid = data_layout.grid()
    edge = grid.axis_m()
    frame = rt.scene_frame(scene)
    xs = np.concatenate([edge, np.full_like(edge, edge[-1]), edge, np.full_like(edge, edge[0])])
    ys = np.concatenate([np.full_like(edge, edge[0]), edge, np.full_like(edge, edge[-1]), edge])
    lon, lat, _ = frame.to_geographic(xs, ys)
    lon = (lon - frame.longitude + 180) % 360 - 180  # from the centre: continuous across the antimeridian
    west, east = ((frame.longitude + a + 180) % 360 - 180 for a in (lon.min(), lon.max()))
    return float(west), float(lat.min()), float(east), float(lat.max())


def statistics(scene, radio_map, metric: str = "path_gain", coverage_threshold: float | None = None) -> dict:
    """Per band: the fractions of the cells outside buildings that have a value and that are covered
    (at or above ``coverage_threshold``, in the metric's unit; default :data:`COVERAGE_THRESHOLDS`),
    percentiles in dB over every valued cell (values below the threshold stay in the file) and, with the
    line of sight exact, the fraction of those cells each source answered (:data:`owrt.rt.SOURCES`)."""
    if coverage_threshold is None:
        coverage_threshold = COVERAGE_THRESHOLDS[metric]
    elif not np.isfinite(coverage_threshold):
        raise InvalidSpecError("coverage_threshold", f"must be a finite number, got {coverage_threshold!r}")
    data = raster(scene, radio_map, metric)
    outside = ~data.layout.in_building
    result = {
        "metric": metric,
        "units": data.units,
        "coverage_threshold": float(coverage_threshold),
        "line_of_sight": data.tags.get("line_of_sight", "sampled"),  # exact: computed per cell, not sampled
        "cells_outside_buildings": int(outside.sum()),
        "bands": {},
    }
    for k, (name, band) in enumerate(zip(data.band_names, data.values_db.reshape(len(data.band_names), -1))):
        valued = band[outside & np.isfinite(band)]
        entry = {
            "valued_fraction": float(valued.size / max(outside.sum(), 1)),
            "covered_fraction": float((valued >= coverage_threshold).sum() / max(outside.sum(), 1)),
        }
        if data.sources is not None:
            answered = data.sources[k].ravel()[outside]
            entry["sources"] = {
                source: float((answered == code).sum() / max(outside.sum(), 1))
                for code, source in rt.SOURCES.items()
                if code != rt.IN_A_BUILDING
            }
        if valued.size:
            entry.update({f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(valued, PERCENTILES))})
            entry.update(
                {
                    "median": float(np.median(valued)),
                    "mean": float(valued.mean()),
                    "min": float(valued.min()),
                    "max": float(valued.max()),
                }
            )
        result["bands"][name] = entry
    return result


def write_png(scene, radio_map, path, metric: str = "path_gain") -> Path:
    """A top-down picture of the strongest band over the building footprints, transmitters marked
    (750 x 650 pixels; matplotlib's backend and pyplot are left alone: :mod:`owrt.figures`)."""
    import shapely

    from owrt import figures

    data = raster(scene, radio_map, metric)
    west, south, east, north = data.bounds_m
    fig, ax = figures.map_figure()
    image = ax.imshow(data.values_db[-1], origin="lower", extent=(west, east, south, north), cmap="viridis")
    footprints = measurement.building_footprints(rt.scene_path(scene), data.frame)
    for polygon in shapely.get_parts(footprints):
        if polygon.geom_type == "Polygon":
            ax.plot(*polygon.exterior.xy, color="black", linewidth=0.4)
    for tx in json.loads(data.tags["transmitters"]):
        x, y, _ = tx["position_m"]
        ax.plot(x, y, marker="^", color="red", markersize=9, markeredgecolor="white")
        ax.annotate(tx["name"], (x, y), textcoords="offset points", xytext=(6, 6), color="red")
    fig.colorbar(image, ax=ax, label=f"{metric.replace('_', ' ')} [{data.units}]")
    frequency = data.tags.get("frequency_hz")  # one carrier, or a JSON list of several
    carriers = json.loads(frequency) if isinstance(frequency, str) else [frequency] if frequency else []
    ax.set_title(
        f"{metric.replace('_', ' ')}, strongest transmitter"
        + (f", {' / '.join(f'{f / 1e9:g}' for f in carriers)} GHz" if carriers else "")
    )
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_xlim(west, east)
    ax.set_ylim(south, north)
    fig.tight_layout()
    return figures.save_png(fig, path)


def export(
    scene,
    radio_map,
    geotiff,
    *,
    png=None,
    stats=None,
    metric: str = "path_gain",
    crs: str | None = None,
    tags: dict | None = None,
    coverage_threshold: float | None = None,
) -> dict:
    """Write the GeoTIFF (with ``tags``) and, where given, the PNG and the statistics JSON (coverage at
    ``coverage_threshold``), each atomically; returns the statistics. :func:`owrt.radio.run` writes
    every radio map with this."""
    figures = statistics(scene, radio_map, metric=metric, coverage_threshold=coverage_threshold)
    write_geotiff(scene, radio_map, geotiff, metric=metric, crs=crs, tags=tags)
    if png is not None:
        write_png(scene, radio_map, png, metric=metric)
    if stats is not None:
        replace_atomically(Path(stats), lambda target: target.write_text(json.dumps(figures, indent=2) + "\n"))
    return figures


def check_crs(crs: str):
    """The rasterio CRS of ``crs`` (e.g. "EPSG:4326"); one PROJ does not know is an :class:`InvalidSpecError`."""
    import rasterio
    from rasterio.errors import CRSError

    try:
        return rasterio.crs.CRS.from_user_input(crs)
    except CRSError as error:
        raise InvalidSpecError("crs", f"{crs!r} is not a CRS that PROJ knows: {error}") from None


def write_in_building(scene, radio_map, path) -> Path:
    """A COG of the cells whose receiver lies in a building (1) or not (0), on the radio map's grid."""
    from rasterio.transform import from_origin

    layout = measurement.load_layout(rt.scene_path(scene), rt.surface_name(radio_map))
    grid, n = layout.grid(), layout.cells
    indoor = layout.in_building.reshape(1, n, n)[:, ::-1].astype(np.float32)  # rows north to south
    north = grid.origin_m + n * grid.spacing_m
    transform = from_origin(grid.origin_m, north, grid.spacing_m, grid.spacing_m)
    crs = scene_crs(rt.scene_frame(scene)).to_wkt()
    return write_cog(path, indoor, crs, transform, ["in_building"], ["1 in a building, 0 not"], {})


def file_crs_transformer(path) -> Transformer:
    """A lon/lat -> file-CRS transformer for a written GeoTIFF (for checking georeferencing)."""
    import rasterio

    with rasterio.open(path) as dataset:
        return Transformer.from_crs("EPSG:4326", CRS.from_wkt(dataset.crs.to_wkt()), always_xy=True)
