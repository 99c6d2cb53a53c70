"""The CLI's messages and exit codes on bad input; nothing is left behind."""

import subprocess
import sys

import pytest

from tests.conftest import data_file

BASE = ["--lat", "43.736", "--lon", "7.419", "--radius", "250"]


def owrt(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "owrt.cli", "scene", "compile", *args], capture_output=True, text=True)


@pytest.mark.parametrize(
    ("args", "field"),
    [
        (["--lat", "91", "--lon", "7.419", "--radius", "250"], "latitude"),
        (["--lat", "nan", "--lon", "7.419", "--radius", "250"], "latitude"),
        (["--lat", "43.7", "--lon", "-181", "--radius", "250"], "longitude"),
        (["--lat", "43.7", "--lon", "7.4", "--radius", "0"], "radius_m"),
        (["--lat", "43.7", "--lon", "7.4", "--radius", "9000"], "radius_m"),
        ([*BASE, "--terrain", "hilly"], "terrain"),
        ([*BASE, "--material-profile", "gold"], "material_profile"),
        ([*BASE, "--buildings", "/missing.osm.pbf"], "buildings"),
    ],
)
def test_bad_input_exits_2_naming_the_field(args, field, tmp_path):
    done = owrt(*args, "--output", str(tmp_path))
    assert done.returncode == 2
    assert f"invalid input: {field}:" in done.stderr
    assert list(tmp_path.iterdir()) == []


def test_unreadable_source_exits_3(tmp_path):
    broken = tmp_path / "broken.osm"
    broken.write_text("<osm><node id='1' lat='x'")
    done = owrt(*BASE, "--buildings", str(broken), "--terrain", "flat", "--output", str(tmp_path / "out"))
    assert done.returncode == 3 and "source problem: buildings:" in done.stderr
    assert not list((tmp_path / "out").glob("scene_*"))


def test_offline_without_a_cache_names_what_is_missing(tmp_path):
    done = owrt(
        *BASE,
        "--terrain-source",
        str(data_file("monaco/N43E007.hgt.zip")),
        "--offline",
        "--overture-stac-url",
        "http://127.0.0.1:9/catalog.json",
        "--output",
        str(tmp_path),
    )
    assert done.returncode == 3
    assert "overture_release: offline, and not in the cache: GET http://127.0.0.1:9/catalog.json" in done.stderr
    assert not list(tmp_path.glob("scene_*"))


def test_liverpool_compiles_from_the_cli_and_loads_in_plain_sionna(tmp_path):
    import sionna.rt

    done = owrt(
        "--lat",
        "53.40625",
        "--lon",
        "-2.98775",
        "--radius",
        "250",
        "--terrain",
        "flat",
        "--buildings",
        str(data_file("liverpool/overture_buildings_liverpool.parquet")),
        "--surfaces",
        str(data_file("liverpool/overture_segments_liverpool.parquet")),
        "--output",
        str(tmp_path),
    )
    assert done.returncode == 0, done.stderr
    scene = sionna.rt.load_scene(str(tmp_path / done.stdout.strip().split("/")[-1] / "scene.xml"))
    assert len(scene.objects) >= 2
