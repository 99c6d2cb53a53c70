"""Real data through each local reader: Overture (Liverpool), Overpass JSON and PBF (San Francisco), terrain files."""

import gzip
import json
import logging
import re

import numpy as np
import pytest
import shapely
from shapely.geometry import Polygon

from owrt import rt
from owrt.compile import compile_scene
from owrt.errors import SourceDataError
from owrt.frame import SceneFrame
from owrt.geometry.mesh import open_edge_count, signed_volume
from owrt.sources import read_layer
from owrt.spec import make_spec
from tests.conftest import LIVERPOOL, MONACO, SF, data_file, liverpool_options
from tests.integration.helpers import building_meshes, buildings, ground_hits, info


@pytest.fixture(scope="module")
def liverpool_dir(scene_cache):
    return compile_scene(make_spec(**liverpool_options()), cache_dir=scene_cache).path


def test_liverpool_overture_flat(liverpool_dir):
    import pyarrow.parquet as pq

    scene = rt.load_scene(liverpool_dir)
    assert {"terrain-ground", "terrain-pavement"} <= set(scene.objects)
    table = pq.read_table(data_file("liverpool/overture_buildings_liverpool.parquet"), columns=["id", "height"])
    heights = dict(zip(table.column("id").to_pylist(), table.column("height").to_pylist()))
    features = buildings(liverpool_dir)
    tagged = [f["properties"] for f in features if heights.get(f["properties"]["id"])]
    assert len(tagged) >= 15
    for props in tagged:  # flat ground: the roof is exactly the Overture height above z = 0
        assert props["top_z_m"] == pytest.approx(heights[props["id"]], abs=1e-3)
        assert props["height_source"] == "height"
    assert len({p["top_z_m"] for p in tagged}) > 5
    for _, mesh in building_meshes(liverpool_dir):
        assert open_edge_count(mesh.faces) == 0 and signed_volume(mesh) > 0
    provenance = info(liverpool_dir)["provenance"]
    assert provenance["building_provider"] == "Overture Maps Foundation"
    roads = json.loads((liverpool_dir / "terrain" / "scene_info.json").read_text())
    assert roads["surface_source"]["provider"] == "Overture Maps Foundation"
    assert roads["class_triangle_counts"]["pavement"] > 1000
    rng = np.random.default_rng(0)
    assert np.all(ground_hits(liverpool_dir, *rng.uniform(-249, 249, (2, 50_000)), under_buildings=True) == 1)


def overpass_oracle_footprints() -> dict[str, Polygon]:
    """Building polygons straight from the Overpass JSON (ways and simple multipolygons)."""
    payload = json.loads(gzip.open(data_file("sf/overpass_sf_parnassus_buildings.json.gz")).read())
    nodes = {e["id"]: (e["lon"], e["lat"]) for e in payload["elements"] if e["type"] == "node"}
    ways = {e["id"]: e for e in payload["elements"] if e["type"] == "way"}
    footprints = {}
    for way in ways.values():
        if "building" in way.get("tags", {}) and len(way["nodes"]) >= 4:
            footprints[f"w{way['id']}"] = Polygon([nodes[n] for n in way["nodes"]])
    for rel in (e for e in payload["elements"] if e["type"] == "relation"):
        if "building" in rel.get("tags", {}):
            rings = {m["role"]: Polygon([nodes[n] for n in ways[m["ref"]]["nodes"]]) for m in rel["members"]}
            footprints[f"r{rel['id']}"] = rings["outer"]
    return footprints


@pytest.fixture(scope="module")
def sf_dirs(scene_cache):
    common = {**SF, "terrain_source": data_file("sf/N37W123_sfbay_srtm1_crop.tif"), "terrain_resolution_m": 2.0}
    json_dir = compile_scene(
        make_spec(buildings=data_file("sf/overpass_sf_parnassus_buildings.json.gz"), **common), cache_dir=scene_cache
    ).path
    pbf_dir = compile_scene(
        make_spec(buildings=data_file("sf/sf_parnassus_buildings.osm.pbf"), **common), cache_dir=scene_cache
    ).path
    return json_dir, pbf_dir


