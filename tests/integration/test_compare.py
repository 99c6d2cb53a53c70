"""owrt compare: measurements joined with a real Monaco radio map (and with points), its statistics against
a hand computation on 10 rows, the report's files, and bad measurement files named by line and column."""

import csv
import json
import math
import statistics as hand

import numpy as np
import pytest
import rasterio
from pyproj import CRS, Transformer

from owrt import comparison, radio
from owrt.cli import main
from owrt.errors import SourceDataError

ERRORS_DB = [3.0, -2.0, 5.0, 0.5, -7.0, 1.0, 2.0, -4.0, 6.0, -1.5]  # predicted - measured, by hand
TXS = [
    {"name": "a", "latitude": 43.7365, "longitude": 7.4200, "height_agl": 25.0, "power_dbm": 40.0},
    {"name": "b", "latitude": 43.7350, "longitude": 7.4175, "height_agl": 20.0, "power_dbm": 35.0},
]


@pytest.fixture(scope="module")
def monaco_map(monaco_bounded_dir, tmp_path_factory):
    request = radio.make_request(TXS, frequency_hz=3.5e9, cell_size_m=10.0, samples_per_tx=10**5, metric="rss")
    directory = tmp_path_factory.mktemp("map") / "map"
    radio.publish(request, monaco_bounded_dir, directory, png=False, in_building=True)
    return directory / radio.MAP_FILE


def cells(map_path):
    """Each cell's centre (longitude, latitude), its a and b values and its in-building flag, flattened."""
    with rasterio.open(map_path) as dataset:
        names = list(dataset.descriptions)
        values = dataset.read()
        rows, columns = np.mgrid[0 : dataset.height, 0 : dataset.width]
        x, y = dataset.transform * (columns.ravel() + 0.5, rows.ravel() + 0.5)
        to_lonlat = Transformer.from_crs(CRS.from_wkt(dataset.crs.to_wkt()), "EPSG:4326", always_xy=True)
        lon, lat = to_lonlat.transform(x, y)
    with rasterio.open(map_path.parent / "in_building.tif") as flags:
        indoor = flags.read(1).ravel() == 1
    bands = {n: values[names.index(n)].ravel() for n in ("a", "b")}
    return np.asarray(lon), np.asarray(lat), bands, indoor


def write_measurements(path, rows, column="rss_dbm"):
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, ["latitude", "longitude", column, "cell"])
        writer.writeheader()
        writer.writerows(rows)
    return path


