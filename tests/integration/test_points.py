"""Points through owrt.points: Friis in free space, the line-of-sight path on Monaco against the exact
line-of-sight evaluator, the files written, and bad input named by field and row."""

import csv
import json

import numpy as np
import pytest

from owrt import points, rt
from owrt.compile import compile_scene
from owrt.errors import InvalidSpecError, SourceDataError
from owrt.frame import SceneFrame
from owrt.radio import make_request
from owrt.spec import make_spec
from tests.integration.test_analytic import C

CENTRE = (43.736, 7.419)
FREQUENCY_HZ = 3.5e9
TX = {"name": "tx", "latitude": CENTRE[0], "longitude": CENTRE[1], "height_agl": 20.0, "power_dbm": 30.0}


@pytest.fixture(scope="module")
def free_space(tmp_path_factory):
    spec = make_spec(*CENTRE, 500.0, buildings="none", surfaces="none", terrain="none", terrain_resolution_m=5.0)
    return compile_scene(spec, cache_dir=tmp_path_factory.mktemp("free")).path


def placed(offsets_m, height_agl=1.5):
    frame = SceneFrame(*CENTRE, 0.0, 500.0)
    out = []
    for k, (east, north) in enumerate(offsets_m):
        lon, lat, _ = frame.to_geographic(east, north)
        out.append({"name": f"p{k}", "latitude": float(lat), "longitude": float(lon), "height_agl": height_agl})
    return out


def test_points_in_free_space_are_friis_and_their_angles_point_at_each_other(free_space, tmp_path):
    offsets = [(10.0, 0.0), (0.0, 100.0), (-300.0, 50.0), (200.0, -400.0), (-450.0, -450.0)]
    request = make_request([TX], frequency_hz=FREQUENCY_HZ, pattern="iso", max_depth=2, samples_per_tx=10**5)
    rows, arrays = points.solve(request, free_space, points.make_points(placed(offsets)))
    assert [r["point"] for r in rows] == [f"p{k}" for k in range(5)]
    for row, (east, north) in zip(rows, offsets):
        distance = np.sqrt(east**2 + north**2 + 18.5**2)
        friis_db = 20 * np.log10(C / FREQUENCY_HZ / (4 * np.pi * distance))
        assert row["path_gain_db"] == pytest.approx(friis_db, abs=0.01)
        assert row["path_gain_coherent_db"] == pytest.approx(friis_db, abs=0.01)  # one path: the same
        assert row["rss_dbm"] == pytest.approx(30.0 + friis_db, abs=0.01)
        assert row["los"] and row["paths"] == 1 and row["delay_spread_ns"] == 0.0 and row["k_factor_db"] is None
        azimuth = np.degrees(np.arctan2(east, north)) % 360
        elevation = np.degrees(np.arctan2(-18.5, np.hypot(east, north)))
        assert abs((row["aod_azimuth_deg"] - azimuth + 180) % 360 - 180) < 0.01
        assert row["aod_elevation_deg"] == pytest.approx(elevation, abs=0.01)
        assert abs((row["aoa_azimuth_deg"] - azimuth) % 360 - 180) < 0.01  # it comes from the transmitter
        assert row["aoa_elevation_deg"] == pytest.approx(-elevation, abs=0.01)
    distances = np.sqrt(np.sum(np.square(offsets), axis=1) + 18.5**2)
    np.testing.assert_allclose(arrays["delay_s"][:, 0, 0], distances / C, rtol=1e-5)
    directory = points.write(rows, arrays, tmp_path / "out")
    table = list(csv.DictReader((directory / "points.csv").open()))
    assert [float(r["path_gain_db"]) for r in table] == pytest.approx([r["path_gain_db"] for r in rows], abs=1e-9)
    features = json.loads((directory / "points.geojson").read_text())["features"]
    assert features[3]["geometry"]["coordinates"] == [rows[3]["longitude"], rows[3]["latitude"]]
    with np.load(directory / "paths.npz") as saved:
        assert saved["gain"].shape == (5, 1, 1, 2) and list(saved["points"]) == [f"p{k}" for k in range(5)]


