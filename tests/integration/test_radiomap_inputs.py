"""Radio map inputs that used to fail silently: lon/lat export, the antimeridian, cell sizes that do
not divide the square, receivers on the ground, and the building mask above the roofs."""

import json

import numpy as np
import pytest
import rasterio
import shapely
from pyproj import Transformer

from owrt import measurement, radiomap, rt
from owrt.compile import compile_scene
from owrt.errors import InvalidSpecError
from owrt.geometry.footprints import to_local
from owrt.geometry.grid import Grid
from owrt.spec import make_spec

CELL_M = 5.0
C = 299_792_458.0
SIDECAR_KEYS = {
    "layout",
    "rows",
    "columns",
    "cell_size_m",
    "origin_m",
    "radius_m",
    "height_agl_m",
    "triangles",
    "in_building_cell_count",
    "in_building_cell_runs",
}


def bare_scene(tmp_path, latitude, longitude, radius_m, terrain="flat"):
    spec = make_spec(latitude, longitude, radius_m, buildings="none", surfaces="none", terrain=terrain)
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", latitude=latitude, longitude=longitude, height_agl=20.0)
    return scene


def solve(scene, cell_size, height=1.5, samples=2 * 10**5, max_depth=2):
    return rt.compute_radio_map(
        scene,
        frequency_hz=3.5e9,
        cell_size_m=cell_size,
        rx_height_m=height,
        samples_per_tx=samples,
        max_depth=max_depth,
        seed=3,
        diffraction=False,
    )


def two_ray_db(east, north, tx_z, rx_z, frequency_hz=3.5e9):
    """Incoherent two-ray over ITU-R P.2040 medium dry ground (eta' = 15 f^-0.1, sigma = 0.035 f^1.63), V pol."""
    f_ghz = frequency_hz / 1e9
    epsilon = 15.0 * f_ghz**-0.1 - 1j * 0.035 * f_ghz**1.63 / (2 * np.pi * frequency_hz * 8.854187817e-12)
    horizontal = np.hypot(east, north)
    d1, d2 = np.hypot(horizontal, tx_z - rx_z), np.hypot(horizontal, tx_z + rx_z)
    s = (tx_z + rx_z) / d2
    root = np.sqrt(epsilon - (1 - s**2))
    gamma = (epsilon * s - root) / (epsilon * s + root)
    return 10 * np.log10((C / frequency_hz / (4 * np.pi)) ** 2 * (1 / d1**2 + np.abs(gamma) ** 2 / d2**2))


