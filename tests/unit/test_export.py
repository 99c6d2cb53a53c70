"""The export off the ray tracer: the warp into another CRS on bands of cell numbers, and pictures that
leave matplotlib's global state alone."""

import json
import subprocess
import sys

import numpy as np
import pytest
import rasterio
from PIL import Image
from pyproj import Transformer
from rasterio.transform import from_origin

from owrt import radiomap
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.measurement import SurfaceLayout

# GDAL finds the cell through a linear approximation of the transform, its error held to 1e-4 cell in
# radiomap._reproject (checked at midpoints of the interpolated runs, hence the margin): a pixel centre this
# close to a cell edge may take the neighbouring cell
EDGE_CELLS = 1e-3


def warp_cell_numbers(latitude, longitude, radius_m, cell_m, crs):
    """The grid's cell numbers (row * cells + column, rows south to north) warped into ``crs``, and each
    pixel centre's exact position in the scene grid, in cells (pyproj)."""
    frame = SceneFrame(latitude, longitude, 0.0, radius_m)
    layout = SurfaceLayout(radius_m, cell_m, 1.5, np.zeros(0, bool))
    grid, n = layout.grid(), layout.cells
    numbers = np.arange(n * n, dtype=np.float32).reshape(1, n, n)[:, ::-1]  # rows north to south
    source = rasterio.crs.CRS.from_wkt(radiomap.scene_crs(frame).to_wkt())
    transform = from_origin(grid.origin_m, grid.origin_m + n * grid.spacing_m, grid.spacing_m, grid.spacing_m)
    out, out_transform, target = radiomap._reproject(numbers, source, transform, layout, crs)
    rows, columns = np.mgrid[0 : out.shape[1], 0 : out.shape[2]]
    x, y = out_transform * (columns.ravel() + 0.5, rows.ravel() + 0.5)
    east, north = Transformer.from_crs(target.to_wkt(), source.to_wkt(), always_xy=True).transform(x, y)
    position = [(a - grid.origin_m) / grid.spacing_m for a in (east, north)]
    return out[0].ravel(), position, n


@pytest.mark.parametrize(
    ("latitude", "longitude", "radius_m", "cell_m", "crs"),
    [
        (43.736, 7.419, 250.0, 5.0, "EPSG:4326"),  # Monaco as the integration tests export it
        (43.736, 7.419, 2500.0, 10.0, "EPSG:4326"),
        (60.17, 24.94, 5000.0, 10.0, "EPSG:4326"),  # 1000 cells a side: gdalwarp's default approximation showed
        (60.17, 24.94, 5000.0, 10.0, "EPSG:3857"),
        (60.17, 24.94, 5000.0, 10.0, "EPSG:32633"),  # UTM: cells turned 3.5 degrees (Helsinki is in zone 35)
        (78.2, 15.6, 3000.0, 10.0, "EPSG:3413"),  # polar stereographic at 45 W: cells turned 60 degrees
        (78.2, 15.6, 3000.0, 10.0, "EPSG:4326"),
    ],
)
def test_every_pixel_holds_the_cell_its_centre_falls_in_and_every_cell_keeps_a_pixel(
    latitude, longitude, radius_m, cell_m, crs
):
    values, (u, v), n = warp_cell_numbers(latitude, longitude, radius_m, cell_m, crs)
    assert 4.0 <= values.size / n**2 < 4.2  # pixels of half a cell's extent, whatever the rotation
    assert np.array_equal(np.unique(values[np.isfinite(values)]), np.arange(n * n))  # every cell kept
    held = np.isfinite(values)
    # the cell a pixel centre falls in (pyproj), NaN outside the square ...
    column, row = np.floor(u), np.floor(v)
    inside = (0 <= column) & (column < n) & (0 <= row) & (row < n)
    expected = np.where(inside, row * n + column, np.nan)
    exact = (values == expected) | (np.isnan(values) & np.isnan(expected))
    # ... exactly, but for a centre within EDGE_CELLS of a cell edge (there, a side of the square: either)
    near_edge = np.minimum(np.abs(u - np.round(u)), np.abs(v - np.round(v))) < EDGE_CELLS
    assert (exact | near_edge).all(), f"{(~exact & ~near_edge).sum()} pixels hold another cell than their centre's"
    # and then the neighbour across that edge: a cell the centre lies within EDGE_CELLS of
    row, column = np.divmod(values[held].astype(int), n)
    assert (np.abs(u[held] - (column + 0.5)) <= 0.5 + EDGE_CELLS).all()
    assert (np.abs(v[held] - (row + 0.5)) <= 0.5 + EDGE_CELLS).all()


def test_a_square_across_the_antimeridian_is_refused_before_any_warp():
    frame = SceneFrame(-16.8, 179.999, 0.0, 200.0)
    layout = SurfaceLayout(200.0, 10.0, 1.5, np.zeros(0, bool))
    source = rasterio.crs.CRS.from_wkt(radiomap.scene_crs(frame).to_wkt())
    grid = np.zeros((1, 40, 40), np.float32), source, from_origin(-200, 200, 10, 10), layout
    with pytest.raises(InvalidSpecError) as caught:
        radiomap._reproject(*grid, "EPSG:4326")
    assert caught.value.field == "crs" and "antimeridian" in str(caught.value)
    with pytest.raises(InvalidSpecError, match="not a CRS that PROJ knows"):
        radiomap._reproject(*grid, "EPSG:1")


PICTURES = """
import json, sys
from pathlib import Path

import matplotlib

matplotlib.use("svg")  # a notebook's or a user's choice
import numpy as np

from owrt import plan
from owrt.plan.pictures import write_pictures

made = plan.make_plan(json.loads(sys.argv[2]), frequency_hz=3.5e9, site_radius_m=250.0)
n = made.grid().cells
rng = np.random.default_rng(1)
rss, server, sinr = rng.uniform(-110, -50, (n, n)), rng.integers(0, 3, (n, n)), rng.uniform(-10, 30, (n, n))
bands = np.stack([rss, server, sinr, np.ones((n, n))])  # as combine makes them: rss, server, sinr, covered
write_pictures(made, bands, Path(sys.argv[1]), 3)
print(json.dumps({"pyplot": "matplotlib.pyplot" in sys.modules, "backend": matplotlib.get_backend()}))
"""


def test_plan_pictures_leave_the_backend_alone_and_never_import_pyplot(tmp_path):
    site = {
        "name": "S1",
        "latitude": 43.736,
        "longitude": 7.419,
        "height_agl": 25.0,
        "sectors": [{"azimuth_deg": a} for a in (0, 120, 240)],
    }
    done = subprocess.run(
        [sys.executable, "-c", PICTURES, str(tmp_path), json.dumps([site])], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout.splitlines()[-1]) == {"pyplot": False, "backend": "svg"}
    for name in ("best_server.png", "sinr.png"):
        with Image.open(tmp_path / name) as image:
            assert image.format == "PNG" and image.size == (750, 650)
            pixels = np.asarray(image.convert("RGB"))
        assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 20  # drawn, not a blank canvas
