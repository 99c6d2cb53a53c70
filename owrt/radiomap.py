"""Radio maps out: the raster in the scene's own CRS, GeoTIFF (COG), PNG and statistics.

Values are taken from Sionna's radio map as copies (never modified in place), averaged over
the two triangles of each measurement cell (area-weighted), and set to NaN where no path
arrived or the cell centre lies inside a building footprint.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
from pyproj import CRS, Transformer

import owrt
from owrt import measurement, rt
from owrt.frame import SceneFrame
from owrt.writer import replace_atomically

UNITS = {"path_gain": "dB", "rss": "dBm", "sinr": "dB"}
PERCENTILES = (5, 25, 50, 75, 95)


@dataclasses.dataclass
class Raster:
    """Bands (one per transmitter, then the strongest) x rows (south to north) x columns."""

    values_db: np.ndarray
    band_names: list[str]
    metric: str
    layout: measurement.SurfaceLayout
    frame: SceneFrame
    tags: dict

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


def scene_crs(frame: SceneFrame) -> CRS:
    """Orthographic on WGS84 at the centre: its easting/northing are the frame's east/north."""
    return CRS.from_proj4(
        f"+proj=ortho +lat_0={frame.latitude!r} +lon_0={frame.longitude!r} +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs"
    )


def raster(scene, radio_map, metric: str = "path_gain") -> Raster:
    """The radio map of ``scene`` as a :class:`Raster` of ``metric`` in dB (dBm for RSS)."""
    values = rt.radio_map_values(radio_map, metric)
    directory = rt.scene_path(scene)
    layout, mesh = measurement.load(directory, rt.surface_name(radio_map))
    area = np.linalg.norm(mesh.face_normals(), axis=1) / 2
    a0, a1 = area[0::2], area[1::2]
    per_cell = (values[:, 0::2] * a0 + values[:, 1::2] * a1) / (a0 + a1)
    bands = np.concatenate([per_cell, per_cell.max(axis=0, keepdims=True)])
    with np.errstate(divide="ignore", invalid="ignore"):
        db = 10 * np.log10(np.where(bands > 0, bands, np.nan)) + (30.0 if metric == "rss" else 0.0)
    db[:, layout.in_building] = np.nan
    cells = layout.cells
    txs = rt.transmitters(scene)
    info = rt.scene_info(scene)
    tags = {
        "metric": metric, "units": UNITS[metric], "scene_key": info["key"], "owrt_version": owrt.__version__,
        "transmitters": json.dumps(txs, sort_keys=True), **rt.radio_map_run(radio_map),
    }
    return Raster(db.reshape(len(bands), cells, cells).astype(np.float32), [t["name"] for t in txs] + ["strongest"],
                  metric, layout, rt.scene_frame(scene), tags)


def write_geotiff(scene, radio_map, path, metric: str = "path_gain", crs: str | None = None) -> Path:
    """A Cloud-Optimized GeoTIFF of the radio map: north-up float32, NaN nodata, one band per
    transmitter plus the strongest, in the scene CRS (or reprojected to ``crs``, e.g. "EPSG:4326").
    """
    import rasterio
    import rasterio.shutil
    from rasterio.io import MemoryFile
    from rasterio.transform import from_origin

    data = raster(scene, radio_map, metric)
    west, south, east, north = data.bounds_m
    cell = data.layout.cell_size_m
    array = data.values_db[:, ::-1, :]  # rows north to south
    source_crs = rasterio.crs.CRS.from_wkt(scene_crs(data.frame).to_wkt())
    transform = from_origin(west, north, cell, cell)
    if crs is not None:
        array, transform, source_crs = _reproject(array, transform, source_crs, data.bounds_m, crs)
    profile = {
        "driver": "GTiff", "width": array.shape[2], "height": array.shape[1], "count": array.shape[0],
        "dtype": "float32", "crs": source_crs, "transform": transform, "nodata": float("nan"),
    }

    def write(target: Path) -> None:
        with MemoryFile() as memory:
            with memory.open(**profile) as dataset:
                dataset.write(array)
                dataset.update_tags(**{k: str(v) for k, v in sorted(data.tags.items())})
                for band, name in enumerate(data.band_names, start=1):
                    dataset.set_band_description(band, name)
                    dataset.set_band_unit(band, data.units)
            with memory.open() as dataset:
                rasterio.shutil.copy(dataset, str(target), driver="COG", COMPRESS="DEFLATE", PREDICTOR="3", BLOCKSIZE=256)

    return replace_atomically(Path(path), write)


