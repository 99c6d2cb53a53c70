"""The error-bounded terrain (terrain_tolerance_m) on Monaco: one conforming surface within the tolerance."""

import numpy as np
import pytest
import shapely

from owrt import rt
from owrt.compile import compile_scene
from owrt.spec import make_spec
from tests.conftest import monaco_options
from tests.integration.helpers import buildings, ground_hits, info
from tests.integration.test_monaco import dem_oracle, ground_hits_in

TOLERANCE_M = 0.25


@pytest.fixture(scope="module")
def simplified(scene_cache):
    return compile_scene(make_spec(**monaco_options(), terrain_tolerance_m=TOLERANCE_M), cache_dir=scene_cache).path


def test_fewer_triangles_one_surface(simplified, monaco_dir):
    ground = lambda d: sum(v["triangles"] for k, v in info(d)["objects"].items() if k.startswith("terrain-"))
    assert ground(simplified) * 3 < ground(monaco_dir)
    rng = np.random.default_rng(11)
    assert np.all(ground_hits(simplified, *rng.uniform(-249.9, 249.9, (2, 200_000))) == 1)
    assert info(simplified)["spec"]["terrain_tolerance_m"] == TOLERANCE_M


def test_heights_within_the_tolerance_of_the_dem(simplified):
    scene = rt.load_scene(simplified)
    frame = rt.scene_frame(scene)
    rng = np.random.default_rng(5)
    east, north = rng.uniform(-240, 240, (2, 5000))
    lon, lat, h = frame.to_geographic(east, north, rt.terrain_elevation(scene, east, north))
    coast = np.zeros(len(east), dtype=bool)
    for de, dn in ((1.5, 1.5), (1.5, -1.5), (-1.5, 1.5), (-1.5, -1.5)):
        coast |= ground_hits_in(simplified, "terrain-water", east + de, north + dn)
    error = np.abs(h - dem_oracle(lon, lat))[~coast]
    # within the tolerance of the ~1 m grid, which itself follows the DEM within 0.1 m (test_monaco)
    assert error.max() < TOLERANCE_M + 0.1, error.max()
    assert np.percentile(error, 50) < TOLERANCE_M


def test_building_bases_stay_below_the_simplified_ground(simplified):
    scene = rt.load_scene(simplified)
    frame = rt.scene_frame(scene)
    for feature in buildings(simplified):
        props = feature["properties"]
        if props["min_height_m"] > 0:
            continue
        lon, lat = shapely.get_coordinates(shapely.segmentize(shapely.geometry.shape(feature["geometry"]).boundary, 2e-6)).T
        east, north, _ = frame.to_local(lon, lat)
        assert props["base_z_m"] < rt.terrain_elevation(scene, np.clip(east, -250, 250), np.clip(north, -250, 250)).min()
