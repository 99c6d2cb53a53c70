"""owrt calibrate on a synthetic drive test made from the model: a tr38901 sector on Monaco (a 1 km
scene), a route of 2,000 points across its main lobe and its side. The "measurements" are the
PathSolver's own RSS with the sector turned 15 degrees, 6 dB more power and 8 dB of lognormal noise;
the calibration must find the offset and the azimuth and bring the held-out RMSE to the noise.

Every solve here runs on one thread (``--reproducible``): with every core the PathSolver's weakest
paths vary from run to run, and a point the two solves reach differently would be an error of the
model that this test does not mean to measure."""

import csv
import json

import numpy as np
import pytest

from owrt import calibration, comparison, plan, points, rt
from owrt.cli import main
from owrt.compile import compile_scene
from owrt.frame import SceneFrame
from owrt.radio import make_request
from owrt.spec import make_spec
from tests.conftest import monaco_options

CENTRE = (43.7360, 7.4190)
SECTOR = {"name": "s1", "latitude": CENTRE[0], "longitude": CENTRE[1], "height_agl": 30.0, "power_dbm": 43.0,
          "azimuth_deg": 200.0, "downtilt_deg": 4.0}  # fmt: skip
SOLVER = {"frequency_hz": 3.5e9, "pattern": "tr38901", "max_depth": 2, "samples_per_tx": 10**5}
SENSITIVITY_DBM = -120.0  # what the drive test's receiver records
NOISE_DB, OFFSET_DB, AZIMUTH_ERROR_DEG = 8.0, 6.0, 15.0


@pytest.fixture(scope="module")
def one_thread():
    rt.set_threads(1)
    yield
    rt.set_threads(None)


@pytest.fixture(scope="module")
def monaco_1km(scene_cache):
    options = {**monaco_options(), "radius_m": 1000.0}
    del options["terrain_resolution_m"]
    return compile_scene(make_spec(**options), cache_dir=scene_cache).path


@pytest.fixture(scope="module")
def route(tmp_path_factory):
    """2,000 points 0.9 m apart along a street-level line 300 m south of the sector, 1.8 km long: its
    boresight (200 degrees) crosses it 110 m west of the mast, its east end lies 92 degrees off it."""
    frame = SceneFrame(*CENTRE, 0.0, 1000.0)
    ends = [[float(v) for v in frame.to_geographic(east, -300.0)[:2]] for east in (-900.0, 900.0)]
    path = tmp_path_factory.mktemp("route") / "route.geojson"
    path.write_text(json.dumps({"type": "LineString", "coordinates": ends}))
    given, _ = points.read_route(path, 0.9)
    return points.make_points(given[:2000])


def drive_test(scene, route, path, *, azimuth_deg, offset_db, noise_db, seed=3):
    """The PathSolver's RSS of the sector turned to ``azimuth_deg`` at the route's points, plus
    ``offset_db`` and Gaussian noise of ``noise_db``, where the receiver records it."""
    rows, _ = points.solve(make_request([{**SECTOR, "azimuth_deg": azimuth_deg}], **SOLVER), scene, route)
    recorded = [r for r in rows if r["rss_dbm"] is not None and r["rss_dbm"] >= SENSITIVITY_DBM]
    noise = np.random.default_rng(seed).normal(0.0, noise_db, len(recorded))
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["name", "latitude", "longitude", "rss_dbm"])
        for row, error in zip(recorded, noise):
            writer.writerow([row["point"], row["latitude"], row["longitude"], row["rss_dbm"] + offset_db + error])
    return path


