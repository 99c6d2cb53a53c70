"""The map page's tile geometry against pyproj's Web Mercator, and the scene square against the frame."""

import numpy as np
import pytest
from pyproj import Transformer

from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from service import maps

MERCATOR_HALF_WIDTH_M = 20037508.342789244  # EPSG:3857's x at 180 degrees


@pytest.mark.parametrize("z, x, y", [(0, 0, 0), (5, 16, 11), (17, 68773, 47807), (22, 2201096, 1529840)])
def test_tile_pixel_centres_are_web_mercator(z, x, y):
    lon, lat = maps.tile_lonlat(z, x, y)
    size = 2 * MERCATOR_HALF_WIDTH_M / 2**z
    centres = (np.arange(maps.TILE_PX) + 0.5) * size / maps.TILE_PX
    east, north = np.meshgrid(-MERCATOR_HALF_WIDTH_M + x * size + centres, MERCATOR_HALF_WIDTH_M - y * size - centres)
    want_lon, want_lat = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True).transform(east, north)
    assert np.abs(lon - want_lon).max() < 1e-9 and np.abs(lat - want_lat).max() < 1e-9


def test_tiles_outside_the_zoom_are_refused_by_field():
    for (z, x, y), field in (((25, 0, 0), "z"), ((3, 8, 0), "x"), ((3, 0, -1), "y")):
        with pytest.raises(InvalidSpecError) as raised:
            maps.tile_lonlat(z, x, y)
        assert raised.value.field == field


def test_scene_square_follows_the_frame():
    frame = SceneFrame(latitude=60.17, longitude=24.94, height_m=10.0, radius_m=1000.0)
    ring = np.array(maps.square_lonlat(frame))
    assert ring.shape == (4 * (maps.EDGE_POINTS - 1) + 1, 2) and (ring[0] == ring[-1]).all()
    east, north, _ = frame.to_local(ring[:, 0], ring[:, 1])
    # every point on the square's outline, and all four sides walked; read back on the ellipsoid rather
    # than on the frame's plane (a map outline has no height), each point is within 2 mm of it at 1 km
    assert np.abs(np.maximum(np.abs(east), np.abs(north)) - 1000.0).max() < 2e-3
    assert {(round(a), round(b)) for a, b in zip(east, north)} >= {
        (-1000, -1000),
        (1000, -1000),
        (1000, 1000),
        (-1000, 1000),
    }


def test_colour_table_runs_through_the_legend_stops():
    stops = [[int(c[i : i + 2], 16) for i in (1, 3, 5)] for c in maps.COLORMAP]
    assert maps.LUT.shape == (256, 3)
    assert maps.LUT[0].tolist() == stops[0] and maps.LUT[-1].tolist() == stops[-1]
    assert maps.LUT[128].tolist() == pytest.approx(stops[4], abs=3)  # the middle stop, at the legend's middle label


def test_tiles_are_the_cells_each_pixel_centre_falls_in(tmp_path):
    """A tile's pixels against pyproj at every pixel centre, on a GeoTIFF in a scene CRS at 60 degrees north."""
    import io
    import math

    import rasterio
    from PIL import Image
    from rasterio.transform import from_origin

    from owrt.radiomap import scene_crs

    frame = SceneFrame(latitude=60.17, longitude=24.94, height_m=0.0, radius_m=250.0)
    values = np.random.default_rng(1).uniform(-120, -40, (100, 100)).astype(np.float32)
    values[::7, ::3] = np.nan
    path = tmp_path / "map.tif"
    with rasterio.open(
        path,
        "w",
        driver="GTiff",
        width=100,
        height=100,
        count=1,
        dtype="float32",
        nodata=float("nan"),
        crs=rasterio.crs.CRS.from_wkt(scene_crs(frame).to_wkt()),
        transform=from_origin(-250, 250, 5, 5),
    ) as out:
        out.write(values, 1)
        out.set_band_description(1, "strongest")
        out.set_band_unit(1, "dBm")
    raster = maps.read(path)
    assert raster.ranges["strongest"] == (-120.0, -40.0)
    for z in range(12, 20):
        n = 2**z
        x = int((frame.longitude + 180) / 360 * n)
        y = int((1 - math.asinh(math.tan(math.radians(frame.latitude))) / math.pi) / 2 * n)
        shown = np.asarray(Image.open(io.BytesIO(maps.tile_png(raster, "strongest", z, x, y))))
        exact = maps.colours(raster.lookup("strongest", *maps.tile_lonlat(z, x, y)), raster.ranges["strongest"])
        differ = np.any(shown != exact, axis=2)
        # only a pixel centre within the interpolation's tolerance of a cell border may show the neighbour
        column, row = raster.place(*maps.tile_lonlat(z, x, y))
        fast_column, fast_row = maps.tile_place(raster, z, x, y)
        assert np.hypot(fast_column - column, fast_row - row).max() * raster.cell_m <= 1e-3, z  # within 1 mm of pyproj
        if z >= 14:  # and interpolated there, not pyproj at every pixel (which would be exact)
            assert not np.array_equal(fast_column, column), z
        to_border_m = np.minimum(np.abs(column - np.round(column)), np.abs(row - np.round(row))) * raster.cell_m
        assert np.all(to_border_m[differ] <= 1e-3) and differ.mean() < 1e-3, z  # 1 mm
        covered = (np.abs(column - 50) < 50) & (np.abs(row - 50) < 50)
        assert (shown[..., 3] > 0).sum() > 0.8 * covered.sum() * (
            1 - 1 / 21
        )  # the map's pixels are drawn (1 in 21 cells NaN)
    far = np.asarray(Image.open(io.BytesIO(maps.tile_png(raster, "strongest", 12, 0, 0))))
    assert not far.any()
    # a point lookup is the cell rasterio names for it
    with rasterio.open(path) as dataset:
        for east, north in ((-247.5, 3.0), (101.0, -249.0), (0.1, 0.1)):
            lon, lat, _ = frame.to_geographic(east, north)
            row, column = dataset.index(
                *Transformer.from_crs("EPSG:4326", scene_crs(frame), always_xy=True).transform(lon, lat)
            )
            assert np.array_equal(raster.lookup("strongest", lon, lat), values[row, column], equal_nan=True)
    assert np.isnan(raster.lookup("strongest", 24.0, 60.0))  # off the map


def test_a_plans_categorical_bands_take_a_colour_per_value():
    from owrt import plan

    servers = np.array([[0.0, 21.0], [np.nan, 3.0]])
    palette = maps._palette(plan.SERVER_UNIT, servers)
    assert len(palette) == 22 and palette[21] == maps.SECTOR_COLOURS[1]  # 22 sectors, tab20 cycled
    rgba = maps.category_colours(servers, palette)
    assert rgba[0, 1, :3].tolist() == maps._rgb(maps.SECTOR_COLOURS[1]) and rgba[1, 0, 3] == 0  # no value: clear
    covered = maps.category_colours(np.array([0.0, 1.0]), maps._palette(plan.COVERED_UNIT, np.array([0.0, 1.0])))
    assert [c[:3].tolist() for c in covered] == [maps._rgb(c) for c in maps.COVERED_COLOURS]
    assert maps._palette("dBm", servers) is None
