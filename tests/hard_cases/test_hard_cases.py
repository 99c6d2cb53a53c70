"""Hard cases: each ends in a valid scene or a typed error, never a crash, a NaN or a silent wrong answer.

Pathological footprints are small OSM XML files written here (a unit fixture per case); terrain
cases use the real DEMs and tiles in ../shared/data.
"""

import json

import numpy as np
import pytest

from owrt import rt
from owrt.compile import compile_scene
from owrt.errors import InvalidSpecError, OwrtError
from owrt.frame import SceneFrame
from owrt.geometry.mesh import open_edge_count, signed_volume
from owrt.spec import make_spec
from tests.conftest import MONACO, data_file
from tests.integration.helpers import building_meshes, buildings, ground_hits, info

CENTRE = (43.7360, 7.4190)


def osm_file(tmp_path, ways: dict[str, list[tuple[float, float]]], tags: dict[str, dict], relations=()) -> str:
    """An OSM XML file with one closed way per footprint, given in metres east/north of CENTRE."""
    frame = SceneFrame(*CENTRE, 0.0, 1000.0)
    nodes, parts, next_id = [], [], 1
    for way_id, ring in ways.items():
        refs = []
        for east, north in ring:
            lon, lat, _ = frame.to_geographic(east, north)
            nodes.append(f'<node id="{next_id}" version="1" lat="{lat:.9f}" lon="{lon:.9f}"/>')
            refs.append(next_id)
            next_id += 1
        refs.append(refs[0])
        tag_xml = "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.get(way_id, {}).items())
        parts.append(
            f'<way id="{way_id}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs) + tag_xml + "</way>"
        )
    for rel_id, members, rel_tags in relations:
        member_xml = "".join(f'<member type="way" ref="{ref}" role="{role}"/>' for ref, role in members)
        parts.append(
            f'<relation id="{rel_id}" version="1">{member_xml}'
            + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in rel_tags.items())
            + "</relation>"
        )
    path = tmp_path / "case.osm"
    path.write_text('<?xml version="1.0"?><osm version="0.6">' + "".join(nodes + parts) + "</osm>")
    return str(path)


def square_ring(x, y, side):
    return [(x, y), (x + side, y), (x + side, y + side), (x, y + side)]


def compile_flat(tmp_path, path, radius_m=100.0, **changes):
    spec = make_spec(
        *CENTRE, radius_m, buildings=path, surfaces="none", terrain="flat", terrain_resolution_m=2.0, **changes
    )
    return compile_scene(spec, cache_dir=tmp_path / "scenes").path


def assert_valid(directory):
    for feature, mesh in building_meshes(directory):
        assert open_edge_count(mesh.faces) == 0 and signed_volume(mesh) > 0, feature["properties"]["id"]
        assert np.isfinite(mesh.vertices).all()
    rng = np.random.default_rng(0)
    radius = info(directory)["radius_m"]
    if (directory / "meshes" / "terrain-ground.ply").exists():
        points = rng.uniform(-radius * 0.999, radius * 0.999, (2, 20_000))
        assert np.all(ground_hits(directory, *points, under_buildings=True) == 1)


def test_broken_footprints_are_repaired_or_dropped_and_counted(tmp_path):
    ways = {
        "1": [(0, 0), (20, 20), (20, 0), (0, 20)],  # bow tie: self-intersecting
        "2": [(30, 0), (40, 0), (40, 0), (40, 10), (30, 10), (30, 10)],  # duplicate points
        "3": [(50, 0), (60, 0), (70, 0)],  # zero area
        "4": [(-60, 0), (-20, 0), (-20, 0.2), (-60, 0.2)],  # a 0.2 m sliver
        "5": [(-60, 10), (-20, 10), (-20, 10.8), (-60, 10.8)],  # 0.8 m: thinner than the terrain, kept
    }
    path = osm_file(tmp_path, ways, {k: {"building": "yes"} for k in ways})
    directory = compile_flat(tmp_path, path)
    counts = info(directory)["provenance"]["counts"]
    exported = {f["properties"]["id"] for f in buildings(directory)}
    assert exported == {"w1", "w2", "w5"}
    assert counts["dropped_invalid_footprint_count"] == 2 and counts["repaired_footprint_count"] >= 2
    assert_valid(directory)