def test_calibration_finds_the_offset_and_azimuth_of_a_synthetic_drive_test(monaco_1km, route, one_thread, tmp_path):
    measured = drive_test(monaco_1km, route, tmp_path / "drive.csv", azimuth_deg=SECTOR["azimuth_deg"] +
                          AZIMUTH_ERROR_DEG, offset_db=OFFSET_DB, noise_db=NOISE_DB)  # fmt: skip
    args = ["calibrate", "--measurements", str(measured), "--scene", str(monaco_1km), "--frequency", "3.5e9",
            "--pattern", "tr38901", "--tx-lat", str(CENTRE[0]), "--tx-lon", str(CENTRE[1]), "--tx-height-agl", "30",
            "--power-dbm", "43", "--azimuth", "200", "--downtilt", "4", "--max-depth", "2", "--samples-per-tx", "1e5",
            "--reproducible", "--output", str(tmp_path / "out")]  # fmt: skip
    assert main(args) == 0
    result = json.loads((tmp_path / "out" / calibration.CALIBRATION_FILE).read_text())
    fitted = result["transmitters"]["tx0"]
    assert fitted["offset_db"] == pytest.approx(OFFSET_DB, abs=1.0)
    assert fitted["azimuth_error_deg"] == pytest.approx(AZIMUTH_ERROR_DEG, abs=5.0)
    held_out = result["held_out"]
    assert held_out["count"] > 300 and result["fitted"]["count"] > 300
    assert held_out["after"]["rmse_db"] == pytest.approx(NOISE_DB, abs=1.0)
    assert held_out["before"]["rmse_db"] > held_out["after"]["rmse_db"] + 1.0
    assert abs(held_out["after"]["mean_error_db"]) < 1.0

    # the calibrated sector, as owrt plan and owrt radiomap --transmitters read it
    sites = tmp_path / "out" / calibration.SITES_FILE
    (sector,) = plan.site_transmitters(plan.read_sites(sites))
    assert sector["azimuth_deg"] == pytest.approx(200.0 + fitted["azimuth_error_deg"], abs=1e-9)
    assert sector["downtilt_deg"] == pytest.approx(4.0 + fitted["downtilt_error_deg"], abs=1e-9)
    assert sector["power_dbm"] == pytest.approx(43.0 + fitted["offset_db"], abs=1e-9)
    assert sector["pattern"] is None and sector["name"] == "tx0"

    # and solved again from that file, the whole drive test scores as the calibration said
    solved = ["points", str(measured), "--scene", str(monaco_1km), "--transmitters", str(sites), "--frequency", "3.5e9",
              "--pattern", "tr38901", "--max-depth", "2", "--samples-per-tx", "1e5", "--reproducible"]  # fmt: skip
    assert main([*solved, "--output", str(tmp_path / "p")]) == 0
    compared = ["compare", "--measurements", str(measured), "--points", str(tmp_path / "p" / "points.csv")]
    assert main([*compared, "--output", str(tmp_path / "c")]) == 0
    overall = json.loads((tmp_path / "c" / "compare.json").read_text())["overall"]
    halves = [result[h]["after"] for h in ("fitted", "held_out")]
    combined = np.sqrt(sum(h["count"] * h["rmse_db"] ** 2 for h in halves) / sum(h["count"] for h in halves))
    assert overall["count"] == sum(h["count"] for h in halves)
    assert overall["rmse_db"] == pytest.approx(combined, abs=0.05)


def test_calibration_without_perturbations_leaves_the_sector_alone(monaco_1km, route, one_thread, tmp_path):
    measured = drive_test(
        monaco_1km, route, tmp_path / "clean.csv", azimuth_deg=SECTOR["azimuth_deg"], offset_db=0.0, noise_db=0.0
    )
    result = calibration.calibrate(make_request([SECTOR], **SOLVER), monaco_1km, comparison.read_measurements(measured))
    fitted = result["transmitters"]["s1"]
    assert abs(fitted["offset_db"]) <= 0.3 and abs(fitted["azimuth_error_deg"]) <= 1.0
    assert abs(fitted["downtilt_error_deg"]) <= 1.0
    assert result["held_out"]["after"]["rmse_db"] < 0.05  # the paths are the truth's own


def test_two_sectors_of_a_scanner_drive_test_are_fitted_apart(monaco_1km, route, one_thread, tmp_path):
    """A scanner's drive test (each cell's RSS logged at every other route point, named by its ``cell``):
    two sectors of the mast, one turned +15 degrees with +6 dB, the other -10 degrees with -3 dB; each
    transmitter is fitted on its own rows only."""
    sectors = [{**SECTOR, "name": "s1"}, {**SECTOR, "name": "s2", "azimuth_deg": 160.0}]
    truth = [{**sectors[0], "azimuth_deg": 215.0, "power_dbm": 49.0}, {**sectors[1], "azimuth_deg": 150.0,
                                                                        "power_dbm": 40.0}]  # fmt: skip
    rows, _ = points.solve(make_request(truth, **SOLVER), monaco_1km, route[::2])
    noise = np.random.default_rng(4).normal(0.0, NOISE_DB, len(rows))
    lines = ["name,latitude,longitude,rss_dbm,cell"]
    for row, error in zip(rows, noise):
        if row["rss_dbm"] is not None and row["rss_dbm"] >= SENSITIVITY_DBM:
            lines.append(f"{row['point']}-{row['transmitter']},{row['latitude']!r},{row['longitude']!r},"
                         f"{float(row['rss_dbm'] + error)!r},{row['transmitter']}")  # fmt: skip
    (tmp_path / "scanner.csv").write_text("\n".join(lines) + "\n")
    measured = comparison.read_measurements(tmp_path / "scanner.csv")
    result = calibration.calibrate(make_request(sectors, **SOLVER), monaco_1km, measured)
    fitted = result["transmitters"]
    # measured: s1 +6.5 dB and +16.3 degrees, s2 -3.1 dB and -8.9 degrees over 529 and 509 rows, held out 7.9 dB
    assert fitted["s1"]["offset_db"] == pytest.approx(6.0, abs=1.5)
    assert fitted["s1"]["azimuth_error_deg"] == pytest.approx(15.0, abs=5.0)
    assert fitted["s2"]["offset_db"] == pytest.approx(-3.0, abs=1.5)
    assert fitted["s2"]["azimuth_error_deg"] == pytest.approx(-10.0, abs=5.0)
    assert result["held_out"]["after"]["rmse_db"] == pytest.approx(NOISE_DB, abs=1.0)
    calibrated = {t["name"]: t for t in result["calibrated"]}
    assert calibrated["s2"]["azimuth_deg"] == pytest.approx(160.0 + fitted["s2"]["azimuth_error_deg"])


