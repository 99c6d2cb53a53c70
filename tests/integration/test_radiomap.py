"""Monaco radio maps: the measurement surface, GeoTIFF read back by rasterio and by Debian's GDAL, georeferencing."""

import json
import subprocess
import sys

import numpy as np
import pytest
import rasterio
from PIL import Image

from owrt import radiomap, rt
from owrt.errors import InvalidSpecError
from owrt.measurement import SurfaceLayout
from owrt.writer import read_ply
from tests.integration.helpers import buildings

CELL_M = 10.0


@pytest.fixture(scope="module")
def solved(monaco_bounded_dir):
    scene = rt.load_scene(monaco_bounded_dir)
    rt.add_transmitter(scene, "north", latitude=43.7370, longitude=7.4190, height_agl=25.0, power_dbm=30.0)
    rt.add_transmitter(scene, "south", latitude=43.7345, longitude=7.4180, height_agl=15.0, power_dbm=40.0)
    radio_map = rt.compute_radio_map(
        scene, frequency_hz=3.5e9, cell_size_m=CELL_M, rx_height_m=1.5, samples_per_tx=2 * 10**6, max_depth=3, seed=11
    )
    return scene, radio_map


def test_measurement_surface_follows_the_terrain(monaco_bounded_dir, solved):
    scene, _ = solved
    surface = monaco_bounded_dir / "measurement" / "surface_c10p0m_h1p5m"  # the exact floats: 10.0 m, 1.5 m
    data = json.loads((surface / "layout.json").read_text())
    mesh = read_ply(surface / "surface.ply")
    assert data["rows"] == data["columns"] == 50 and len(mesh.faces) == 2 * 50 * 50 == data["triangles"]
    assert "rows run south to north" in data["layout"]
    ground = rt.terrain_elevation(
        scene, np.clip(mesh.vertices[:, 0], -250, 250), np.clip(mesh.vertices[:, 1], -250, 250)
    )
    assert np.allclose(mesh.vertices[:, 2] - ground, 1.5, atol=1e-3)
    # cell k owns triangles 2k and 2k + 1: both centroids lie in the k-th square, counted south-west first
    k = 50 * 7 + 3  # row 7, column 3
    for face in (2 * k, 2 * k + 1):
        x, y = mesh.vertices[mesh.faces[face]][:, :2].mean(axis=0)
        assert (int((x + 250) // CELL_M), int((y + 250) // CELL_M)) == (3, 7)
    layout = SurfaceLayout.from_sidecar(data)
    assert 0.2 < layout.in_building.mean() < 0.7  # La Condamine is dense
    assert data["in_building_cell_count"] == layout.in_building.sum()


def test_geotiff_reads_back_identically_with_rasterio_and_gdal(solved, tmp_path):
    scene, radio_map = solved
    path = radiomap.write_geotiff(scene, radio_map, tmp_path / "map.tif")
    data = radiomap.raster(scene, radio_map)
    with rasterio.open(path) as dataset:
        assert dataset.descriptions == (
            "north", "south", "strongest", "north sigma", "south sigma", "strongest sigma", "source"
        )  # fmt: skip
        assert dataset.units == ("dB",) * 6 + ("source class",)  # path gain and its uncertainty in dB, then codes
        assert dataset.dtypes == ("float32",) * 7 and np.isnan(dataset.nodata)
        assert dataset.transform.e < 0  # north-up
        read = dataset.read()
        tags = dataset.tags()
        assert dataset.bounds == (-250.0, -250.0, 250.0, 250.0)
    assert np.array_equal(read[:3], data.values_db[:, ::-1, :], equal_nan=True)
    assert np.array_equal(read[3:6], data.sigma_db[:, ::-1, :], equal_nan=True)
    assert np.array_equal(np.isfinite(read[3:6]), np.isfinite(read[:3]))  # a sigma wherever there is a value
    # the source of every cell: the strongest transmitter's, a building's cells "in a building", none without a value
    source = read[6][::-1].ravel()
    codes = {int(k): v for k, v in json.loads(tags["sources"]).items()}
    assert codes == rt.SOURCES and set(np.unique(source)) <= set(codes)
    assert np.array_equal(source == rt.IN_A_BUILDING, data.layout.in_building)
    assert np.isfinite(read[2][::-1].ravel()[~data.layout.in_building]).all()  # every outdoor cell answered
    strongest = np.argmax(np.nan_to_num(data.values_db[:2], nan=-np.inf), axis=0).ravel()
    assert np.array_equal(source, data.sources[strongest, np.arange(source.size) // 50, np.arange(source.size) % 50])
    assert (float(tags["frequency_hz"]), int(tags["samples_per_tx"]), int(tags["max_depth"]), int(tags["seed"])) == (
        3.5e9,
        2 * 10**6,
        3,
        11,
    )
    assert tags["scene_key"] == rt.scene_info(scene)["key"] and tags["owrt_version"]
    assert [t["name"] for t in json.loads(tags["transmitters"])] == ["north", "south"]
    info = json.loads(
        subprocess.run(["gdalinfo", "-json", "-stats", str(path)], capture_output=True, text=True, check=True).stdout
    )
    assert info["metadata"]["IMAGE_STRUCTURE"]["LAYOUT"] == "COG"
    for band, gdal_band in zip(read, info["bands"]):
        assert gdal_band["minimum"] == pytest.approx(float(np.nanmin(band)), abs=1e-3)  # printed to 3 decimals
        assert gdal_band["maximum"] == pytest.approx(float(np.nanmax(band)), abs=1e-3)
        assert gdal_band["mean"] == pytest.approx(float(np.nanmean(band)), abs=1e-3)
    finite = np.argwhere(np.isfinite(read[2]))[::97]
    for row, col in finite[:20]:
        out = subprocess.run(
            ["gdallocationinfo", "-valonly", "-b", "3", str(path), str(col), str(row)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        assert float(out) == pytest.approx(float(read[2, row, col]), abs=1e-3)  # printed to 3 decimals


def test_bounds_and_cells_are_georeferenced(solved, tmp_path):
    scene, radio_map = solved
    path = radiomap.write_geotiff(scene, radio_map, tmp_path / "map.tif")
    frame = rt.scene_frame(scene)
    to_file = radiomap.file_crs_transformer(path)
    corners_lon, corners_lat, _ = frame.to_geographic([-250, 250, 250, -250], [-250, -250, 250, 250])
    x, y = to_file.transform(corners_lon, corners_lat)
    assert np.allclose(x, [-250, 250, 250, -250], atol=0.01) and np.allclose(y, [-250, -250, 250, 250], atol=0.01)
    data = radiomap.raster(scene, radio_map)
    strongest = np.nanargmax(data.values_db[2])
    row, col = divmod(int(strongest), data.layout.cells)
    east, north = data.layout.grid().cell_centres()
    lon, lat, _ = frame.to_geographic(east[strongest], north[strongest])
    with rasterio.open(path) as dataset:
        file_row, file_col = dataset.index(*to_file.transform(lon, lat))
        assert (file_row, file_col) == (data.layout.cells - 1 - row, col)
        assert dataset.read(3)[file_row, file_col] == np.nanmax(data.values_db[2])
    west, south, east_deg, north_deg = radiomap.bounds_lonlat(scene, radio_map)
    wgs84 = radiomap.write_geotiff(scene, radio_map, tmp_path / "map4326.tif", crs="EPSG:4326")
    with rasterio.open(wgs84) as dataset:
        assert dataset.crs.to_epsg() == 4326
        b = dataset.bounds
        assert (b.left, b.bottom, b.right, b.top) == pytest.approx((west, south, east_deg, north_deg), abs=2e-4)
        assert np.nanmax(dataset.read(3)) == pytest.approx(np.nanmax(data.values_db[2]), abs=1e-4)


def test_nodata_in_buildings_and_where_no_path_arrived(monaco_bounded_dir, solved):
    scene, radio_map = solved
    data = radiomap.raster(scene, radio_map)
    assert np.isnan(data.values_db[:, data.layout.in_building.reshape(50, 50)]).all()
    outside = ~data.layout.in_building.reshape(50, 50)
    values = rt.radio_map_values(radio_map, "path_gain")
    no_path = (values[:, 0::2] == 0) & (values[:, 1::2] == 0)
    assert np.isnan(data.values_db[0][no_path[0].reshape(50, 50) & outside]).all()
    assert np.isfinite(data.values_db[2][outside]).mean() > 0.5
    assert len(buildings(monaco_bounded_dir)) > 200


def test_rss_and_sinr_agree_with_sionna(solved):
    scene, radio_map = solved
    gain = radiomap.raster(scene, radio_map, "path_gain").values_db
    rss = radiomap.raster(scene, radio_map, "rss").values_db
    finite = np.isfinite(gain)
    assert np.allclose((rss - gain)[0][finite[0]], 30.0, atol=1e-3)
    assert np.allclose((rss - gain)[1][finite[1]], 40.0, atol=1e-3)
    # owrt's SINR (from the solve-time snapshot) equals Sionna's own before anything touches the map
    ours = rt.radio_map_values(radio_map, "sinr")
    sionnas = np.array(radio_map.sinr.numpy(), dtype=float, copy=True)
    # Sionna subtracts in float32 (interference = total - own), which cancels where one transmitter
    # dominates by 40 dB or more; owrt works in float64. Compare where float32 still holds.
    moderate = sionnas < 1e3
    assert moderate.sum() > 1000
    assert np.allclose(ours[moderate], sionnas[moderate], rtol=1e-3, atol=1e-9)


def test_same_seed_same_bytes_and_render_changes_nothing(monaco_bounded_dir, solved, tmp_path):
    scene, radio_map = solved
    first = radiomap.write_geotiff(scene, radio_map, tmp_path / "a.tif", metric="rss").read_bytes()
    import sionna.rt

    camera = sionna.rt.Camera(position=[0, 0, 600], look_at=[0, 0, 0])
    scene.render(camera=camera, radio_map=radio_map, rm_metric="rss", resolution=(64, 48), num_samples=4)
    assert radiomap.write_geotiff(scene, radio_map, tmp_path / "b.tif", metric="rss").read_bytes() == first
    options = dict(frequency_hz=3.5e9, cell_size_m=CELL_M, samples_per_tx=2 * 10**6, max_depth=3)
    rt.set_threads(1)  # bit-identical maps are the process's choice: one solver thread
    try:
        once, again, other_seed = (rt.compute_radio_map(scene, seed=seed, **options) for seed in (11, 11, 12))
        once, again, other_seed = (
            radiomap.write_geotiff(scene, m, tmp_path / f"{k}.tif", metric="rss").read_bytes()
            for k, m in zip("cde", (once, again, other_seed))
        )
    finally:
        rt.set_threads(None)
    assert once == again and other_seed != once


def test_png_and_statistics(solved, tmp_path):
    import matplotlib

    scene, radio_map = solved
    previous = matplotlib.get_backend()
    matplotlib.use("svg")  # a notebook's or a user's choice: writing the PNG leaves it alone
    try:
        png = radiomap.write_png(scene, radio_map, tmp_path / "map.png")
        assert matplotlib.get_backend() == "svg"
    finally:
        matplotlib.use(previous)
    with Image.open(png) as image:
        assert image.format == "PNG" and image.size == (750, 650)
        pixels = np.asarray(image.convert("RGB"))
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 50  # a colour map, not a blank canvas
    stats = radiomap.statistics(scene, radio_map)
    strongest = stats["bands"]["strongest"]
    assert 0.5 < strongest["covered_fraction"] <= 1.0
    assert strongest["p5"] < strongest["p25"] < strongest["median"] < strongest["p75"] < strongest["p95"]
    assert strongest["covered_fraction"] >= stats["bands"]["north"]["covered_fraction"]
    # covered: at or above the threshold (-150 dB), not "any value": the numerical dust stays out
    data = radiomap.raster(scene, radio_map)
    outdoor = data.values_db[-1].ravel()[~data.layout.in_building]
    assert stats["coverage_threshold"] == -150.0
    assert strongest["covered_fraction"] == pytest.approx(np.mean(outdoor >= -150.0))
    assert strongest["valued_fraction"] == pytest.approx(np.mean(np.isfinite(outdoor)))
    strict = radiomap.statistics(scene, radio_map, coverage_threshold=strongest["median"])["bands"]["strongest"]
    assert strict["covered_fraction"] == pytest.approx(strict["valued_fraction"] / 2, abs=0.01)
    assert strict["median"] == strongest["median"]  # values below the threshold still count in the percentiles
    with pytest.raises(InvalidSpecError):
        radiomap.statistics(scene, radio_map, coverage_threshold=float("nan"))


@pytest.mark.parametrize(
    ("frequency_hz", "material", "allowed"),
    [
        (28e9, "itu_medium_dry_ground", "1-10 GHz"),
        (0.5e9, "itu_concrete", "1-100 GHz"),
    ],
)
def test_frequency_outside_a_material_range_is_refused(monaco_bounded_dir, frequency_hz, material, allowed):
    scene = rt.load_scene(monaco_bounded_dir)
    rt.add_transmitter(scene, "tx", latitude=43.736, longitude=7.419, height_agl=10)
    with pytest.raises(InvalidSpecError) as caught:
        rt.compute_radio_map(scene, frequency_hz=frequency_hz, cell_size_m=CELL_M)
    assert caught.value.field == "frequency_hz"
    assert material in str(caught.value) and allowed in str(caught.value)


def test_cli_radiomap_with_two_transmitters(monaco_bounded_dir, tmp_path):
    tif, png, stats = tmp_path / "m.tif", tmp_path / "m.png", tmp_path / "m.json"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "owrt.cli",
            "radiomap",
            "--scene",
            str(monaco_bounded_dir),
            "--tx-lat",
            "43.7370",
            "--tx-lon",
            "7.4190",
            "--tx-height-agl",
            "25",
            "--tx-lat",
            "43.7345",
            "--tx-lon",
            "7.4180",
            "--tx-height-agl",
            "15",
            "--frequency",
            "3.5e9",
            "--power-dbm",
            "30",
            "--cell-size",
            "20",
            "--rx-height",
            "1.5",
            "--samples",
            "2e5",
            "--max-depth",
            "2",
            "--seed",
            "1",
            "--metric",
            "rss",
            "--pattern",
            "tr38901",
            "--azimuth",
            "90",
            "--azimuth",
            "200",
            "--downtilt",
            "6",
            "--output",
            str(tif),
            "--png",
            str(png),
            "--stats",
            str(stats),
        ],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    assert "solve: 2 transmitter(s)" in done.stderr and "lattice 4 of 4" in done.stderr  # progress per lattice
    with rasterio.open(tif) as dataset:
        assert dataset.count == 7 and dataset.tags()["units"] == "dBm" and dataset.units[:3] == ("dBm",) * 3
        antennas = [
            (t["pattern"], t["azimuth_deg"], t["downtilt_deg"]) for t in json.loads(dataset.tags()["transmitters"])
        ]
    assert antennas == [("tr38901", 90.0, 6.0), ("tr38901", 200.0, 6.0)]
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert json.loads(stats.read_text())["units"] == "dBm"
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "owrt.cli",
            "radiomap",
            "--scene",
            str(monaco_bounded_dir),
            "--tx-lat",
            "43.7370",
            "--tx-lon",
            "7.4190",
            "--tx-height-agl",
            "25",
            "--frequency",
            "3.5e9",
            "--cell-size",
            "0.01",
            "--output",
            str(tmp_path / "x.tif"),
        ],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "cell_size" in bad.stderr and not (tmp_path / "x.tif").exists()