def test_sf_counts_match_an_independent_reading(sf_dirs):
    json_dir, _ = sf_dirs
    frame = SceneFrame(SF["latitude"], SF["longitude"], 0.0, SF["radius_m"])
    region = shapely.box(-250, -250, 250, 250)
    inside = crossing = 0
    for footprint in overpass_oracle_footprints().values():
        local = shapely.transform(footprint, lambda xy: np.column_stack(frame.to_local(xy[:, 0], xy[:, 1])[:2]))
        inside += local.within(region)
        crossing += local.intersects(region) and not local.within(region)
    counts = info(json_dir)["provenance"]["counts"]
    assert counts["boundary_excluded_building_count"] == crossing > 0
    assert counts["input_building_count"] == inside + crossing
    assert counts["exported_building_count"] + counts.get("dropped_invalid_footprint_count", 0) == inside
    assert counts["height_from_height_count"] > 400  # the SF LiDAR import tags most buildings


def test_sf_overpass_json_and_pbf_give_the_same_buildings(sf_dirs):
    json_dir, pbf_dir = sf_dirs
    a, b = buildings(json_dir), buildings(pbf_dir)
    assert [f["properties"] for f in a] == [f["properties"] for f in b]
    assert (json_dir / "meshes" / "buildings-wall.ply").read_bytes() == (
        pbf_dir / "meshes" / "buildings-wall.ply"
    ).read_bytes()
    assert info(json_dir)["provenance"]["building_release"] == "2017-10-20T23:50:02Z"


@pytest.mark.parametrize("terrain_source", ["monaco/monaco_srtm3_crop.tif", "monaco/terrarium_z13_from_srtm3"])
def test_other_terrain_formats_compile(terrain_source, tmp_path):
    spec = make_spec(
        **MONACO, buildings="none", surfaces="none", terrain_source=data_file(terrain_source), terrain_resolution_m=5.0
    )
    path = compile_scene(spec, cache_dir=tmp_path).path
    terrain = json.loads((path / "terrain" / "scene_info.json").read_text())
    low, high = terrain["dem_height_range_m"]
    assert 0 <= low < 20 and 80 < high < 200  # Monaco: harbour to hillside
    assert info(path)["provenance"]["warnings"] == ["no buildings in the scene square"]


