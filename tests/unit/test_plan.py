"""Sites as planners keep them (GeoJSON, CSV) and the plan's checks: each error names its field."""

import json

import pytest

from owrt import plan
from owrt.errors import InvalidSpecError, SourceDataError

SITE = {
    "name": "S1",
    "latitude": 43.736,
    "longitude": 7.419,
    "height_agl": 25.0,
    "sectors": [{"azimuth_deg": 0}, {"azimuth_deg": 120}, {"azimuth_deg": 240}],
}


def test_a_csv_of_sector_rows_groups_into_sites(tmp_path):
    path = tmp_path / "sites.csv"
    path.write_text(
        "site,latitude,longitude,height_agl,azimuth_deg,downtilt_deg,power_dbm\n"
        "A,43.736,7.419,25,0,4,43\nA,43.736,7.419,25,120,4,43\nB,43.738,7.421,30,90,,\n"
    )
    sites = plan.read_sites(path)
    assert [s["name"] for s in sites] == ["A", "B"]
    assert sites[0]["sectors"] == [
        {"azimuth_deg": 0.0, "downtilt_deg": 4.0, "power_dbm": 43.0},
        {"azimuth_deg": 120.0, "downtilt_deg": 4.0, "power_dbm": 43.0},
    ]
    made = plan.make_site("sites.1", sites[1])
    assert made.sectors == (plan.Sector(90.0, 0.0, 43.0),) and made.sector_names() == ["B-1"]
    path.write_text("site,latitude,longitude,height_agl\nA,43.736,7.419,25\nA,43.737,7.419,25\n")
    with pytest.raises(InvalidSpecError, match="line 3: site 'A' has another position"):
        plan.read_sites(path)
    path.write_text(
        "\ufeffsite,latitude,longitude,height_agl\nA,43.736,7.419,25\n", encoding="utf-8"
    )  # a spreadsheet's BOM
    assert plan.read_sites(path)[0]["sectors"] == [{}]
    path.write_text("name,lat,lon\nA,1,2\n")
    with pytest.raises(InvalidSpecError, match="needs the columns height_agl, latitude, longitude, site"):
        plan.read_sites(path)


def test_geojson_points_with_sectors_or_one_sector_of_their_own(tmp_path):
    path = tmp_path / "sites.geojson"
    features = [
        {
            "type": "Feature",
            "geometry": {"type": "Point", "coordinates": [7.419, 43.736]},
            "properties": {"name": "A", "height_agl": 20, "sectors": SITE["sectors"]},
        },
        {
            "type": "Feature",
            "id": "B",
            "geometry": {"type": "Point", "coordinates": [7.42, 43.737]},
            "properties": {"height_agl": 12, "azimuth_deg": 45, "power_dbm": 30},
        },
    ]
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    a, b = (plan.make_site(f"sites.{i}", s) for i, s in enumerate(plan.read_sites(path)))
    assert (a.longitude, a.latitude, len(a.sectors)) == (7.419, 43.736, 3)
    assert (b.name, b.sectors) == ("B", (plan.Sector(45.0, 0.0, 30.0),))
    features[1]["id"] = 7
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    assert plan.read_sites(path)[1]["name"] == "7"
    for broken in (["not a feature"], [{"geometry": {"type": "Point", "coordinates": [7.4]}}]):
        path.write_text(json.dumps({"type": "FeatureCollection", "features": broken}))
        with pytest.raises(InvalidSpecError, match="feature 0 is not a GeoJSON Point feature"):
            plan.read_sites(path)
    features[0]["geometry"] = {"type": "LineString", "coordinates": [[0, 0], [1, 1]]}
    path.write_text(json.dumps({"type": "FeatureCollection", "features": features}))
    with pytest.raises(InvalidSpecError, match="feature 0 is a LineString, not a Point"):
        plan.read_sites(path)