def test_courtyards_multipolygons_and_overlaps(tmp_path):
    ways = {
        "10": square_ring(-40, -40, 30),
        "11": square_ring(-30, -30, 10),  # outer and courtyard of a relation
        "20": square_ring(10, 10, 20),
        "21": square_ring(20, 20, 20),  # two overlapping buildings
        "30": square_ring(-40, 20, 20),
        "31": square_ring(-35, 25, 10),  # a building and a taller part on it
    }
    tags = {
        "20": {"building": "yes"},
        "21": {"building": "yes", "height": "30"},
        "30": {"building": "yes", "height": "10"},
        "31": {"building:part": "yes", "height": "40", "min_height": "10"},
    }
    relations = [
        ("100", [("10", "outer"), ("11", "inner")], {"type": "multipolygon", "building": "yes", "height": "12"})
    ]
    directory = compile_flat(tmp_path, osm_file(tmp_path, ways, tags, relations))
    features = {f["properties"]["id"]: f for f in buildings(directory)}
    assert len(features["r100"]["geometry"]["coordinates"][0]) == 2  # exterior ring and the courtyard
    assert {"w20", "w21", "w31"} <= set(features) and "w30" not in features  # the outline gave way to its part
    assert features["w31"]["properties"]["base_z_m"] == pytest.approx(10.0)
    assert_valid(directory)


def test_extreme_heights_and_the_square_boundary(tmp_path):
    ways = {
        "1": square_ring(0, 0, 10),
        "2": square_ring(20, 0, 10),
        "3": square_ring(90, 0, 10),
        "4": square_ring(95, 20, 10),
    }
    tags = {
        "1": {"building": "yes", "height": "0"},
        "2": {"building": "yes", "height": "500"},
        "3": {"building": "yes"},
        "4": {"building": "yes"},
    }
    directory = compile_flat(tmp_path, osm_file(tmp_path, ways, tags), radius_m=100.0)
    features = {f["properties"]["id"]: f["properties"] for f in buildings(directory)}
    assert features["w1"]["height_source"] == "class_default"  # a 0 m height is no height
    assert features["w2"]["top_z_m"] == pytest.approx(500.0)
    assert "w3" in features  # its east wall lies exactly on the boundary: inside
    assert "w4" not in features and info(directory)["provenance"]["boundary_excluded_building_count"] == 1
    assert_valid(directory)


@pytest.mark.parametrize(
    ("place", "source", "resolution_m"),
    [
        ({"latitude": 36.10, "longitude": -112.24, "radius_m": 1000.0}, "grandcanyon", 10.0),
        ({**MONACO, "latitude": 43.7405, "longitude": 7.4300}, "monaco/N43E007.hgt.zip", 1.0),  # cliffs above Monaco
    ],
)
def test_cliffs_give_one_watertight_ground(place, source, resolution_m, tmp_path):
    spec = make_spec(
        **place, buildings="none", surfaces="none", terrain_source=data_file(source), terrain_resolution_m=resolution_m
    )
    directory = compile_scene(spec, cache_dir=tmp_path).path
    assert_valid(directory)
    scene = rt.load_scene(directory)
    east, north = np.meshgrid(np.linspace(-place["radius_m"] + 1, place["radius_m"] - 1, 200), [0.0])
    z = rt.terrain_elevation(scene, east.ravel(), north.ravel())
    assert np.isfinite(z).all() and np.ptp(z) > 30


@pytest.mark.parametrize(
    ("latitude", "longitude"), [(84.0, 10.0), (-84.0, -60.0), (0.0, 0.0), (0.0, 180.0), (10.0, -179.9995)]
)
def test_extreme_places_compile_flat(latitude, longitude, tmp_path):
    spec = make_spec(
        latitude, longitude, 200.0, buildings="none", surfaces="none", terrain="flat", terrain_resolution_m=5.0
    )
    directory = compile_scene(spec, cache_dir=tmp_path).path
    assert_valid(directory)
    frame = rt.scene_frame(rt.load_scene(directory))
    lon, lat, _ = frame.to_geographic(150.0, -150.0)
    assert np.allclose(frame.to_local(lon, lat)[:2], (150.0, -150.0), atol=1e-3)


