"""What the map page costs: radio-map tiles cut from the GeoTIFF against shipping the whole map as one image.

Compiles Monaco at 1000 m, computes a radio map of 500 x 500 cells (4 m) with the worker's own job code,
then times ``service.maps.tile_png`` (the tile route's work) for every Web Mercator tile over the map
at zooms 14 to 19, and compares what a browser downloads for one 1200 x 800 view with the whole map
as one PNG (one pixel per cell, the same colours) and as the GeoTIFF. Writes docs/benchmarks/map-tiles.md.
Run: .venv/bin/python benchmarks/map_tiles.py
"""

from __future__ import annotations

import io
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
from engine import ROOT, jobs

SCENE = {
    "latitude": 43.7360,
    "longitude": 7.4190,
    "radius_m": 1000.0,
    "buildings": "monaco/monaco-latest.osm.pbf",
    "terrain_source": "monaco/N43E007.hgt.zip",
}
RADIO = {
    "transmitters": [{"latitude": 43.7365, "longitude": 7.4200, "height_agl": 30.0, "power_dbm": 40.0}],
    "frequency_hz": 3.5e9,
    "cell_size_m": 4.0,
    "rx_height_m": 1.5,
    "samples_per_tx": 10**6,
    "max_depth": 2,
    "metric": "rss",
    "diffraction": False,
    "lattices": 4,
    "seed": 1,
}
ZOOMS = range(14, 20)
VIEW_PX = (1200, 800)


def tiles_over(bounds, z: int) -> list[tuple[int, int]]:
    """The (x, y) of every zoom-z tile meeting the lon/lat bounds."""
    west, south, east, north = bounds
    n = 2**z

    def tile(lon, lat):
        y = (1 - math.asinh(math.tan(math.radians(lat))) / math.pi) / 2 * n
        return int((lon + 180) / 360 * n), int(y)

    (x0, y0), (x1, y1) = tile(west, north), tile(east, south)
    return [(x, y) for x in range(x0, x1 + 1) for y in range(y0, y1 + 1)]


def main() -> None:
    from PIL import Image

    with jobs() as run:
        from service import maps

        print("compiling Monaco 1000 m and solving a 500 x 500 radio map ...", file=sys.stderr)
        scene = run("scene", "s" * 20, SCENE)
        radio = run("radiomap", "r" * 20, {**RADIO, "scene_path": scene["path"]})
        tif = Path(radio["path"]) / "map.tif"
        started = time.perf_counter()
        raster = maps.read(tif)
        read_s = time.perf_counter() - started
        band = raster.band(None)
        rows = []
        for z in ZOOMS:
            timings, sizes = [], []
            for x, y in tiles_over(raster.bounds_lonlat, z):
                started = time.perf_counter()
                png = maps.tile_png(raster, band, z, x, y)
                timings.append(time.perf_counter() - started)
                sizes.append(len(png))
            # one view of VIEW_PX at this zoom over the map's centre shows at most this many tiles
            view_tiles = min(len(sizes), (VIEW_PX[0] // 256 + 2) * (VIEW_PX[1] // 256 + 2))
            ms = 1e3 * np.array(timings)
            rows.append(
                (
                    z,
                    len(sizes),
                    np.median(ms),
                    np.percentile(ms, 95),
                    ms.max(),
                    np.median(sizes) / 1024,
                    view_tiles * np.median(sizes) / 1024,
                )
            )
            print(f"z{z}: {len(sizes)} tiles, {rows[-1][2]:.1f} ms median, {rows[-1][3]:.1f} ms p95", file=sys.stderr)
        rgba = maps.colours(raster.values[band], raster.ranges[band])  # the tiles' colours, one pixel per cell
        whole = io.BytesIO()
        Image.fromarray(rgba, "RGBA").save(whole, format="PNG")
        whole_kib, tif_kib = len(whole.getvalue()) / 1024, tif.stat().st_size / 1024
        cells = rgba.shape[:2]
    lines = [
        "# Map tiles against one image",
        "",
        f"`benchmarks/map_tiles.py` on {platform.machine()}, Python {platform.python_version()}, one thread: Monaco "
        "1000 m, "
        f"an RSS map of {cells[0]} x {cells[1]} cells ({RADIO['cell_size_m']:g} m), {len(raster.values)} value "
        "bands and "
        f"their sigma. Reading the GeoTIFF into memory (once per file version): {read_s * 1e3:.0f} ms.",
        "",
        "| zoom | tiles over the map | ms per tile, median | p95 | max | KiB per tile, median | KiB for one 1200 x "
        "800 view |",
        "|---|---|---|---|---|---|---|",
        *[f"| {z} | {n} | {m:.1f} | {p:.1f} | {x:.1f} | {k:.1f} | {v:.0f} |" for z, n, m, p, x, k, v in rows],
        "",
        f"The whole map as one PNG (one pixel per cell, the same colours): {whole_kib:.0f} KiB; as the GeoTIFF "
        f"(float32, every band, DEFLATE): {tif_kib:.0f} KiB.",
        "",
    ]
    target = ROOT / "docs" / "benchmarks" / "map-tiles.md"
    target.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