@pytest.mark.parametrize(
    "change, field",
    [
        ({"sites": [{**SITE, "sectors": [{"azimuth_deg": 400}]}]}, "sites.0.sectors.0.azimuth_deg"),
        ({"sites": [{**SITE, "name": "a/b"}]}, "sites.0.name"),
        ({"sites": [{**SITE, "name": "a\n"}]}, "sites.0.name"),
        ({"sites": [{**SITE, "sectors": [90.0]}]}, "sites.0.sectors.0"),
        ({"sites": ["S1"]}, "sites.0"),
        ({"rx_height_m": 0.0}, "rx_height_m"),
        ({"seed": float("inf")}, "seed"),
        ({"sites": [SITE, SITE]}, "sites"),
        ({"sites": [{**SITE, "height_agl": -1}]}, "sites.0.height_agl"),
        ({"cell_size_m": 7.0}, "cell_size_m"),
        ({"bandwidth_hz": 0}, "bandwidth_hz"),
        ({"area": {"latitude": 43.736, "longitude": 7.419, "radius_m": 20_000}}, "area.radius_m"),
        ({"area": {"latitude": 0.0, "longitude": 0.0, "radius_m": 1000}}, "sites"),
        ({"pattern": "yagi"}, "pattern"),
        ({"samples_per_tx": 1.5}, "samples_per_tx"),
    ],
)
def test_a_bad_plan_names_its_field(change, field):
    arguments = {"sites": [SITE], "frequency_hz": 3.5e9, "site_radius_m": 500.0, **change}
    with pytest.raises(InvalidSpecError) as caught:
        plan.make_plan(**arguments)
    assert caught.value.field == field


def test_the_area_defaults_to_the_sites_and_their_squares_and_leaves_out_far_sites():
    """A site whose square misses the area counts through its far field alone, within FAR_SITE_MAX_M of
    the area (without a far field it is left out); beyond that it is left out."""
    far = {**SITE, "name": "far", "latitude": 43.80}  # 7 km north
    near = {**SITE, "name": "near", "latitude": 43.745}
    made = plan.make_plan([SITE, near], frequency_hz=3.5e9, site_radius_m=400.0)
    east, north, _ = made.frame.to_local([s.longitude for s in made.sites], [s.latitude for s in made.sites])
    assert made.radius_m == pytest.approx(abs(north).max() + 400.0)  # both squares inside, one touching the edge
    area = {"latitude": 43.736, "longitude": 7.419, "radius_m": 1000.0}
    farther = {**SITE, "name": "farther", "latitude": 43.736 + 22_000 / 111_000}  # 22 km north: 21 from the area
    made = plan.make_plan([SITE, near, far, farther], frequency_hz=3.5e9, site_radius_m=400.0, area=area)
    assert [s.name for s in made.sites] == ["S1", "near", "far"] and made.skipped == ("farther",)
    assert [made.ray_traced(s) for s in made.sites] == [True, True, False]
    alone = plan.make_plan([SITE, near, far], frequency_hz=3.5e9, site_radius_m=400.0, area=area, far_field="none")
    assert [s.name for s in alone.sites] == ["S1", "near"] and alone.skipped == ("far",)
    again = plan.make_plan(**made.arguments())
    assert (again.sites, again.radio, again.radius_m, again.clutter) == (
        made.sites,
        made.radio,
        made.radius_m,
        "ray-traced",
    )
    assert plan.make_plan([SITE], frequency_hz=3.5e9, bandwidth_hz=10e6, noise_figure_db=9).noise_dbm == pytest.approx(
        -94.98, abs=0.01
    )


