"""Terrain files read directly: terrarium tiles, PMTiles, SRTM .hgt (GDAL against its raw samples), void filling."""

import json
import math
import re
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from owrt.compile import compile_scene
from owrt.errors import SourceDataError
from owrt.sources import dem as dem_module
from owrt.sources.dem import fill_voids, read_dem
from owrt.spec import make_spec
from tests.conftest import MONACO, data_file

PMTILES = "badschandau/near-badschandau-z10-11.pmtiles"


def square(latitude: float, longitude: float, radius_m: float) -> tuple[float, float, float, float]:
    """(west, south, east, north) of a square about ``radius_m`` from the centre."""
    dlat = radius_m / 111320.0
    dlon = dlat / math.cos(math.radians(latitude))
    return longitude - dlon, latitude - dlat, longitude + dlon, latitude + dlat


GRAND_CANYON = square(36.10, -112.24, 1000.0)
SAXON_SWITZERLAND = square(50.917, 14.155, 1000.0)


def test_a_terrarium_tile_file_reads_as_its_directory():
    tile = data_file("grandcanyon/terrarium_11_385_803.png")
    single, directory = read_dem((str(tile),), GRAND_CANYON), read_dem((str(tile.parent),), GRAND_CANYON)
    assert np.array_equal(single.elevation_m, directory.elevation_m)
    assert single.provenance["tiles"] == ["11/385/803"]
    assert 700 < single.elevation_m.min() and single.elevation_m.max() < 2500
    assert single.provenance["provider"] == "unknown" and single.provenance["attribution"] is None  # origin not stated


def test_several_tile_files_use_the_finest_covering_zoom():
    files = (str(data_file("badschandau/10_552_343.png")), str(data_file("badschandau/11_1104_686.png")))
    dem = read_dem(files, SAXON_SWITZERLAND)
    assert dem.provenance["zoom"] == 11 and dem.provenance["tile_px"] == 512
    assert [f["path"] for f in dem.provenance["files"]] == [files[1]]


def test_pmtiles_equals_its_png_tiles_and_credits_the_archive():
    archive = data_file(PMTILES)
    dem, png = read_dem((str(archive),), SAXON_SWITZERLAND), read_dem((str(archive.parent),), SAXON_SWITZERLAND)
    assert np.array_equal(dem.elevation_m, png.elevation_m)
    assert dem.provenance["zoom"] == 11 and dem.provenance["tiles"] == ["11/1104/686"]
    assert 100 < dem.elevation_m.min() < 130 and 400 < dem.elevation_m.max() < 730  # the Elbe and the sandstone
    assert "Mapterhorn" in dem.provenance["attribution"] and dem.provenance["provider"] == "© Mapterhorn"
    assert "Mapzen" not in json.dumps(dem.provenance, ensure_ascii=False)
    assert dem.provenance["format"] == "terrarium-webp-pmtiles"
    assert dem.provenance["files"][0]["path"] == str(archive) and len(dem.provenance["files"][0]["sha256"]) == 64


def test_pmtiles_that_miss_the_square_name_the_file():
    with pytest.raises(SourceDataError, match="near-badschandau-z10-11.pmtiles"):
        read_dem((str(data_file(PMTILES)),), square(MONACO["latitude"], MONACO["longitude"], 250.0))


def test_a_pmtiles_scene_compiles_with_the_archive_attribution(tmp_path):
    spec = make_spec(
        latitude=50.917,
        longitude=14.155,
        radius_m=1000.0,
        buildings="none",
        surfaces="none",
        terrain_source=data_file(PMTILES),
        terrain_resolution_m=25.0,
    )
    terrain = json.loads((compile_scene(spec, cache_dir=tmp_path).path / "terrain" / "scene_info.json").read_text())
    assert "Mapterhorn" in terrain["terrain_source"]["attribution"]
    low, high = terrain["dem_height_range_m"]
    assert 100 < low < 130 and 200 < high < 730


