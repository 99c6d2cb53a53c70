"""Buildings on real data: roofs stand above the uphill ground, and materials from the data become objects."""

import collections
import json
import xml.etree.ElementTree as ET

import numpy as np
import pyarrow.parquet as pq
import pytest
import shapely

from owrt import rt
from owrt.compile import compile_scene
from owrt.geometry.buildings import ROOF_MIN_EXPOSED_M
from owrt.geometry.footprints import square, to_local
from owrt.materials import DATA_MATERIALS
from owrt.spec import make_spec
from tests.conftest import data_file, liverpool_options
from tests.integration.helpers import buildings, info

ANDORRA = {"latitude": 42.5340, "longitude": 1.5800, "radius_m": 500.0}  # Encamp: 81 buildings on the valley side
LIVERPOOL_WIDE = {"latitude": 53.4055, "longitude": -2.9900, "radius_m": 700.0}  # nearly all the facade materials


@pytest.fixture(scope="module")
def andorra_dir(scene_cache):
    spec = make_spec(
        **ANDORRA,
        buildings=data_file("andorra/andorra.osm.pbf"),
        terrain_source=data_file("andorra/N42E001.hgt.zip"),
        terrain_resolution_m=2.0,
    )
    return compile_scene(spec, cache_dir=scene_cache).path


def liverpool_dir(scene_cache, profile: str):
    spec = make_spec(**{**liverpool_options(), **LIVERPOOL_WIDE}, material_profile=profile)
    return compile_scene(spec, cache_dir=scene_cache).path


def outline_ground(directory, scene, step_m=None):
    """(properties, terrain z along the outline) per building; ``step_m`` None samples as placement does."""
    frame = rt.scene_frame(scene)
    radius = info(directory)["radius_m"]
    step_m = step_m or json.loads((directory / "terrain" / "scene_info.json").read_text())["grid"]["spacing_m"] / 2
    for feature in buildings(directory):
        outline = to_local(shapely.geometry.shape(feature["geometry"]), frame)
        east, north = shapely.get_coordinates(shapely.segmentize(outline.boundary, step_m)).T
        yield (
            feature["properties"],
            rt.terrain_elevation(scene, np.clip(east, -radius, radius), np.clip(north, -radius, radius)),
        )


@pytest.fixture(params=["monaco", "andorra"])
def sloped(request):
    """(scene directory, terrain mesh to grid tolerance, fewest flat roofs buried)."""
    if request.param == "monaco":
        return request.getfixturevalue("monaco_dir"), 0.01, 30  # the full grid; 34 today
    return request.getfixturevalue("andorra_dir"), 0.06, 1  # error-bounded ground, 0.05 m


def test_no_roof_lies_below_its_uphill_ground(sloped):
    directory, tolerance_m, _ = sloped
    scene = rt.load_scene(directory)
    checked = 0
    for props, ground in outline_ground(directory, scene, step_m=0.1):
        exposed_m = props["top_z_m"] - ground.max()
        assert exposed_m > min(props["height_m"], ROOF_MIN_EXPOSED_M) - tolerance_m, props["id"]
        checked += 1
    assert checked > 80


def test_raised_roofs_match_an_independent_count(sloped):
    directory, tolerance_m, flat_roofs_buried = sloped
    scene = rt.load_scene(directory)
    raised, clearly, unclear, buried = set(), set(), set(), 0
    for props, ground in outline_ground(directory, scene):
        relief_m = ground.max() - ground.min()
        expected_m = max(0.0, relief_m - max(props["height_m"] - ROOF_MIN_EXPOSED_M, 0.0))  # raise the rule needs
        assert props["roof_raise_m"] == pytest.approx(expected_m, abs=tolerance_m), props["id"]
        assert props["top_z_m"] == pytest.approx(
            props["ground_z_m"] + props["height_m"] + props["roof_raise_m"], abs=1e-3
        )
        raised.update([props["id"]] if props["roof_raise_m"] > 0 else [])
        (unclear if abs(expected_m) < tolerance_m else clearly if expected_m > 0 else set()).add(props["id"])
        buried += relief_m > props["height_m"] + tolerance_m  # the flat roof would have been under the uphill ground
    assert clearly <= raised <= clearly | unclear
    assert info(directory)["provenance"]["counts"]["roof_raised_above_uphill_ground_count"] == len(raised)
    assert buried >= flat_roofs_buried  # flat roofs (lowest ground + height) the uphill ground would bury