def assert_every_cell_kept(path, data):
    """Each pixel holds the value of the cell its centre maps back into (pyproj, scene CRS), NaN
    outside the square, but for a centre within 1e-3 cell of a cell edge (GDAL's approximate transform,
    its error held to 1e-4 cell by radiomap._reproject), which may hold the neighbour's across it;
    every cell has at least one pixel. Returns the cells with a value."""
    grid = data.layout.grid()
    n = grid.cells
    with rasterio.open(path) as dataset:
        read = dataset.read(list(range(1, len(data.band_names) + 1))).reshape(len(data.band_names), -1)
        rows, cols = np.mgrid[0 : dataset.height, 0 : dataset.width]
        x, y = dataset.xy(rows.ravel(), cols.ravel())
        to_scene = Transformer.from_crs(dataset.crs.to_wkt(), radiomap.scene_crs(data.frame), always_xy=True)
    east, north = to_scene.transform(np.asarray(x), np.asarray(y))
    u, v = ((a - grid.origin_m) / grid.spacing_m for a in (east, north))  # in cells

    def values_of(shift_u: float, shift_v: float) -> np.ndarray:
        col, row = np.floor(u + shift_u).astype(int), np.floor(v + shift_v).astype(int)
        inside = (0 <= row) & (row < n) & (0 <= col) & (col < n)
        expected = np.full_like(read, np.nan)
        expected[:, inside] = data.values_db[:, row[inside], col[inside]]
        return expected

    def same(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return ((a == b) | (np.isnan(a) & np.isnan(b))).all(axis=0)

    near = 1e-3
    exact = same(read, values_of(0.0, 0.0))
    near_edge = np.minimum(np.abs(u - np.round(u)), np.abs(v - np.round(v))) < near
    assert (exact | near_edge).all(), f"{(~exact & ~near_edge).sum()} pixels hold another cell than their centre's"
    matched = exact.copy()
    for shift_u in (0.0, -near, near):
        for shift_v in (0.0, -near, near):
            matched |= same(read, values_of(shift_u, shift_v))
    assert matched.all(), f"{(~matched).sum()} pixels hold no cell within 1e-3 cell of their centre"
    # a cell is surely kept by a pixel whose centre maps into it at least 1e-3 cell from its sides (such a
    # pixel holds that cell exactly)
    col, row = np.floor(u).astype(int), np.floor(v).astype(int)
    sure = (0 <= row) & (row < n) & (0 <= col) & (col < n) & ~near_edge
    kept = np.zeros((n, n), dtype=bool)
    kept[row[sure], col[sure]] = True
    valued = np.isfinite(data.values_db[-1]) & ~data.layout.in_building.reshape(n, n)
    assert kept[valued].all(), f"{(valued & ~kept).sum()} of {valued.sum()} cells with a value have no pixel"
    assert kept.all()
    return valued.sum()


@pytest.fixture(scope="module")
def monaco(monaco_bounded_dir):
    scene = rt.load_scene(monaco_bounded_dir)
    rt.add_transmitter(scene, "tx", latitude=43.7365, longitude=7.4200, height_agl=20.0)
    return scene


def test_wgs84_export_keeps_every_cell(monaco, tmp_path):
    # calculate_default_transform chose 4.1 x 6.8 m pixels for these 5 m cells: 17 of 100 rows had no pixel
    radio_map = solve(monaco, CELL_M)
    data = radiomap.raster(monaco, radio_map)
    path = radiomap.write_geotiff(monaco, radio_map, tmp_path / "map4326.tif", crs="EPSG:4326")
    assert assert_every_cell_kept(path, data) > 2500
    with rasterio.open(path) as dataset:
        assert dataset.crs.to_epsg() == 4326 and dataset.transform.e < 0
        assert 4.0 <= dataset.width * dataset.height / data.layout.cells**2 < 4.2  # half a cell a pixel


def test_antimeridian_export_is_refused_in_lonlat_and_works_in_the_scene_crs(tmp_path):
    scene = bare_scene(tmp_path, -16.8, 179.999, 200.0)  # Taveuni, Fiji: the square crosses 180 degrees
    radio_map = solve(scene, 10.0)
    west, _, east, _ = radiomap.bounds_lonlat(scene, radio_map)
    assert 179.99 < west < 180.0 and -180.0 < east < -179.99  # a bbox across the antimeridian: west > east
    with pytest.raises(InvalidSpecError) as caught:
        radiomap.write_geotiff(scene, radio_map, tmp_path / "map4326.tif", crs="EPSG:4326")
    assert caught.value.field == "crs" and "antimeridian" in str(caught.value) and "scene CRS" in str(caught.value)
    assert not (tmp_path / "map4326.tif").exists()
    data = radiomap.raster(scene, radio_map)
    native = radiomap.write_geotiff(scene, radio_map, tmp_path / "map.tif")
    with rasterio.open(native) as dataset:
        assert dataset.bounds == (-200.0, -200.0, 200.0, 200.0)
        assert np.array_equal(dataset.read([1, 2]), data.values_db[:, ::-1, :], equal_nan=True)
    utm = radiomap.write_geotiff(scene, radio_map, tmp_path / "map32760.tif", crs="EPSG:32760")  # UTM 60S: continuous
    assert assert_every_cell_kept(utm, data) > 0.95 * data.layout.cells**2


def test_cell_size_must_divide_the_side():
    with pytest.raises(InvalidSpecError) as caught:
        measurement.validate(250.0, 300.0, 1.5)  # was silently ceil(500 / 300) = 2 cells, 100 m past the scene
    assert caught.value.field == "cell_size_m" and "500 m (1 cells) or 250 m (2 cells)" in str(caught.value)
    with pytest.raises(InvalidSpecError) as caught:
        measurement.validate(250.0, 0.3, 1.5)
    assert "0.300120048 m (1666 cells) or 0.299940012 m (1667 cells)" in str(caught.value)
    for cell, cells in (
        (0.300120048, 1666),
        (0.299940012, 1667),
        (2.0, 250),
        (500 / 1501, 1501),
        (0.333333333333, 1500),
        (500.0, 1),
    ):
        snapped, _ = measurement.validate(250.0, cell, 1.5)
        grid = Grid.covering(250.0, snapped)
        assert grid.cells == cells and grid.axis_m()[-1] == pytest.approx(250.0, abs=1e-9)


def test_a_cell_size_that_divides_the_side_gives_a_raster_on_the_square(tmp_path):
    scene = bare_scene(tmp_path, 43.736, 7.419, 100.0)
    with pytest.raises(InvalidSpecError) as caught:
        solve(scene, 30.0)
    assert caught.value.field == "cell_size_m"
    radio_map = solve(scene, 200 / 7)
    with rasterio.open(radiomap.write_geotiff(scene, radio_map, tmp_path / "map.tif")) as dataset:
        assert (dataset.width, dataset.height) == (7, 7)
        assert dataset.bounds == pytest.approx((-100.0, -100.0, 100.0, 100.0), abs=1e-9)


def test_receiver_height_floor_matches_two_ray_on_flat_ground(tmp_path):
    scene = bare_scene(tmp_path, 43.736, 7.419, 250.0)
    with pytest.raises(InvalidSpecError) as caught:
        solve(scene, CELL_M, height=0.0)  # was accepted, and 5 dB below two-ray
    assert caught.value.field == "rx_height_m" and "(0, 1000]" in str(caught.value)
    # 2 x Mitsuba's ray offset at 250 m = 4.5 cm: 1 cm measured 0.74 dB below two-ray (median), 3 cm 0.005 dB
    with pytest.raises(InvalidSpecError) as caught:
        solve(scene, CELL_M, height=0.01)
    assert caught.value.field == "rx_height_m" and "[0.05, 1000]" in str(caught.value)
    data = radiomap.raster(scene, solve(scene, CELL_M, height=0.05, samples=10**7, max_depth=3))
    error = data.values_db[0].ravel() - two_ray_db(*data.layout.grid().cell_centres(), 20.0, 0.05)
    assert np.isfinite(error).all() and abs(np.median(error)) < 0.05, np.median(error)


def test_receiver_height_floor_follows_the_monaco_ground(monaco, monaco_bounded_dir):
    with pytest.raises(InvalidSpecError) as caught:
        rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=0.05)
    assert caught.value.field == "rx_height_m"
    lowest = float(str(caught.value).split("[")[1].split(",")[0])
    assert 0.05 < lowest < 0.5  # measured 0.14 m: the ground rises above the vertices' plane between them
    rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=lowest)
    with pytest.raises(InvalidSpecError):
        rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=lowest - 0.01)
    name = measurement.SurfaceLayout(250.0, CELL_M, lowest, np.zeros(0, bool)).name
    layout, mesh = measurement.load(monaco_bounded_dir, name)
    z = mesh.vertices[:, 2].reshape(layout.cells + 1, layout.cells + 1)
    centre_surface = ((z[:-1, :-1] + z[1:, 1:]) / 2).ravel()  # the triangles' shared diagonal
    ground = rt.terrain_elevation(monaco, *layout.grid().cell_centres())
    outside = ~layout.in_building
    at_lowest = (ground > centre_surface)[outside].mean()
    at_5cm = (ground > centre_surface - lowest + 0.05)[outside].mean()
    assert at_lowest <= 0.01 < at_5cm, (at_lowest, at_5cm)  # receivers underground: measured 0.9% and 2.5%