def test_the_line_of_sight_path_on_monaco_is_the_exact_evaluators(monaco_dir):
    """A tr38901 sector on Monaco: at 200 random points, the LOS path's power from the PathSolver against
    owrt.rt.los.point_gain at the same positions (and the same visibility), within 0.05 dB."""
    from owrt.rt import los

    rng = np.random.default_rng(5)
    offsets = rng.uniform(-240.0, 240.0, (200, 2))
    tx = {**TX, "latitude": 43.7365, "longitude": 7.4200, "height_agl": 25.0, "azimuth_deg": 200.0, "downtilt_deg": 6.0}
    request = make_request([tx], frequency_hz=FREQUENCY_HZ, pattern="tr38901", max_depth=1, samples_per_tx=10**5)
    made = points.make_points(placed(offsets, 1.5))
    rows, arrays = points.solve(request, monaco_dir, made)
    scene = rt.load_scene(monaco_dir)
    transmitter = rt.add_transmitter(scene, **{k: v for k, v in tx.items()}, pattern="tr38901")
    frame = rt.scene_frame(scene)
    positions = np.array([rt.position(scene, latitude=p.latitude, longitude=p.longitude, height_agl=1.5) for p in made])
    exact, visible = los.point_gain(scene, transmitter, positions)
    seen = arrays["los"][:, 0].any(axis=1)
    path_los = np.zeros(len(made)) + np.where(seen, 0.0, np.nan)
    path_los[seen] = (np.abs(arrays["gain"][:, 0]) ** 2).sum(axis=-1)[arrays["los"][:, 0]]
    assert frame.radius_m == 250.0 and visible.sum() > 40 and (~visible).sum() > 40
    assert (seen == visible).mean() > 0.97  # rays grazing an edge may go either way
    both = seen & visible
    np.testing.assert_allclose(10 * np.log10(path_los[both]), 10 * np.log10(exact[both]), atol=0.05)
    assert all(r["los"] == s for r, s in zip(rows, seen))


def test_bad_points_are_named_by_field_and_row(free_space, tmp_path):
    good = placed([(0.0, 10.0)])[0]
    for bad, field in (
        ({**good, "name": "b", "latitude": float("nan")}, "points.1.latitude"),
        ({**good, "name": "b", "height_agl": -1.0}, "points.1.height_agl"),
        ({**good, "name": "b", "altitude": 3.0}, "points.1.altitude"),
    ):
        with pytest.raises(InvalidSpecError) as caught:
            points.make_points([good, bad])
        assert caught.value.field == field
    with pytest.raises(InvalidSpecError, match="points.1.name"):
        points.make_points([good, good])
    far = placed([(600.0, 0.0)])[0]
    request = make_request([TX], frequency_hz=FREQUENCY_HZ, pattern="iso", max_depth=0, samples_per_tx=1000)
    with pytest.raises(InvalidSpecError, match="points.1: 'p0' lies outside the scene square"):
        points.solve(request, free_space, points.make_points([{**good, "name": "a"}, far]))
    path = tmp_path / "points.csv"
    path.write_text("name,lat,lon\na,43.7,7.4\n")
    with pytest.raises(SourceDataError, match="missing latitude, longitude"):
        points.read_points(path)
    path.write_text("name,latitude,longitude,height_agl\na,43.7,7.4,2\nb,43.7,east,2\n")
    with pytest.raises(SourceDataError, match="line 3"):
        points.read_points(path)
    path.write_text("name,latitude,longitude\na,43.7,7.4\n,43.71,7.41\n")
    assert [p.name for p in points.make_points(points.read_points(path))] == ["a", "2"]


def test_points_at_cell_centres_agree_with_the_map_in_the_median(monaco_dir, tmp_path):
    """A tr38901 sector on Monaco (depth 2, diffraction off in both): the map (1e6 rays, 4 lattices) and
    points at 500 centres of its cells where both have a value. A point is not a cell mean: points a quarter cell
    from each centre give the spread that the cell's own variation explains."""
    import rasterio
    from pyproj import CRS, Transformer

    from owrt import radio

    tx = {**TX, "latitude": 43.7365, "longitude": 7.4200, "height_agl": 25.0, "azimuth_deg": 200.0, "downtilt_deg": 6.0}
    settings = {"frequency_hz": FREQUENCY_HZ, "pattern": "tr38901", "max_depth": 2, "diffraction": False}
    request = make_request([tx], **settings, cell_size_m=5.0, samples_per_tx=10**6, metric="path_gain")
    radio.run(request, monaco_dir, geotiff=tmp_path / "map.tif")
    with rasterio.open(tmp_path / "map.tif") as dataset:
        values = dataset.read(1)
        rows, columns = np.nonzero(np.isfinite(values) & (values > -140))
        pick = np.random.default_rng(11).choice(len(rows), 700, replace=False)
        x, y = rasterio.transform.xy(dataset.transform, rows[pick], columns[pick])
        to_lonlat = Transformer.from_crs(CRS.from_wkt(dataset.crs.to_wkt()), "EPSG:4326", always_xy=True)
        cells = values[rows[pick], columns[pick]]
    solved = {}
    for name, shift_m in (("centre", 0.0), ("quarter", 1.25)):
        lon, lat = to_lonlat.transform(np.asarray(x) + shift_m, np.asarray(y) + shift_m)
        made = points.make_points(
            [{"name": str(k), "latitude": b, "longitude": a} for k, (a, b) in enumerate(zip(lon, lat))]
        )
        rows_, _ = points.solve(make_request([tx], **settings, samples_per_tx=3 * 10**5), monaco_dir, made)
        solved[name] = np.array([r["path_gain_db"] if r["path_gain_db"] is not None else np.nan for r in rows_])
    both = np.isfinite(solved["centre"])
    assert both.sum() >= 500
    both &= np.cumsum(both) <= 500  # the first 500 with a value in both
    error = solved["centre"][both] - cells[both]
    within = np.abs(solved["centre"] - solved["quarter"])[both & np.isfinite(solved["quarter"])]
    # measured (549 of the 700 points have paths; the first 500 of them): point minus cell median -0.30 dB,
    # |point - cell| p95 21.7 dB; a point a quarter cell (1.25 m) away differs by median 0.10, p95 3.1 dB. The
    # field's variation across a cell explains little of that p95: the map's own noise (about 100 rays a cell)
    # and the cells its profile model answers (no ray reached them, a point's exact paths may) explain the rest
    assert abs(np.median(error)) <= 1.0, np.median(error)
    assert np.percentile(np.abs(error), 95) < 25.0 and np.percentile(within, 95) < 15.0