def test_the_paths_reweighted_are_the_pattern_solved(monaco_1km, route, one_thread):
    """An isotropic solve with the tr38901 pattern applied to each path afterwards against tr38901 solves
    at 300 points of the route, the antenna turned 50 degrees in azimuth (measured: median 3e-6, p95 0.03,
    max 0.10 dB) and also tilted 6 degrees more (1e-5, 0.19, 0.92 dB): the turned antenna's V lies a
    little askew of the isotropic one's, which changes the reflections (the line of sight is exact)."""
    few = route[::7][:300]
    _, arrays = points.solve(make_request([SECTOR], **{**SOLVER, "pattern": "iso"}), monaco_1km, few)
    paths = calibration._Paths(arrays, 0, np.ones(len(few), bool))
    for (azimuth_deg, downtilt_deg), p95_db, max_db in (((250.0, 4.0), 0.1, 0.3), ((250.0, 10.0), 0.3, 1.5)):
        turned = {**SECTOR, "azimuth_deg": azimuth_deg, "downtilt_deg": downtilt_deg}
        rows, _ = points.solve(make_request([turned], **SOLVER), monaco_1km, few)
        gain_db = paths.gain_db("tr38901", "V", np.array([[azimuth_deg, downtilt_deg]]))[0]
        solved = np.array([-np.inf if r["path_gain_db"] is None else r["path_gain_db"] for r in rows])
        assert np.isfinite(solved).sum() > 100
        np.testing.assert_array_equal(np.isfinite(gain_db), np.isfinite(solved))
        finite = np.isfinite(solved)
        error = np.abs(gain_db[finite] - solved[finite])
        assert np.median(error) < 1e-3 and np.percentile(error, 95) < p95_db and error.max() < max_db


def test_bad_calibration_input_names_the_field(monaco_1km, tmp_path):
    path = tmp_path / "far.csv"
    path.write_text("latitude,longitude,rss_dbm\n43.736,7.419,-70\n43.70,7.30,-90\n")
    request = make_request([SECTOR], **SOLVER)
    with pytest.raises(ValueError, match="measurements line 3: lies outside the scene square"):
        calibration.calibrate(request, monaco_1km, comparison.read_measurements(path))
    with pytest.raises(ValueError, match="scene: '/nowhere' is not a compiled owrt scene"):
        calibration.calibrate(request, "/nowhere", comparison.read_measurements(path))
    with pytest.raises(ValueError, match="fit: must be some of"):
        calibration.calibrate(request, monaco_1km, comparison.read_measurements(path), fit=("tilt",))
    both = ["radiomap", "--scene", str(monaco_1km), "--frequency", "3.5e9", "--output", str(tmp_path / "m.tif"),
            "--transmitters", str(path), "--tx-lat", "43.736"]  # fmt: skip
    assert main([*both, "--tx-lon", "7.419", "--tx-height-agl", "20"]) == 2  # a file or the flags, not both
    assert main(both[:-2]) == 2  # a measurement file is not a sites file
    assert not (tmp_path / "m.tif").exists()
    path.write_text("latitude,longitude,rss_dbm,cell\n43.736,7.419,-70,s9\n")
    with pytest.raises(ValueError, match=r"measurements line 2\.cell: 's9' is not a transmitter"):
        calibration.calibrate(request, monaco_1km, comparison.read_measurements(path))