def test_surfaces_are_published_once_under_exact_names(monaco, monaco_bounded_dir):
    """Heights 1.5 and 1.5000001 m are two surfaces (``:g`` had made them one); a surface is
    published once, as a directory, and read back after that (never rewritten)."""
    names = []
    for height in (1.5, 1.5000001):
        surface = rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=height)
        names.append(surface.id().removeprefix(rt.MEASUREMENT_PREFIX))
    assert names[0] != names[1]
    published = measurement.surface_directory(monaco_bounded_dir, names[0])
    before = {p.name: p.stat().st_ino for p in published.iterdir()}
    assert sorted(before) == [measurement.LAYOUT_FILE, measurement.SURFACE_FILE]
    again = rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=1.5)
    assert {p.name: p.stat().st_ino for p in published.iterdir()} == before
    assert np.array_equal(
        np.asarray(again.vertex_positions_buffer()),
        measurement.load(monaco_bounded_dir, names[0])[1].vertices.astype(np.float32).ravel(),
    )
    assert not [p for p in published.parent.iterdir() if p.name.startswith(".tmp-")]  # no temporary left


def test_building_mask_follows_the_receiver_height(monaco, monaco_bounded_dir):
    frame = rt.scene_frame(monaco)
    features = json.loads((monaco_bounded_dir / "buildings.geojson").read_text())["features"]
    grid = Grid.covering(250.0, CELL_M)
    east, north = grid.cell_centres()
    ground = rt.terrain_elevation(monaco, east, north)
    footprints = [to_local(shapely.geometry.shape(f["geometry"]), frame) for f in features]
    in_footprint = [shapely.contains_xy(f, east, north) for f in footprints]

    def mask(height):
        rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=height)
        name = measurement.SurfaceLayout(250.0, CELL_M, height, np.zeros(0, bool)).name
        data = json.loads((measurement.surface_directory(monaco_bounded_dir, name) / "layout.json").read_text())
        assert set(data) == SIDECAR_KEYS
        return measurement.SurfaceLayout.from_sidecar(data).in_building

    footprint_mask = np.any(in_footprint, axis=0)
    at_1p5 = mask(1.5)
    assert not (at_1p5 & ~footprint_mask).any()
    assert (footprint_mask & ~at_1p5).sum() <= 0.01 * footprint_mask.sum()  # measured: identical (3185 cells)
    tallest = max(f["properties"]["top_z_m"] for f in features) - ground.min()
    assert not mask(tallest + 1.0).any()
    expected = np.zeros_like(footprint_mask)
    for feature, inside in zip(features, in_footprint):
        props = feature["properties"]
        expected |= inside & (props["base_z_m"] < ground + 10.0) & (ground + 10.0 < props["top_z_m"])
    at_10 = mask(10.0)
    assert np.array_equal(at_10, expected)
    assert 0 < at_10.sum() < 0.5 * footprint_mask.sum()  # measured 509 of 3185: most roofs are lower than 10 m