def raw_hgt(path) -> tuple[int, int, np.ndarray]:
    """(west, north, samples) of a zipped SRTM tile, read by hand: the oracle GDAL's reading is checked against."""
    with zipfile.ZipFile(path) as archive:
        [name] = archive.namelist()
        data = archive.read(name)
    ns, lat, ew, lon = re.match(r"([NS])(\d+)([EW])(\d+)", name).groups()
    side = math.isqrt(len(data) // 2)
    west, north = int(lon) * (1 if ew == "E" else -1), int(lat) * (1 if ns == "N" else -1) + 1
    return west, north, np.frombuffer(data, ">i2").reshape(side, side)


@pytest.mark.parametrize(
    ("files", "latitude", "longitude"),
    [
        (("monaco/N43E007.hgt.zip",), MONACO["latitude"], MONACO["longitude"]),
        (("andorra/N42E001.hgt.zip",), 42.5063, 1.5218),
        (("bayreuth/N49E011.hgt.zip", "bayreuth/N50E011.hgt.zip"), 50.0, 11.58),  # across the shared row
    ],
)
@pytest.mark.parametrize("radius_m", [250.0, 1000.0, 5000.0])
def test_hgt_reads_its_samples_at_their_points(files, latitude, longitude, radius_m):
    """Each valid sample in the square is the height at its point (pixel-is-point, 1/(n-1) degree apart)."""
    paths = tuple(str(data_file(f)) for f in files)
    bounds = square(latitude, longitude, radius_m)
    dem = read_dem(paths, bounds)
    for path in paths:
        west, north, samples = raw_hgt(path)
        step = 1.0 / (len(samples) - 1)
        rows, cols = np.arange(len(samples)), np.arange(len(samples))
        rows = rows[(north - rows * step >= bounds[1]) & (north - rows * step <= bounds[3])]
        cols = cols[(west + cols * step >= bounds[0]) & (west + cols * step <= bounds[2])]
        lon, lat = np.meshgrid(west + cols * step, north - rows * step)
        want = samples[np.ix_(rows, cols)].astype(float)
        valid = want > -1000
        assert valid.sum() > 0.9 * want.size > 0
        np.testing.assert_allclose(dem.sample(lon[valid], lat[valid]), want[valid], rtol=0, atol=1e-6)
    provenance = dem.provenance
    assert {k: provenance[k] for k in ("provider", "format", "licence", "attribution", "crs")} == {
        "provider": "SRTM",
        "format": "hgt",
        "licence": "public domain",
        "attribution": "SRTM: NASA / USGS",
        "crs": "EPSG:4326",
    }
    assert "GDAL" in provenance["reader"]
    spacing_m = math.radians(step) * dem_module.EARTH_RADIUS_M * math.cos(math.radians((bounds[1] + bounds[3]) / 2))
    assert provenance["source_resolution_m"] == pytest.approx(spacing_m, rel=1e-12)
    assert [f["path"] for f in provenance["files"]] == list(paths) and all(
        len(f["sha256"]) == 64 for f in provenance["files"]
    )


def test_hgt_voids_are_filled_and_counted():
    bounds = (7.40, 43.70, 7.52, 43.79)  # the cliffs behind Monaco, where SRTM has voids
    dem = read_dem((str(data_file("monaco/N43E007.hgt.zip")),), bounds)
    assert dem.void_count > 0 and np.isfinite(dem.elevation_m).all() and dem.elevation_m.min() > -20


def test_hgt_outside_the_tile_is_a_typed_error():
    with pytest.raises(SourceDataError, match="does not cover"):
        read_dem((str(data_file("monaco/N43E007.hgt.zip")),), square(42.5063, 1.5218, 250.0))


def brute_force_fill(z: np.ndarray, void: np.ndarray) -> np.ndarray:
    """Round by round, each void with a valid 8-neighbour takes their mean."""
    z, valid = z.astype(float).copy(), ~void
    while not valid.all():
        grown = valid.copy()
        for i, j in zip(*np.nonzero(~valid)):
            near = [
                z[a, b]
                for a in range(i - 1, i + 2)
                for b in range(j - 1, j + 2)
                if 0 <= a < z.shape[0] and 0 <= b < z.shape[1] and valid[a, b]
            ]
            if near:
                z[i, j], grown[i, j] = sum(near) / len(near), True
        valid = grown
    return z


def test_fill_voids_matches_brute_force():
    rng = np.random.default_rng(3)
    z = rng.uniform(0, 500, (9, 11))
    void = rng.random(z.shape) < 0.25
    void[2:7, 3:9] = True  # a block that fills over several rounds
    void[0, :] = True  # and a whole edge
    filled, count = fill_voids(np.where(void, -32768.0, z), void)
    assert count == int(void.sum())
    np.testing.assert_allclose(filled, brute_force_fill(z, void), rtol=1e-12)
    assert np.array_equal(filled[~void], z[~void])
    with pytest.raises(SourceDataError, match="no valid cell"):
        fill_voids(z, np.ones_like(void))


def test_importing_the_dem_module_loads_neither_scipy_nor_rasterio():
    code = "import sys, owrt.sources.dem; print([m for m in ('scipy', 'rasterio') if m in sys.modules])"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr


def test_a_plain_hgt_reads_as_the_zipped_one(tmp_path):
    archive = data_file("monaco/N43E007.hgt.zip")
    with zipfile.ZipFile(archive) as source:
        source.extract("N43E007.hgt", tmp_path)
    bounds = square(MONACO["latitude"], MONACO["longitude"], 1000.0)
    plain, zipped = read_dem((str(tmp_path / "N43E007.hgt"),), bounds), read_dem((str(archive),), bounds)
    assert np.array_equal(plain.elevation_m, zipped.elevation_m)
    (tmp_path / "N43E007.hgt").write_bytes(b"\0" * 1000)
    with pytest.raises(SourceDataError, match="square grid"):
        read_dem((str(tmp_path / "N43E007.hgt"),), bounds)


def test_mixed_kinds_of_elevation_file_are_refused():
    files = (str(data_file("monaco/N43E007.hgt.zip")), str(data_file("monaco/monaco_srtm3_crop.tif")))
    with pytest.raises(SourceDataError, match="one kind"):
        read_dem(files, square(MONACO["latitude"], MONACO["longitude"], 250.0))


def test_only_the_aws_bucket_is_credited_to_mapzen():
    from owrt.sources.dem import decode_terrarium, terrarium_dem
    from owrt.sources.network import NetworkSources

    tile = data_file("monaco/terrarium_z13_from_srtm3/13_4264_2986.png")
    tiles = {(4264, 2986): decode_terrarium(tile.read_bytes(), str(tile))}
    aws = terrarium_dem(13, tiles, {"url_template": NetworkSources().terrain_tiles_url})
    mirror = terrarium_dem(13, tiles, {"url_template": "http://127.0.0.1:8000/{z}/{x}/{y}.png"})
    assert "Mapzen" in aws.provenance["attribution"] and "Mapzen" in aws.provenance["provider"]
    assert mirror.provenance["provider"] == "unknown" and mirror.provenance["attribution"] is None


def test_a_file_that_is_no_pmtiles_archive_is_a_typed_error(tmp_path):
    fake = tmp_path / "terrain.pmtiles"
    fake.write_bytes(b"PMTiles-like but not" * 10)
    with pytest.raises(SourceDataError, match="terrain.pmtiles is not a readable PMTiles"):
        read_dem((str(fake),), SAXON_SWITZERLAND)


def test_an_hgt_tile_reads_the_same_under_any_name_or_zip_layout(tmp_path):
    """GDAL's SRTMHGT driver knows a tile only as N43E007.hgt at a zip's root; owrt reads it as named."""
    with zipfile.ZipFile(data_file("monaco/N43E007.hgt.zip")) as archive:
        samples = archive.read(next(n for n in archive.namelist() if n.lower().endswith(".hgt")))
    (tmp_path / "srtm1-N43E007.hgt").write_bytes(samples)
    with zipfile.ZipFile(tmp_path / "monaco_N43E007.hgt.zip", "w") as archive:
        archive.writestr("sub/N43E007.hgt", samples)
    bounds = (7.41, 43.73, 7.43, 43.74)
    reference = read_dem((str(data_file("monaco/N43E007.hgt.zip")),), bounds)
    for name in ("srtm1-N43E007.hgt", "monaco_N43E007.hgt.zip"):
        other = read_dem((str(tmp_path / name),), bounds)
        assert np.array_equal(other.elevation_m, reference.elevation_m)
        points = (np.array([7.415, 7.425]), np.array([43.733, 43.738]))
        assert np.array_equal(other.sample(*points), reference.sample(*points))
