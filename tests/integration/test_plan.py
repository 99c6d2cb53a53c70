"""Plans through owrt: two isotropic sites in free space against Friis (best server on the bisector,
SINR cell by cell), and ``owrt plan`` on real Monaco data cross-checked against its own site maps."""

import json
import subprocess
import sys

import numpy as np
import pytest
import rasterio
from pyproj import CRS, Transformer

from owrt import linkbudget, plan
from owrt.frame import SceneFrame
from tests.conftest import DATA, ROOT, data_file
from tests.integration.test_analytic import C, cell_mean_db

FREQUENCY_HZ = 3.5e9
TX_HEIGHT_M, RX_HEIGHT_M, CELL_M = 10.0, 1.5, 5.0
POWER_DBM = -25.0  # the far site and the noise (-101 dBm over 20 MHz, NF 7 dB) both count: RSS -100 to -60 dBm
CENTRE = (43.736, 7.419)
FREE_SPACE = {"buildings": "none", "surfaces": "none", "terrain": "none", "terrain_resolution_m": CELL_M}


def read(path):
    with rasterio.open(path) as dataset:
        return dataset.read()[:, ::-1], list(dataset.descriptions), dataset.tags(), dataset  # rows south to north


def two_sites(tmp_path_factory, b_sector=None, **link):
    """Two isotropic sites 100 m apart in free space (B's sector with ``b_sector`` on top), run."""
    frame = SceneFrame(*CENTRE, 0.0, 100.0)
    sites = []
    for name, east in (("A", -50.0), ("B", 50.0)):
        lon, lat, _ = frame.to_geographic(east, 0.0)
        sector = {"power_dbm": POWER_DBM, **((b_sector or {}) if name == "B" else {})}
        sites.append(
            {
                "name": name,
                "latitude": float(lat),
                "longitude": float(lon),
                "height_agl": TX_HEIGHT_M,
                "sectors": [sector],
            }
        )
    # each site's square (+-160 m) holds the whole area (+-100 m), so both sites reach every cell
    made = plan.make_plan(
        sites,
        frequency_hz=FREQUENCY_HZ,
        area={"latitude": CENTRE[0], "longitude": CENTRE[1], "radius_m": 100.0},
        site_radius_m=160.0,
        cell_size_m=CELL_M,
        rx_height_m=RX_HEIGHT_M,
        pattern="iso",
        samples_per_tx=4 * 10**6,
        max_depth=0,
        diffraction=False,
        lattices=1,
        seed=1,
        **link,
    )
    output = tmp_path_factory.mktemp("plan")
    summary = plan.run(made, FREE_SPACE, output, cache_dir=output / "scenes")
    return made, output, summary


@pytest.fixture(scope="module")
def free_space_plan(tmp_path_factory):
    return two_sites(tmp_path_factory)