@pytest.mark.parametrize("frequency_hz", [300e9, 10e6])
def test_a_frequency_outside_a_material_range_is_refused(monaco, frequency_hz):
    # concrete (walls, pavement) is modelled for 1-100 GHz in ITU-R P.2040, wet ground (water) for 1-10 GHz
    with pytest.raises(InvalidSpecError) as caught:
        rt.compute_radio_map(monaco, frequency_hz=frequency_hz, cell_size_m=10.0)
    assert caught.value.field == "frequency_hz" and "itu_" in str(caught.value)
    ranges = rt.frequency_ranges_ghz(["itu_concrete", "itu_wet_ground", "not_itu"])
    assert set(ranges) == {"itu_concrete", "itu_wet_ground"} and [1.0, 100.0] in ranges["itu_concrete"]


def test_the_former_keyword_names_still_work_with_a_warning(monaco):
    with pytest.warns(DeprecationWarning, match="cell_size= is deprecated: use cell_size_m="):
        old = rt.measurement_surface(monaco, cell_size=CELL_M, height=1.5)
    assert old.id() == rt.measurement_surface(monaco, cell_size_m=CELL_M, rx_height_m=1.5).id()
    with pytest.raises(TypeError, match="unexpected keyword"):
        rt.measurement_surface(monaco, cell_size_m=CELL_M, cell_sizes=CELL_M)
