"""A cell site: Monaco compiled at 2000 m, checked against the SRTM and the coastline it came from."""

from __future__ import annotations

import json

import numpy as np
import pytest

from owrt import rt
from owrt.compile import compile_scene
from owrt.spec import make_spec
from tests.conftest import data_file
from tests.integration.helpers import assert_one_conforming_ground, ground_hits, info
from tests.integration.test_error_bounded import srtm
from tests.integration.test_monaco import ground_hits_in

RADIUS_M = 2000.0
PLACES = {  # (latitude, longitude, what the ground there must be)
    "casino": (43.7394, 7.4276, "land"),  # Monte-Carlo casino, about 50 m up
    "jardin_exotique": (43.7312, 7.4140, "land"),  # about 100 m up
    "port_hercule": (43.7350, 7.4240, "water"),
    "open_sea": (43.7330, 7.4350, "water"),
}


@pytest.fixture(scope="module")
def monaco_2km(scene_cache):
    spec = make_spec(
        43.7360,
        7.4190,
        RADIUS_M,
        buildings=data_file("monaco/monaco-latest.osm.pbf"),
        terrain_source=data_file("monaco/N43E007.hgt.zip"),
    )
    return compile_scene(spec, cache_dir=scene_cache).path


def test_water_only_where_the_data_says_sea(monaco_2km):
    scene = rt.load_scene(monaco_2km)
    frame = rt.scene_frame(scene)
    for name, (latitude, longitude, kind) in PLACES.items():
        east, north, _ = frame.to_local(longitude, latitude)
        assert ground_hits_in(monaco_2km, "terrain-water", np.array([east]), np.array([north]))[0] == (
            kind == "water"
        ), name
    # on a 25 m lattice: no water where the SRTM is above 10 m, but for the shore's blur the provenance states
    axis = np.arange(-RADIUS_M + 12.5, RADIUS_M, 25.0)
    east, north = (a.ravel() for a in np.meshgrid(axis, axis))
    water = ground_hits_in(monaco_2km, "terrain-water", east, north)
    lon, lat, _ = frame.to_geographic(east, north)
    high = water & (srtm(lon, lat) > 10.0)
    terrain = json.loads((monaco_2km / "terrain" / "scene_info.json").read_text())
    counts = terrain["surface_counts"]
    assert high.sum() * 25.0**2 <= 1.5 * counts["sea_area_above_high_m2"] + 25.0**2
    assert 0.25 < water.mean() < 0.45  # 16 km2: the Mediterranean south-east of the coast, not the whole square
    assert counts["coastline_dangling_count"] == 1
    warnings = info(monaco_2km)["provenance"]["warnings"]
    assert any("coastline pieces end inside the square" in w for w in warnings)
    # the land keeps its classes: streets are pavement, and the ground follows the DEM
    assert info(monaco_2km)["objects"]["terrain-pavement"]["triangles"] > 10_000
    assert (ground_hits(monaco_2km, east, north, under_buildings=True) == 1).mean() > 0.999  # one surface, no gaps


def test_one_conforming_ground_in_float32(monaco_2km):
    """Here a park and a road border meet at a hair's angle: the slivers between their crossings of a
    TIN edge, micrometres apart, turned over in float32 until they were collapsed."""
    assert_one_conforming_ground(monaco_2km, RADIUS_M)