def test_flat_coast_keeps_the_sea_on_the_plane(tmp_path):
    """Flat terrain is the plane z = 0, the sea included (not 0 m above sea level, which curves away)."""
    from owrt.writer import read_ply

    spec = make_spec(*CENTRE, 250.0, buildings=data_file("monaco/monaco-latest.osm.pbf"), terrain="flat")
    directory = compile_scene(spec, cache_dir=tmp_path).path
    assert (directory / "meshes" / "terrain-water.ply").exists()
    for name in ("ground", "vegetation", "pavement", "water"):
        assert np.all(read_ply(directory / "meshes" / f"terrain-{name}.ply").vertices[:, 2] == 0.0), name
    assert_valid(directory)


def test_antimeridian_with_source_data_is_a_typed_error(tmp_path):
    spec = make_spec(10.0, 179.9995, 200.0, buildings=data_file("monaco/monaco-latest.osm.pbf"), terrain="flat")
    with pytest.raises(InvalidSpecError) as caught:
        compile_scene(spec, cache_dir=tmp_path)
    assert caught.value.field == "longitude" and "antimeridian" in str(caught.value)


def test_tiny_and_largest_radius(tmp_path):
    tiny = make_spec(
        *CENTRE,
        10.0,
        buildings=data_file("monaco/monaco-latest.osm.pbf"),
        terrain_source=data_file("monaco/N43E007.hgt.zip"),
    )
    assert_valid(compile_scene(tiny, cache_dir=tmp_path).path)
    largest = make_spec(
        *CENTRE,
        2000.0,
        max_radius_m=2000.0,
        max_terrain_cells=250_000,
        buildings="none",
        surfaces="none",
        terrain_source=data_file("monaco/N43E007.hgt.zip"),
    )
    assert largest.terrain_resolution_m == pytest.approx(8.0)
    directory = compile_scene(largest, cache_dir=tmp_path).path
    assert_valid(directory)
    assert json.loads((directory / "terrain" / "scene_info.json").read_text())["grid"]["cells"] == 500
    with pytest.raises(InvalidSpecError, match="radius_m"):
        make_spec(*CENTRE, 2000.5, max_radius_m=2000.0, buildings="none", terrain="flat")


def test_transmitters_below_ground_or_inside_buildings_are_refused(tmp_path):
    path = osm_file(tmp_path, {"1": square_ring(-10, -10, 20)}, {"1": {"building": "yes", "height": "15"}})
    scene = rt.load_scene(compile_flat(tmp_path, path))
    with pytest.raises(InvalidSpecError) as caught:
        rt.add_transmitter(scene, "low", latitude=CENTRE[0], longitude=CENTRE[1] + 0.001, height_agl=-1.0)
    assert caught.value.field == "height_agl"
    with pytest.raises(InvalidSpecError) as caught:
        rt.add_transmitter(scene, "inside", latitude=CENTRE[0], longitude=CENTRE[1], height_agl=10.0)
    assert caught.value.field == "height_agl" and "inside building w1" in str(caught.value)
    on_roof = rt.add_transmitter(scene, "roof", latitude=CENTRE[0], longitude=CENTRE[1], height_agl=16.0)
    assert float(np.asarray(on_roof.position.z)[0]) == pytest.approx(16.0, abs=1e-3)


def test_no_buildings_anywhere_is_a_warning_not_an_error(tmp_path):
    far_away = make_spec(0.0, 0.0, 100.0, buildings=data_file("monaco/monaco-latest.osm.pbf"), terrain="flat")
    directory = compile_scene(far_away, cache_dir=tmp_path).path
    assert "no buildings in the scene square" in info(directory)["provenance"]["warnings"]
    assert not (directory / "meshes" / "buildings-wall.ply").exists()
    assert_valid(directory)


def test_every_failure_is_an_owrt_error(tmp_path):
    empty = tmp_path / "empty.osm.pbf"
    empty.write_bytes(b"")
    with pytest.raises(OwrtError):
        compile_scene(make_spec(*CENTRE, 100.0, buildings=empty, terrain="flat"), cache_dir=tmp_path / "s")