def test_statistics_match_a_hand_computation_on_10_rows(monaco_map, tmp_path):
    lon, lat, bands, indoor = cells(monaco_map)
    valued = np.flatnonzero(np.isfinite(bands["a"]) & np.isfinite(bands["b"]))
    chosen = valued[np.linspace(0, len(valued) - 1, 10).astype(int)]
    rows, predicted = [], []
    for k, (index, error) in enumerate(zip(chosen, ERRORS_DB)):
        cell = "ab"[k % 2]
        predicted.append(float(bands[cell][index]))
        rows.append({"latitude": lat[index], "longitude": lon[index], "rss_dbm": predicted[-1] - error, "cell": cell})
    building = int(np.flatnonzero(indoor)[0])
    rows.append({"latitude": lat[building], "longitude": lon[building], "rss_dbm": -80.0, "cell": ""})
    rows.append({"latitude": 43.70, "longitude": 7.40, "rss_dbm": -80.0, "cell": ""})  # kilometres away
    path = write_measurements(tmp_path / "drive.csv", rows)

    assert (
        main(["compare", "--measurements", str(path), "--map", str(monaco_map), "--output", str(tmp_path / "r")]) == 0
    )
    report = json.loads((tmp_path / "r" / "compare.json").read_text())
    assert report["status"] == {"joined": 10, "outside": 1, "in_building": 1, "no_value": 0}
    overall = report["overall"]
    # by hand: sum 3.0, sum of squares 146.5, sum of |e| 32, sorted |e| 0.5 1 1.5 2 2 3 4 5 6 7
    assert overall["count"] == 10
    assert overall["mean_error_db"] == pytest.approx(0.3, abs=1e-5)
    assert overall["rmse_db"] == pytest.approx(math.sqrt(14.65), abs=1e-5)
    assert overall["std_error_db"] == pytest.approx(math.sqrt(14.65 - 0.09), abs=1e-5)
    assert overall["mae_db"] == pytest.approx(3.2, abs=1e-5)
    assert overall["abs_error_db"] == pytest.approx({"p50": 2.5, "p95": 6.55, "max": 7.0}, abs=1e-5)
    measured = [r["rss_dbm"] for r in rows[:10]]
    assert overall["correlation"] == pytest.approx(hand.correlation(predicted, measured), abs=1e-6)
    assert overall["grade"] == "very good"
    site_a = report["per_site"]["a"]  # rows 0, 2, 4, 6, 8: errors 3, 5, -7, 2, 6
    assert site_a["count"] == 5 and site_a["mean_error_db"] == pytest.approx(1.8, abs=1e-5)
    assert site_a["rmse_db"] == pytest.approx(math.sqrt((9 + 25 + 49 + 4 + 36) / 5), abs=1e-5)
    table = list(csv.DictReader((tmp_path / "r" / "compare.csv").open()))
    assert [float(t["error_db"]) for t in table[:10]] == pytest.approx(ERRORS_DB, abs=1e-4)
    assert [t["status"] for t in table[10:]] == ["in_building", "outside"]
    for name in comparison.REPORT_FILES[2:]:
        assert (tmp_path / "r" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_points_are_joined_by_name_and_rsrp_needs_the_channel(monaco_bounded_dir, tmp_path):
    """The same file gives owrt points its receivers and owrt compare its measurements; without a cell
    each measurement takes its strongest transmitter. RSRP is compared with RSS less 10 log10(12 N_RB)."""
    rng = np.random.default_rng(2)
    lon0, lat0 = 7.4190, 43.7360
    given = [
        {"latitude": lat0 + dy, "longitude": lon0 + dx, "rsrp_dbm": -90.0 + k, "cell": ""}
        for k, (dx, dy) in enumerate(rng.uniform(-0.0015, 0.0015, (6, 2)))
    ]
    path = write_measurements(tmp_path / "drive.csv", given, "rsrp_dbm")
    tx_args = []
    for tx in TXS:
        tx_args += ["--tx-lat", str(tx["latitude"]), "--tx-lon", str(tx["longitude"])]
        tx_args += ["--tx-height-agl", str(tx["height_agl"])]
    solved = [
        "points",
        str(path),
        "--scene",
        str(monaco_bounded_dir),
        "--frequency",
        "3.5e9",
        "--samples-per-tx",
        "1e5",
    ]
    assert main([*solved, *tx_args, "--output", str(tmp_path / "p")]) == 0
    compared = ["compare", "--measurements", str(path), "--points", str(tmp_path / "p" / "points.csv")]
    with pytest.raises(SystemExit):  # argparse: --output is required
        main(compared)
    assert main([*compared, "--output", str(tmp_path / "r")]) == 2  # RSRP without the channel
    assert not (tmp_path / "r").exists()
    channel = ["--bandwidth", "20e6", "--subcarrier-spacing", "30e3"]  # 51 resource blocks
    assert main([*compared, *channel, "--output", str(tmp_path / "r")]) == 0
    report = json.loads((tmp_path / "r" / "compare.json").read_text())
    points = list(csv.DictReader((tmp_path / "p" / "points.csv").open()))
    for k, row in enumerate(csv.DictReader((tmp_path / "r" / "compare.csv").open())):
        mine = [float(p["rss_dbm"]) for p in points if p["point"] == str(k + 1) and p["rss_dbm"]]
        if mine:
            assert row["status"] == "joined"
            assert float(row["predicted_dbm"]) == pytest.approx(max(mine) - 10 * math.log10(12 * 51), abs=1e-6)
        else:
            assert row["status"] == "no_value"
    assert report["status"]["joined"] + report["status"]["no_value"] == 6


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("latitude,longitude\n43.7,7.4\n", "one of rss_dbm or rsrp_dbm"),
        ("latitude,longitude,rss_dbm\n43.7,7.4,-80\n43.7,7.4,nan\n", "line 3: rss_dbm"),
        ("latitude,longitude,rss_dbm\n43.7,7.4,-80\n91,7.4,-80\n", "line 3: latitude"),
        ("latitude,longitude,rss_dbm,height_agl\n43.7,7.4,-80,-2\n", "line 2: height_agl"),
        ("latitude,longitude,rss_dbm\n", "has no measurements"),
    ],
)
def test_bad_measurement_files_name_the_line_and_column(tmp_path, text, message):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(SourceDataError, match=message):
        comparison.read_measurements(path)