def _reproject(array, transform, source_crs, bounds_m, crs: str):
    import rasterio
    from rasterio.warp import Resampling, calculate_default_transform, reproject

    target = rasterio.crs.CRS.from_user_input(crs)
    new_transform, width, height = calculate_default_transform(
        source_crs, target, array.shape[2], array.shape[1], *bounds_m
    )
    out = np.full((array.shape[0], height, width), np.nan, dtype=np.float32)
    for band in range(array.shape[0]):
        reproject(array[band], out[band], src_transform=transform, src_crs=source_crs, src_nodata=np.nan,
                  dst_transform=new_transform, dst_crs=target, dst_nodata=np.nan, resampling=Resampling.nearest)
    return out, new_transform, target


def bounds_lonlat(scene, radio_map) -> tuple[float, float, float, float]:
    """(west, south, east, north) in degrees enclosing the raster."""
    data_layout, _ = measurement.load(rt.scene_path(scene), rt.surface_name(radio_map))
    grid = data_layout.grid()
    edge = grid.axis_m()
    frame = rt.scene_frame(scene)
    xs = np.concatenate([edge, np.full_like(edge, edge[-1]), edge, np.full_like(edge, edge[0])])
    ys = np.concatenate([np.full_like(edge, edge[0]), edge, np.full_like(edge, edge[-1]), edge])
    lon, lat, _ = frame.to_geographic(xs, ys)
    return float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())


def statistics(scene, radio_map, metric: str = "path_gain") -> dict:
    """Per band: covered fraction of the cells outside buildings, and percentiles in dB."""
    data = raster(scene, radio_map, metric)
    outside = ~data.layout.in_building
    result = {"metric": metric, "units": data.units, "cells_outside_buildings": int(outside.sum()), "bands": {}}
    for name, band in zip(data.band_names, data.values_db.reshape(len(data.band_names), -1)):
        covered = band[outside & np.isfinite(band)]
        entry = {"covered_fraction": float(covered.size / max(outside.sum(), 1))}
        if covered.size:
            entry.update({f"p{p}": float(v) for p, v in zip(PERCENTILES, np.percentile(covered, PERCENTILES))})
            entry.update({"median": float(np.median(covered)), "mean": float(covered.mean()),
                          "min": float(covered.min()), "max": float(covered.max())})
        result["bands"][name] = entry
    return result


def write_png(scene, radio_map, path, metric: str = "path_gain") -> Path:
    """A top-down picture of the strongest band over the building footprints, transmitters marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import shapely

    data = raster(scene, radio_map, metric)
    west, south, east, north = data.bounds_m
    fig, ax = plt.subplots(figsize=(7.5, 6.5), dpi=100)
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
    frequency = data.tags.get("frequency_hz")
    ax.set_title(f"{metric.replace('_', ' ')}, strongest transmitter" + (f", {frequency / 1e9:g} GHz" if frequency else ""))
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_xlim(west, east)
    ax.set_ylim(south, north)
    fig.tight_layout()
    result = replace_atomically(Path(path), lambda target: fig.savefig(target, format="png"))
    plt.close(fig)
    return result


def file_crs_transformer(path) -> Transformer:
    """A lon/lat -> file-CRS transformer for a written GeoTIFF (for checking georeferencing)."""
    import rasterio

    with rasterio.open(path) as dataset:
        return Transformer.from_crs("EPSG:4326", CRS.from_wkt(dataset.crs.to_wkt()), always_xy=True)