def test_a_sectors_own_pattern_file_from_csv_and_geojson(tmp_path):
    """A ``pattern`` column (or sector property) names a built-in pattern or a pattern file beside the
    sites file; the sector keeps it and its map's transmitter takes it, and a site whose sectors keep
    the plan's pattern has the map request (and so the map id) it had before sectors had their own."""
    from owrt import radio
    from tests.integration.test_pattern_files import asymmetric_cuts, write

    (tmp_path / "antennas").mkdir()
    antenna = write(tmp_path / "antennas" / "panel.msi", *asymmetric_cuts())
    path = tmp_path / "sites.csv"
    path.write_text(
        "site,latitude,longitude,height_agl,azimuth_deg,pattern\n"
        "A,43.736,7.419,25,0,antennas/panel.msi\nA,43.736,7.419,25,120,iso\nA,43.736,7.419,25,240,\n"
    )
    site = plan.make_site("sites.0", plan.read_sites(path)[0])
    assert [s.pattern for s in site.sectors] == [str(antenna), "iso", None]
    request = plan.site_request(site, radio.make_request(frequency_hz=3.5e9, pattern="tr38901"))
    assert [t.pattern for t in request.transmitters] == [str(antenna), "iso", None]
    assert [g[0] for g in request.groups()] == [str(antenna), "iso", "tr38901"]
    geojson = tmp_path / "sites.geojson"
    properties = {"name": "B", "height_agl": 20, "sectors": [{"pattern": "antennas/panel.msi"}]}
    feature = {
        "type": "Feature",
        "geometry": {"type": "Point", "coordinates": [7.419, 43.736]},
        "properties": properties,
    }
    geojson.write_text(json.dumps({"type": "FeatureCollection", "features": [feature]}))
    assert plan.make_site("sites.0", plan.read_sites(geojson)[0]).sectors[0].pattern == str(antenna)
    plain = plan.site_request(plan.make_site("sites.0", SITE), radio.make_request(frequency_hz=3.5e9))
    assert {"pattern", "frequency_hz"}.isdisjoint(plain.arguments()["transmitters"][0])  # a site map's id as before
    path.write_text("site,latitude,longitude,height_agl,pattern\nA,43.736,7.419,25,missing.msi\n")
    with pytest.raises(SourceDataError, match="missing.msi"):
        plan.make_site("sites.0", plan.read_sites(path)[0])


def test_the_far_fields_limits_name_their_field():
    with pytest.raises(InvalidSpecError, match="frequency_hz: the far field's ITM covers 0.02-20 GHz"):
        plan.make_plan([SITE], frequency_hz=28e9)
    plan.make_plan([SITE], frequency_hz=28e9, far_field="none")  # no far field: any frequency the map takes
    with pytest.raises(InvalidSpecError, match=r"sites\.0\.sectors\.0\.frequency_hz: .*P\.2108 covers 0\.5-67 GHz"):
        plan.make_plan([{**SITE, "sectors": [{"frequency_hz": 0.4e9}]}], frequency_hz=3.5e9, clutter="p2108")
    with pytest.raises(InvalidSpecError, match=r"sites\.0\.height_agl: the far field's ITM takes 0\.5-3000 m"):
        plan.make_plan([{**SITE, "height_agl": 0.2}], frequency_hz=3.5e9)
    with pytest.raises(InvalidSpecError, match="clutter"):
        plan.make_plan([SITE], frequency_hz=3.5e9, clutter="urban")


def test_a_sites_scene_is_moved_onto_the_plan_grid():
    """Each site's scene centre moves by less than half a cell so that its map's cells are plan cells."""
    made = plan.make_plan(
        [SITE, {**SITE, "name": "B", "latitude": 43.7391, "longitude": 7.4233}],
        frequency_hz=3.5e9,
        area={"latitude": 43.7371, "longitude": 7.4207, "radius_m": 1003.0},
        site_radius_m=250.0,
        cell_size_m=10.0,
    )
    grid = made.grid()
    for site in made.sites:
        latitude, longitude = made.site_centre(site)
        east, north, _ = made.frame.to_local(longitude, latitude)
        true_east, true_north, _ = made.frame.to_local(site.longitude, site.latitude)
        assert abs(east - true_east) <= 5.0 and abs(north - true_north) <= 5.0
        for v in (east, north):  # the site grid's south-west corner on a plan cell's corner
            corner = (float(v) - made.site_radius_m - grid.origin_m) / grid.spacing_m
            assert corner == pytest.approx(round(corner), abs=1e-6)
