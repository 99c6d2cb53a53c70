"""The scene cache: reuse, concurrent compiles, a killed compile, and nothing half-written."""

import multiprocessing
import os
import signal
import subprocess
import sys
import time

from owrt.compile import cache_root, compile_scene
from owrt.spec import make_spec
from service.housekeeping import remove_stale_temporaries
from tests.conftest import MONACO, data_file
from tests.integration.helpers import info


def small_monaco():
    return make_spec(
        **{**MONACO, "radius_m": 120.0},
        buildings=data_file("monaco/monaco-latest.osm.pbf"),
        terrain_source=data_file("monaco/N43E007.hgt.zip"),
        terrain_resolution_m=2.0,
    )


def _compile_into(root: str) -> str:
    return str(compile_scene(small_monaco(), cache_dir=root).path)


def assert_complete(path):
    objects = info(path)["objects"]
    assert objects and all((path / o["file"]).is_file() for o in objects.values())
    for name in ("scene.xml", "provenance.json", "terrain/scene_info.json", "buildings.geojson"):
        assert (path / name).is_file()


def test_second_compile_is_served_from_the_cache(tmp_path):
    first = compile_scene(small_monaco(), cache_dir=tmp_path)
    before = {p: p.stat().st_mtime_ns for p in first.path.rglob("*")}
    second = compile_scene(small_monaco(), cache_dir=tmp_path)
    assert (first.cached, second.cached) == (False, True)
    assert second.path == first.path
    assert {p: p.stat().st_mtime_ns for p in second.path.rglob("*")} == before


def test_cache_root_order(tmp_path, monkeypatch):
    monkeypatch.setenv("OWRT_SCENE_CACHE_ROOT", str(tmp_path / "env"))
    assert cache_root(tmp_path / "arg") == tmp_path / "arg"
    assert cache_root() == tmp_path / "env"
    monkeypatch.delenv("OWRT_SCENE_CACHE_ROOT")
    assert str(cache_root()) == ".cache/scenes"


def test_concurrent_compiles_leave_one_complete_directory(tmp_path):
    with multiprocessing.get_context("spawn").Pool(3) as pool:
        paths = pool.map(_compile_into, [str(tmp_path)] * 3)
    assert len(set(paths)) == 1
    assert [p.name for p in tmp_path.iterdir()] == [small_monaco().directory_name]
    assert_complete(tmp_path / small_monaco().directory_name)


CHILD = """
import sys, time
from pathlib import Path
from owrt.compile import compile_scene
from tests.integration.test_cache import small_monaco

def progress(stage, message):
    if stage == "write" and message.startswith("meshes/"):
        Path(sys.argv[2]).write_text("writing")
        time.sleep(120)

compile_scene(small_monaco(), cache_dir=sys.argv[1], progress=progress)
"""


def test_killed_compile_leaves_no_scene_and_the_sweep_cleans_up(tmp_path):
    root, marker = tmp_path / "cache", tmp_path / "marker"
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(root), str(marker)], cwd=os.getcwd())
    deadline = time.monotonic() + 120
    while not marker.exists():
        assert child.poll() is None and time.monotonic() < deadline, "the compile never reached the write stage"
        time.sleep(0.05)
    child.send_signal(signal.SIGKILL)
    child.wait()
    assert not list(root.glob("scene_*"))
    assert len(list(root.glob(".tmp-*"))) == 1  # the dead compile's private staging directory
    result = compile_scene(small_monaco(), cache_dir=root)
    assert not result.cached
    assert len(list(root.glob(".tmp-*"))) == 1  # the library leaves other processes' temporaries alone
    assert remove_stale_temporaries(root) == 1  # the workers' sweep removes it
    assert [p.name for p in root.iterdir()] == [result.path.name]
    assert_complete(result.path)