def test_owrt_points_writes_its_files_and_names_a_bad_row(free_space, tmp_path):
    import subprocess
    import sys

    from tests.conftest import ROOT

    table = tmp_path / "points.csv"
    rows = placed([(30.0, 40.0), (-100.0, 0.0)])
    table.write_text("name,latitude,longitude,height_agl\n" + "".join(
        f"{r['name']},{r['latitude']},{r['longitude']},2\n" for r in rows))  # fmt: skip
    command = [sys.executable, "-m", "owrt.cli", "points", str(table), "--scene", str(free_space), "--output",
               str(tmp_path / "out"), "--tx-lat", str(CENTRE[0]), "--tx-lon", str(CENTRE[1]), "--tx-height-agl",
               "20", "--power-dbm", "30", "--frequency", "3.5e9", "--max-depth", "1", "--samples", "1e4",
               "--device", "cpu"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "2 point-transmitter pairs, 2 with line of sight" in done.stderr
    written = list(csv.DictReader((tmp_path / "out" / "points.csv").open()))
    distance = np.sqrt(50.0**2 + 18.0**2)
    assert float(written[0]["rss_dbm"]) == pytest.approx(
        30 + 20 * np.log10(C / 3.5e9 / (4 * np.pi * distance)), abs=0.01
    )
    table.write_text("name,latitude,longitude\na,43.736,7.419\nb,43.736,\n")
    failed = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert failed.returncode == 3 and "line 3" in failed.stderr, failed.stderr
    assert list(csv.DictReader((tmp_path / "out" / "points.csv").open())) == written  # the good run's, untouched


def test_a_route_sampled_every_10_m_and_its_picture(free_space, tmp_path):
    """A GeoJSON LineString and the same route as GPX over the free-space scene: samples every 10 m along
    the ellipsoid (pyproj's distances between them), Friis along it, and route.png."""
    import subprocess
    import sys

    from pyproj import Geod

    from tests.conftest import ROOT

    corners = placed([(-200.0, 0.0), (200.0, 0.0), (200.0, 200.0)])
    line = [[c["longitude"], c["latitude"]] for c in corners]
    feature = {"type": "Feature", "geometry": {"type": "LineString", "coordinates": line}}
    (tmp_path / "route.geojson").write_text(json.dumps(feature))
    (tmp_path / "route.gpx").write_text(
        '<?xml version="1.0"?><gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>'
        + "".join(f'<trkpt lat="{lat}" lon="{lon}"/>' for lon, lat in line)
        + "</trkseg></trk></gpx>"
    )
    sampled, distances = points.read_route(tmp_path / "route.geojson", 10.0)
    again, _ = points.read_route(tmp_path / "route.gpx", 10.0)
    assert sampled == again and len(sampled) == 61 and distances[-1] == pytest.approx(600.0, abs=0.5)
    geod = Geod(ellps="WGS84")
    lon, lat = np.array([[p["longitude"], p["latitude"]] for p in sampled]).T
    _, _, steps = geod.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    np.testing.assert_allclose(steps[:-1], 10.0, atol=0.01)  # the corner at 400 m is cut by 10 m steps' chord
    command = [sys.executable, "-m", "owrt.cli", "points", str(tmp_path / "route.geojson"), "--spacing", "10",
               "--scene", str(free_space), "--output", str(tmp_path / "out"), "--tx-lat", str(CENTRE[0]),
               "--tx-lon", str(CENTRE[1]), "--tx-height-agl", "20", "--power-dbm", "30", "--frequency", "3.5e9",
               "--max-depth", "0", "--samples", "1e4", "--device", "cpu"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    written = list(csv.DictReader((tmp_path / "out" / "points.csv").open()))
    frame = SceneFrame(*CENTRE, 0.0, 500.0)
    east, north, _ = frame.to_local(lon, lat)
    friis = 30 + 20 * np.log10(C / 3.5e9 / (4 * np.pi * np.sqrt(east**2 + north**2 + 18.5**2)))
    np.testing.assert_allclose([float(r["rss_dbm"]) for r in written], friis, atol=0.01)
    assert (tmp_path / "out" / "route.png").stat().st_size > 10_000
    with pytest.raises(SourceDataError, match="two points or more"):
        (tmp_path / "one.geojson").write_text(json.dumps({"type": "LineString", "coordinates": [line[0]]}))
        points.read_route(tmp_path / "one.geojson", 10.0)