def test_corrupt_and_foreign_files_are_typed_errors(tmp_path):
    broken = tmp_path / "broken.osm.pbf"
    broken.write_bytes(b"\x00\x00\x00\x0dnot a pbf at all")
    with pytest.raises(SourceDataError, match="buildings"):
        compile_scene(
            make_spec(**LIVERPOOL, buildings=broken, surfaces="none", terrain="flat"), cache_dir=tmp_path / "c"
        )
    not_json = tmp_path / "answer.json"
    not_json.write_text("<html>rate limited</html>")
    with pytest.raises(SourceDataError, match="Overpass"):
        compile_scene(
            make_spec(**LIVERPOOL, buildings=not_json, surfaces="none", terrain="flat"), cache_dir=tmp_path / "c"
        )
    tile_dir = tmp_path / "tiles"
    tile_dir.mkdir()
    (tile_dir / "13_4264_2986.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    with pytest.raises(SourceDataError, match="terrain_source"):
        compile_scene(
            make_spec(**MONACO, buildings="none", surfaces="none", terrain_source=tile_dir), cache_dir=tmp_path / "c"
        )
    far_dem = data_file("sf/osmnx_elevation1.tif")
    with pytest.raises(SourceDataError, match="does not cover"):
        compile_scene(
            make_spec(**MONACO, buildings="none", surfaces="none", terrain_source=far_dem), cache_dir=tmp_path / "c"
        )
    assert not list((tmp_path / "c").glob("scene_*")) and not list((tmp_path / "c").glob(".tmp-*"))


@pytest.mark.parametrize(
    ("relative", "bounds"),
    [
        ("overture/overture_buildings_mayen_koblenz.parquet", (7.39, 50.34, 7.40, 50.35)),  # release 2024-07-22
        ("overture/overture_buildings_boston3.parquet", (-71.1, 42.3, -71.0, 42.4)),  # geoarrow.wkb extension type
    ],
)
def test_overture_releases_and_encodings_read_alike(relative, bounds):
    import pyarrow.parquet as pq

    from owrt.sources.overture import read_overture

    table = pq.read_table(data_file(relative), columns=["height", "class"])
    result = read_overture("buildings", str(data_file(relative)), bounds)
    assert len(result.buildings) == table.num_rows
    assert sum(b.height_m is not None for b in result.buildings) == table.num_rows - table.column("height").null_count
    assert (
        sum(b.building_class is not None for b in result.buildings) == table.num_rows - table.column("class").null_count
    )
    assert all(b.footprint.area > 0 for b in result.buildings)


def test_overture_bridges_and_tunnels_are_not_ground():
    import pyarrow.parquet as pq
    from shapely import wkb

    from owrt.sources.overture import read_overture

    path = data_file("liverpool/overture_segments_liverpool.parquet")
    table = pq.read_table(path)
    rows = table.to_pylist()
    flagged = next(r for r in rows if r["road_flags"] and len(r["road_flags"]) >= 3)
    result = read_overture("surfaces", str(path), (-3.0, 53.40, -2.98, 53.41))
    pieces = [s for s in result.surfaces if s.id.startswith(flagged["id"] + ":")]
    excluded = sum(b - a for a, b in (rule["between"] for rule in flagged["road_flags"]))
    line = wkb.loads(flagged["geometry"])
    assert sum(p.geometry.length for p in pieces) == pytest.approx(line.length * (1 - excluded), rel=1e-6)


def test_dem_voids_are_filled_and_counted(tmp_path):
    # monaco_srtm3_crop.tif keeps SRTM voids on the cliffs, e.g. at 43.7592 N 7.4292 E
    spec = make_spec(
        43.7592,
        7.4292,
        150.0,
        buildings="none",
        surfaces="none",
        terrain_source=data_file("monaco/monaco_srtm3_crop.tif"),
        terrain_resolution_m=5.0,
    )
    path = compile_scene(spec, cache_dir=tmp_path).path
    terrain = json.loads((path / "terrain" / "scene_info.json").read_text())
    voids = terrain["terrain_source"]["void_filled_count"]
    assert voids >= 4
    assert f"{voids} elevation voids filled from their neighbours" in info(path)["provenance"]["warnings"]
    low, high = terrain["dem_height_range_m"]
    assert 200 < low < high < 800  # filled from neighbours, nowhere near -32768


def test_a_buildings_file_off_the_square_is_a_warning_naming_it_and_its_extent(tmp_path, caplog):
    """Bayreuth's extract (nodes 11.399..11.675 E, 49.883..50.096 N) and a square about 4 km south of it."""
    import osmium

    path = data_file("bayreuth/north-bayreuth.osm.gz")
    centre = (49.85, 11.58)
    spec = make_spec(
        *centre, 250.0, buildings=path, surfaces="none", terrain_source=data_file("bayreuth/N49E011.hgt.zip")
    )
    with caplog.at_level(logging.WARNING, logger="owrt"):
        provenance = info(compile_scene(spec, cache_dir=tmp_path).path)["provenance"]
    assert provenance["exported_building_count"] == 0 and "no buildings in the scene square" in provenance["warnings"]
    [note] = [w for w in provenance["warnings"] if "north-bayreuth.osm.gz" in w]
    assert note in caplog.messages
    number = r"(-?\d+\.\d+)"
    west, east, south, north = map(
        float, re.search(f"data lies in lon {number}..{number}, lat {number}..{number}$", note).groups()
    )
    lons, lats = zip(*((n.lon, n.lat) for n in osmium.FileProcessor(str(path), osmium.osm.NODE) if n.location.valid()))
    assert min(lons) - 1e-4 <= west < east <= max(lons) + 1e-4 and min(lats) - 1e-4 <= south < north <= max(lats) + 1e-4
    assert south > SceneFrame(*centre, 0.0, 250.0).lonlat_bounds()[3]  # all of it north of the square


def test_an_overture_file_off_the_square_is_a_warning_naming_it_and_its_extent(caplog):
    path = data_file("liverpool/overture_buildings_liverpool.parquet")
    bounds = SceneFrame(53.38, -2.99, 0.0, 250.0).lonlat_bounds(margin_m=50.0)  # about 2 km south of the sample
    with caplog.at_level(logging.WARNING, logger="owrt"):
        result = read_layer("buildings", (str(path),), bounds)
    [note] = result.provenance["warnings"]
    assert not result.buildings and note in caplog.messages and "overture_buildings_liverpool.parquet" in note
    assert note.endswith("its data lies in lon -3.0006..-2.9737, lat 53.3968..53.4150")  # the sample's extent (README)
    inside = read_layer(
        "buildings", (str(path),), SceneFrame(LIVERPOOL["latitude"], LIVERPOOL["longitude"], 0.0, 100.0).lonlat_bounds()
    )
    assert inside.buildings and "warnings" not in inside.provenance