def test_liverpool_facade_and_roof_materials_become_objects(scene_cache):
    directory = liverpool_dir(scene_cache, "itu")
    table = pq.read_table(
        data_file("liverpool/overture_buildings_liverpool.parquet"),
        columns=["id", "facade_material", "roof_material", "geometry"],
    ).to_pylist()
    scene = rt.load_scene(directory)
    frame = rt.scene_frame(scene)
    region = square(LIVERPOOL_WIDE["radius_m"])
    inside = {row["id"]: row for row in table if to_local(shapely.from_wkb(row["geometry"]), frame).within(region)}
    features = {f["properties"]["id"]: f["properties"] for f in buildings(directory)}
    assert set(features) <= set(inside)
    counts = info(directory)["provenance"]["counts"]
    objects = info(directory)["objects"]
    xml = ET.parse(directory / "scene.xml").getroot()
    shapes = {shape.get("id"): shape.find("ref").get("id") for shape in xml.iter("shape")}
    itu_types = {bsdf.get("id"): bsdf.find("string[@name='type']").get("value") for bsdf in xml.iter("bsdf")}
    for surface, column, default in (
        ("wall", "facade_material", "itu_concrete"),
        ("roof", "roof_material", "itu_metal"),
    ):
        named = collections.Counter(
            DATA_MATERIALS[row[column]].removeprefix("itu_")
            for row in inside.values()
            if row[column] and row["id"] in features
        )
        assert {k: v for k, v in counts.items() if k.startswith(f"{surface}_material_")} == {
            f"{surface}_material_{t}_count": n for t, n in named.items()
        }
        faces = collections.Counter()
        for oid, props in features.items():
            value = inside[oid][column]
            material = DATA_MATERIALS[value] if value else default
            name = (
                f"buildings-{surface}"
                if material == default
                else f"buildings-{surface}-{material.removeprefix('itu_')}"
            )
            assert (props[f"{surface}_material"], props[f"{surface}_object"]) == (material, name), oid
            start, end = props[f"{surface}_faces"]
            assert start == faces[name]
            faces[name] = end
        for name, triangles in faces.items():
            material = objects[name]["material"]
            assert shapes[f"mesh-{name}"] == material and itu_types[material] == material.removeprefix("itu_")
            assert objects[name]["triangles"] == triangles
    assert sum(v for k, v in counts.items() if k.startswith("wall_material_")) == 37  # 41 in the file, 37 in the square
    assert objects["buildings-wall-glass"]["material"] == "itu_glass"
    assert objects["buildings-wall-brick"]["material"] == "itu_brick"
    assert objects["buildings-wall-marble"]["material"] == "itu_marble"  # Overture "stone"
    assert objects["buildings-roof-marble"]["material"] == "itu_marble"  # "slate"
    assert "buildings-wall-concrete" not in objects  # the wall default keeps its object
    assert {"itu_brick", "itu_glass", "itu_marble"} <= {o.radio_material.name for o in scene.objects.values()}


def test_uniform_profile_ignores_the_data_materials_but_counts_them(scene_cache):
    directory = liverpool_dir(scene_cache, "uniform")
    objects = info(directory)["objects"]
    assert sorted(name for name in objects if name.startswith("buildings")) == ["buildings-roof", "buildings-wall"]
    assert {objects[name]["material"] for name in objects} == {"itu_concrete"}
    assert info(directory)["provenance"]["counts"]["wall_material_glass_count"] == 9
    assert {f["properties"]["wall_material"] for f in buildings(directory)} == {"itu_concrete"}


def test_data_materials_are_sionna_itu_materials():
    from sionna.rt.radio_materials.itu import ITU_MATERIALS_PROPERTIES

    assert {m.removeprefix("itu_") for m in DATA_MATERIALS.values()} <= set(ITU_MATERIALS_PROPERTIES)
