"""SceneSpec: typed errors that name the field, and a cache key that changes with geometry only."""

import math
import re
import shutil
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from owrt.errors import InvalidSpecError
from owrt.spec import make_spec
from tests.conftest import MONACO, data_file


def monaco(**changes):
    options = {
        **MONACO,
        "buildings": data_file("monaco/monaco-latest.osm.pbf"),
        "terrain_source": data_file("monaco/monaco_srtm3_crop.tif"),
    }
    options.update(changes)
    return make_spec(**options)


@pytest.mark.parametrize(
    ("changes", "field", "wording"),
    [
        ({"latitude": 90.5}, "latitude", "[-90, 90]"),
        ({"latitude": -91}, "latitude", "[-90, 90]"),
        ({"latitude": math.nan}, "latitude", "[-90, 90]"),
        ({"latitude": "north"}, "latitude", "number"),
        ({"longitude": 180.01}, "longitude", "[-180, 180]"),
        ({"longitude": math.inf}, "longitude", "[-180, 180]"),
        ({"radius_m": 0}, "radius_m", "[10, 5000]"),
        ({"radius_m": 5e-324}, "radius_m", "[10, 5000]"),
        ({"radius_m": -5}, "radius_m", "[10, 5000]"),
        ({"radius_m": 5000.5}, "radius_m", "[10, 5000]"),
        ({"radius_m": 600, "max_radius_m": 500}, "radius_m", "[10, 500]"),
        ({"terrain": "hilly"}, "terrain", "'elevation', 'flat', 'none'"),
        ({"material_profile": "glass"}, "material_profile", "'itu', 'uniform'"),
        ({"terrain_resolution_m": 0}, "terrain_resolution_m", "[0.1, 100]"),
        ({"terrain_resolution_m": 0.2}, "terrain_resolution_m", "at least"),
        ({"storey_height_m": 0.5}, "storey_height_m", "[1, 10]"),
        ({"buildings": "/no/such/file.osm.pbf"}, "buildings", "no such file"),
        ({"terrain_source": "/no/such/N43E007.hgt"}, "terrain_source", "no such file"),
        ({"buildings": 5}, "buildings", "got int"),  # was a TypeError
        ({"surfaces": [b"x.pbf"]}, "surfaces", "a list of paths"),
    ],
)
def test_bad_input_is_a_typed_error_naming_the_field(changes, field, wording):
    with pytest.raises(InvalidSpecError) as caught:
        monaco(**changes)
    assert caught.value.field == field
    assert isinstance(caught.value, ValueError)
    assert str(caught.value).startswith(f"{field}: ")
    assert wording in str(caught.value)


def test_directory_name_follows_the_contract():
    name = monaco().directory_name
    assert re.fullmatch(r"scene_p43\.73600_p7\.41900_[0-9a-f]{20}", name)
    south_west = monaco(latitude=-33.5, longitude=-70.25).directory_name
    assert south_west.startswith("scene_m33.50000_m70.25000_")


def test_key_is_stable_across_processes():
    script = (
        "from owrt.spec import make_spec;"
        f"print(make_spec({MONACO['latitude']}, {MONACO['longitude']}, {MONACO['radius_m']},"
        f" buildings={str(data_file('monaco/monaco-latest.osm.pbf'))!r},"
        f" terrain_source={str(data_file('monaco/monaco_srtm3_crop.tif'))!r}).key)"
    )
    other = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    assert other.stdout.strip() == monaco().key == monaco().key


@pytest.mark.parametrize(
    "changes",
    [
        {"latitude": 43.7361},
        {"longitude": 7.4191},
        {"radius_m": 251.0},
        {"terrain": "flat"},
        {"terrain_resolution_m": 2.0},
        {"material_profile": "uniform"},
        {"storey_height_m": 3.5},
        {"buildings": "none"},
        {"surfaces": "none"},
        {"terrain_source": data_file("monaco/N43E007.hgt.zip")},
    ],
)
def test_key_changes_with_each_geometry_argument(changes):
    assert monaco(**changes).key != monaco().key


def test_key_ignores_paths_and_irrelevant_options(tmp_path):
    base = monaco()
    copy = tmp_path / "elsewhere.osm.pbf"
    shutil.copy(data_file("monaco/monaco-latest.osm.pbf"), copy)
    assert monaco(buildings=copy).key == base.key  # same bytes at another path
    assert monaco(max_radius_m=1000).key == base.key  # a limit, not geometry
    flat = monaco(terrain="flat")
    assert monaco(terrain="flat", terrain_source=data_file("monaco/N43E007.hgt.zip")).key == flat.key
    bare = monaco(terrain="none")
    assert monaco(terrain="none", surfaces="none").key == bare.key


@given(
    st.floats(-90, 90, allow_nan=False),
    st.floats(-180, 180, allow_nan=False),
)
def test_directory_name_encodes_the_centre(latitude, longitude):
    spec = make_spec(latitude, longitude, 100.0, buildings="none", terrain="flat", surfaces="none")
    match = re.fullmatch(r"scene_([pm])(\d+\.\d{5})_([pm])(\d+\.\d{5})_[0-9a-f]{20}", spec.directory_name)
    assert match
    lat = float(match.group(2)) * (1 if match.group(1) == "p" else -1)
    lon = float(match.group(4)) * (1 if match.group(3) == "p" else -1)
    assert abs(lat - latitude) <= 5e-6 and abs(lon - longitude) <= 5e-6


def test_an_unknown_surface_is_a_typed_error():
    from owrt.materials import material_for

    with pytest.raises(InvalidSpecError) as caught:  # was a KeyError
        material_for("itu", "glass")
    assert caught.value.field == "surface" and "'wall'" in str(caught.value)