def test_two_equal_sites_in_free_space_meet_on_the_bisector_and_give_the_analytic_sinr(free_space_plan):
    made, output, summary = free_space_plan
    bands, names, tags, _ = read(output / "plan.tif")
    assert names == ["rss", "server", "sinr", "covered", "rsrp", "rsrq", "throughput", "coverage_probability"]
    rss, server, sinr, covered, rsrp, rsrq, throughput, probability = bands
    east, north = (a.reshape(rss.shape) for a in made.grid().cell_centres())
    assert np.isfinite(rss).all() and np.isfinite(server).all()

    def friis(site_east):
        return (
            cell_mean_db(
                lambda e, n: (
                    (C / FREQUENCY_HZ / (4 * np.pi)) ** 2
                    / ((e - site_east) ** 2 + n**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
                ),
                east,
                north,
                CELL_M,
            )
            + POWER_DBM
        )

    a, b = friis(-50.0), friis(50.0)
    # best server: A west of the bisector (east = 0), B east of it; only the cells along it (their centres
    # 2.5 m from it) may go either way with the lattice noise
    far = np.abs(east) > CELL_M
    assert (server[far] == np.where(east[far] < 0, 0, 1)).all()
    assert ((server == 0) == (east < 0)).mean() > 0.99
    noise_mw = 10 ** (made.noise_dbm / 10)
    assert made.noise_dbm == pytest.approx(-173.98 + 73.01 + 7.0, abs=0.01)
    near, other = np.maximum(a, b), np.minimum(a, b)
    oracle = 10 * np.log10(10 ** (near / 10) / (10 ** (other / 10) + noise_mw))
    error = np.abs(sinr - oracle)
    # measured: median 0.013 dB, p95 0.10, max 0.26 over the 1,600 cells (the lattice noise of two maps;
    # 2 cells on the bisector went to the other site, whose SINR is the same there within that noise)
    assert np.median(error) < 0.2 and np.percentile(error, 95) < 0.3, (
        np.median(error),
        np.percentile(error, 95),
        error.max(),
    )
    assert np.median(np.abs(rss - near)) < 0.05
    assert json.loads(tags["sectors"])[1]["name"] == "B-1"
    # the summary says what the rasters say
    assert summary["cells"] == rss.size and summary["cells_beyond_every_square"] == 0
    assert summary["covered_fraction"] == pytest.approx(float((covered == 1).mean()))
    served = {s["name"]: s["served_km2"] for s in summary["sectors"]}
    assert served["A-1"] + served["B-1"] == pytest.approx(rss.size * CELL_M**2 / 1e6)
    assert summary["sinr_db"]["p50"] == pytest.approx(float(np.percentile(sinr, 50)), abs=1e-3)
    assert (output / "best_server.png").stat().st_size > 10_000 and (output / "sinr.png").stat().st_size > 10_000
    # the link budget's bands from the plan's own RSS and SINR (20 MHz at 30 kHz: 51 resource blocks)
    np.testing.assert_allclose(rsrp, rss - 10 * np.log10(12 * 51), atol=1e-4)
    rssi = 10 * np.log10(10 ** (a / 10) + 10 ** (b / 10) + noise_mw)
    assert np.median(np.abs(rsrq - (10 * np.log10(51) + rsrp - rssi))) < 0.05
    np.testing.assert_allclose(throughput, linkbudget.spectral_efficiency(sinr) * 20, rtol=1e-5)
    np.testing.assert_allclose(probability, linkbudget.coverage_probability(rss, -100.0, 8.0), atol=1e-6)
    assert summary["link_budget"]["resource_blocks"] == 51


def test_owrt_compare_on_a_plan_takes_the_best_server_and_names_its_sector(free_space_plan, tmp_path):
    """Measurements at 6 cell centres of the plan, 3 each side of the bisector, 2 dB under the plan's RSS:
    compare's bias is +2 dB, and each measurement counts for the sector that serves its cell."""
    from owrt import comparison
    from owrt.frame import SceneFrame

    made, output, _ = free_space_plan
    bands, _, _, _ = read(output / "plan.tif")
    east, north = (a.reshape(bands[0].shape) for a in made.grid().cell_centres())
    frame = SceneFrame(made.latitude, made.longitude, 0.0, made.radius_m)
    rows = ["latitude,longitude,rss_dbm"]
    for k in (0, 1, 2, -1, -2, -3):  # columns from the west edge, then from the east edge, on the middle row
        row, column = bands[0].shape[0] // 2, k % bands[0].shape[1]
        lon, lat, _ = frame.to_geographic(east[row, column], north[row, column])
        rows.append(f"{float(lat)!r},{float(lon)!r},{float(bands[0][row, column]) - 2.0!r}")
    (tmp_path / "drive.csv").write_text("\n".join(rows) + "\n")
    result, _ = comparison.compare(comparison.read_measurements(tmp_path / "drive.csv"), map_path=output / "plan.tif")
    assert result["overall"]["count"] == 6 and result["overall"]["mean_error_db"] == pytest.approx(2.0, abs=1e-4)
    assert {name: s["count"] for name, s in result["per_site"].items()} == {"A-1": 3, "B-1": 3}


def test_a_sector_on_another_carrier_adds_nothing_to_sinr(tmp_path_factory):
    """B on 3.6 GHz: each site's SINR is its signal over the noise alone, against Friis at its own
    frequency (median <= 0.2 dB), with a 3 dB receiver gain on both and a 2 dB feeder loss on B."""
    made, output, summary = two_sites(tmp_path_factory, {"frequency_hz": 3.6e9, "feeder_loss_db": 2.0}, rx_gain_dbi=3.0)
    (rss, server, sinr, *_), _, _, _ = read(output / "plan.tif")
    east, north = (v.reshape(rss.shape) for v in made.grid().cell_centres())
    noise_dbm = made.noise_dbm
    for index, (site_east, frequency_hz, loss_db) in enumerate(((-50.0, FREQUENCY_HZ, 0.0), (50.0, 3.6e9, 2.0))):
        signal = cell_mean_db(
            lambda e, n, site_east=site_east, frequency_hz=frequency_hz: (
                (C / frequency_hz / (4 * np.pi)) ** 2 / ((e - site_east) ** 2 + n**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
            ),
            east, north, CELL_M,
        ) + POWER_DBM + 3.0 - loss_db  # fmt: skip
        mine = server == index
        assert mine.sum() > 100
        error = np.abs(sinr[mine] - (signal[mine] - noise_dbm))
        assert np.median(error) <= 0.2, (index, np.median(error))
    assert summary["link_budget"]["carriers_hz"] == [FREQUENCY_HZ, 3.6e9]


def test_two_sites_1500_m_apart_count_beyond_their_squares(tmp_path):
    """Two isotropic sites 1,500 m apart in free space, one area of radius 1 km over both and the default
    site radius (500 m): every cell takes both sites, the far one through its far field (free space
    without a ground), and the SINR is Friis's S / (I + N) over every cell."""
    frame = SceneFrame(*CENTRE, 0.0, 1000.0)
    power_dbm = 15.0  # the far site stays above the cut-off everywhere and the noise counts: RSS -95 to -60 dBm
    sites = []
    for name, site_east in (("A", -750.0), ("B", 750.0)):
        lon, lat, _ = frame.to_geographic(site_east, 0.0)
        sites.append({"name": name, "latitude": float(lat), "longitude": float(lon), "height_agl": TX_HEIGHT_M,
                      "sectors": [{"power_dbm": power_dbm}]})  # fmt: skip
    made = plan.make_plan(
        sites,
        frequency_hz=FREQUENCY_HZ,
        area={"latitude": CENTRE[0], "longitude": CENTRE[1], "radius_m": 1000.0},
        cell_size_m=10.0,
        rx_height_m=RX_HEIGHT_M,
        pattern="iso",
        samples_per_tx=10**5,
        max_depth=0,
        diffraction=False,
        lattices=1,
    )
    assert made.site_radius_m == 500.0 and made.far_field == "itm"
    summary = plan.run(made, {**FREE_SPACE, "terrain_resolution_m": 10.0}, tmp_path, cache_dir=tmp_path / "scenes")
    (rss, server, sinr, *_), _, _, _ = read(tmp_path / "plan.tif")
    east, north = (a.reshape(rss.shape) for a in made.grid().cell_centres())

    def friis(site_east):
        return power_dbm + cell_mean_db(
            lambda e, n: (C / FREQUENCY_HZ / (4 * np.pi)) ** 2
            / ((e - site_east) ** 2 + n**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2),
            east, north, 10.0,
        )  # fmt: skip

    a, b = friis(-750.0), friis(750.0)
    noise_mw = 10 ** (made.noise_dbm / 10)
    oracle = 10 * np.log10(10 ** (np.maximum(a, b) / 10) / (10 ** (np.minimum(a, b) / 10) + noise_mw))
    assert np.isfinite(sinr).all()
    error = np.abs(sinr - oracle)
    # measured: median 5e-5 dB, p95 2e-4, max 0.004 (the exact line of sight in each square, Friis beyond)
    assert np.median(error) <= 0.2 and np.percentile(error, 95) <= 0.5, (np.median(error), np.percentile(error, 95))
    assert ((server == 0) == (east < 0))[np.abs(east) > 10].all()
    far = summary["far_field"]
    assert far["model"] == "itm" and far["cells_served_from_far_field"] == rss.size - 2 * 75 * 100  # beyond both
    for sector in summary["sectors"]:  # beyond its square (+-500 m) each site reaches the rest of the area
        assert sector["far_field_cells"] == rss.size - 75 * 100  # its square holds 750 x 1,000 m of the area
        assert sector["reaches_area_edge"] and sector["reach_m"] > 1700.0
        assert abs(sector["edge_step_db"]["p50"]) < 0.05  # both models are free space at the square's edge


MONACO_SITES = """site,latitude,longitude,height_agl,azimuth_deg,downtilt_deg,power_dbm
harbour,43.7355,7.4215,25,0,4,40
harbour,43.7355,7.4215,25,120,4,40
harbour,43.7355,7.4215,25,240,4,40
palace,43.7310,7.4205,15,30,6,40
palace,43.7310,7.4205,15,150,6,40
palace,43.7310,7.4205,15,270,6,40
nice,43.7000,7.2700,30,0,0,40
"""


def test_owrt_plan_on_monaco_agrees_with_its_own_site_maps(tmp_path):
    sites = tmp_path / "sites.csv"
    sites.write_text(MONACO_SITES)
    command = [
        sys.executable,
        "-m",
        "owrt.cli",
        "plan",
        str(sites),
        "--output",
        str(tmp_path / "out"),
        "--frequency",
        "3.5e9",
        "--site-radius",
        "150",
        "--cell-size",
        "5",
        "--samples",
        "2e5",
        "--max-depth",
        "1",
        "--no-diffraction",
        "--lattices",
        "1",
        "--far-field",
        "none",
        "--area-lat",
        "43.7335",
        "--area-lon",
        "7.4210",
        "--area-radius",
        "300",
        "--buildings",
        str(data_file("monaco/monaco-latest.osm.pbf")),
        "--terrain-source",
        str(DATA / "monaco/N43E007.hgt.zip"),
        "--terrain-resolution",
        "5",
        "--device",
        "cpu",
    ]
    first = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "left out 1 site(s) beyond the plan's reach: nice" in first.stderr
    assert "site 2/2 palace" in first.stderr and "solve" in first.stderr
    bands, _, tags, dataset = read(tmp_path / "out" / "plan.tif")
    rss, server, sinr, covered = bands[:4]
    sectors = json.loads(tags["sectors"])
    assert [s["name"] for s in sectors] == ["harbour-1", "harbour-2", "harbour-3", "palace-1", "palace-2", "palace-3"]
    # a sample of plan cells, placed by pyproj from the plan file's own CRS, against the site maps read
    # at the same longitude and latitude: the best server, its RSS and the SINR from the tags' noise
    to_lonlat = Transformer.from_crs(CRS.from_wkt(dataset.crs.to_wkt()), "EPSG:4326", always_xy=True)
    rows, columns = np.nonzero(np.isfinite(rss))
    pick = np.random.default_rng(3).choice(len(rows), 300, replace=False)
    n = rss.shape[0]
    x = dataset.transform.c + (columns[pick] + 0.5) * dataset.transform.a
    y = dataset.transform.f - (n - 1 - rows[pick] + 0.5) * dataset.transform.a
    lon, lat = to_lonlat.transform(x, y)
    site_maps = sorted((tmp_path / "out" / "sites").glob("*/map.tif"))
    assert [p.parent.name.split("-")[0] for p in site_maps] == ["harbour", "palace"]
    heard = np.zeros((6, len(pick)))
    for k, path in enumerate(site_maps):
        with rasterio.open(path) as site:
            sx, sy = Transformer.from_crs("EPSG:4326", CRS.from_wkt(site.crs.to_wkt()), always_xy=True).transform(
                lon, lat
            )
            inside = (np.abs(sx) < 150) & (np.abs(sy) < 150)
            values = np.array(list(site.sample(zip(sx, sy), indexes=[1, 2, 3]))).T
            heard[3 * k : 3 * k + 3] = np.where(inside & np.isfinite(values), 10 ** (values / 10), 0.0)
    assert (server[rows[pick], columns[pick]] == heard.argmax(axis=0)).all()
    assert np.allclose(rss[rows[pick], columns[pick]], 10 * np.log10(heard.max(axis=0)), atol=1e-3)
    interference = heard.sum(axis=0) - heard.max(axis=0) + 10 ** (float(tags["noise_dbm"]) / 10)
    assert np.allclose(sinr[rows[pick], columns[pick]], 10 * np.log10(heard.max(axis=0) / interference), atol=1e-3)
    # a rerun finds every site's map and solves nothing
    second = subprocess.run(command, capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert second.returncode == 0 and "solve" not in second.stderr, second.stderr


def test_far_field_on_monaco_terrain_against_itm_on_each_cells_own_profile(tmp_path):
    """Monaco's two sites of MONACO_SITES (one isotropic sector each, R = 150 m) and two whose square
    misses the area, counted through their far field alone (nothing compiled for them): a 100 m mast
    on the hill below La Turbie, 2 km away (at 20 m a crest 200 m in front blocks it by 51 m: ITM
    192 dB), and Nice, 12 km west behind Mont Boron (ITM 234-240 dB, far below the cut-off). Each
    cell a site's far field serves, against ITM on that cell's own straight profile from the DEM
    plus the sector's clutter offset (the polar grid's interpolation is the difference); the reach."""
    from owrt import farfield
    from owrt.sources.dem import read_dem

    hgt = str(DATA / "monaco/N43E007.hgt.zip")
    sites = [
        {"name": name, "latitude": lat, "longitude": lon, "height_agl": h, "sectors": [{"power_dbm": 40.0}]}
        for name, lat, lon, h in (("harbour", 43.7355, 7.4215, 25.0), ("palace", 43.7310, 7.4205, 15.0),
                                  ("turbie", 43.7450, 7.4000, 100.0), ("nice", 43.7000, 7.2700, 30.0))
    ]  # fmt: skip
    made = plan.make_plan(
        sites, frequency_hz=FREQUENCY_HZ, area={"latitude": 43.7335, "longitude": 7.4210, "radius_m": 300.0},
        site_radius_m=150.0, cell_size_m=5.0, pattern="iso", samples_per_tx=2 * 10**5, max_depth=1,
        diffraction=False, lattices=1,
    )  # fmt: skip
    assert [s.name for s in made.sites] == ["harbour", "palace", "turbie", "nice"] and not made.skipped
    assert [made.ray_traced(s) for s in made.sites] == [True, True, False, False]
    scene = {"buildings": (data_file("monaco/monaco-latest.osm.pbf"),), "terrain_source": (hgt,),
             "terrain_resolution_m": 5.0}  # fmt: skip
    summary = plan.run(made, scene, tmp_path, cache_dir=tmp_path / "scenes")
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "sites").iterdir()) == ["harbour", "palace"]
    (rss, server, *_), _, tags, _ = read(tmp_path / "plan.tif")
    east, north = (a.reshape(rss.shape) for a in made.grid().cell_centres())
    by_name = {s["name"]: s for s in summary["sectors"]}
    assert by_name["nice-1"]["far_field_cells"] == 0 and by_name["nice-1"]["reach_m"] == 0.0
    turbie = by_name["turbie-1"]
    assert turbie["far_field_cells"] > 0.5 * rss.size and 1_500 < turbie["reach_m"] < 2_600
    assert summary["far_field"]["edge_step_db"]["cells"] > 0
    # the sites off the area have no ring of their own: they take the median of the two ray-traced offsets
    offsets = [by_name[f"{name}-1"]["clutter_offset_db"] for name in ("harbour", "palace", "turbie", "nice")]
    assert offsets[2] == offsets[3] == pytest.approx(np.median(offsets[:2]))
    # the cells each site's far field serves: outside every square, or a site's far field beating it
    dem = read_dem((hgt,), made.frame.lonlat_bounds(margin_m=13_000.0))
    lon_lat = lambda e, n: made.frame.to_geographic(e, n)[:2]  # noqa: E731
    sectors = json.loads(tags["sectors"])
    errors = []
    for index, site in enumerate(made.sites):
        site_east, site_north, _ = made.frame.to_local(site.longitude, site.latitude)
        square = (np.abs(east - site_east) > 150.0) | (np.abs(north - site_north) > 150.0)
        rows, columns = np.nonzero((server == index) & square & np.isfinite(rss))
        assert sectors[index]["site"] == site.name
        pick = np.random.default_rng(index).choice(len(rows), min(60, len(rows)), replace=False)
        for r, c in zip(rows[pick], columns[pick]):
            d = float(np.hypot(east[r, c] - site_east, north[r, c] - site_north))
            points = max(int(np.ceil(d / 25.0)), 10)
            t = np.linspace(0.0, 1.0, points + 1)
            ground = dem.sample(
                *lon_lat(site_east + t * (east[r, c] - site_east), site_north + t * (north[r, c] - site_north))
            )
            loss = farfield.itm_loss_db(ground, d / points, site.height_agl, 1.5, FREQUENCY_HZ)
            expected = 40.0 - loss + sectors[index]["clutter_offset_db"]  # isotropic: 0 dBi toward every cell
            errors.append(abs(rss[r, c] - expected))
    errors = np.array(errors)
    assert len(errors) > 60
    # measured over 180 cells: median 4e-6 dB (along a radial at line of sight ITM is free space, which is
    # linear in log distance), p90 0.97, max 24 dB (a terrain shadow's edge between two radials 1 degree apart)
    assert np.median(errors) < 1.0 and np.percentile(errors, 90) < 3.0, (np.median(errors), np.percentile(errors, 90))
