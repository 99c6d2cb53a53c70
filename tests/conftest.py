"""Shared fixtures: the real data in ../shared/data and scenes compiled from it once per session."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("OWRT_TEST_DATA", ROOT.parent / "shared" / "data"))

MONACO = {"latitude": 43.7360, "longitude": 7.4190, "radius_m": 250.0}
LIVERPOOL = {"latitude": 53.40625, "longitude": -2.98775, "radius_m": 250.0}
SF = {"latitude": 37.76375, "longitude": -122.46305, "radius_m": 250.0}


def data_file(relative: str) -> Path:
    """A file of the shared real data; missing data fails the test (it is never skipped)."""
    path = DATA / relative
    if not path.exists():
        pytest.fail(f"missing test data {path}: the real data in ../shared/data is required")
    return path


@pytest.fixture(scope="session", autouse=True)
def loopback_only():
    """No test reaches beyond 127.0.0.1: any other connection from this process fails loudly."""
    import socket

    connect = socket.socket.connect

    def guarded(self, address):
        if self.family in (socket.AF_INET, socket.AF_INET6) and address[0] not in ("127.0.0.1", "::1", "localhost"):
            raise AssertionError(f"a test tried to reach {address!r}")
        return connect(self, address)

    socket.socket.connect = guarded
    yield
    socket.socket.connect = connect


@pytest.fixture(scope="session", autouse=True)
def cpu_variant():
    """Every test process renders with Mitsuba's LLVM (CPU) variant."""
    from owrt.rt import select_device

    return select_device("cpu")


@pytest.fixture(scope="session")
def scene_cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("scenes")


def monaco_options() -> dict:
    return {
        **MONACO,
        "buildings": data_file("monaco/monaco-latest.osm.pbf"),
        "terrain_source": data_file("monaco/N43E007.hgt.zip"),
        "terrain_resolution_m": 1.0,
    }


def liverpool_options() -> dict:
    return {
        **LIVERPOOL,
        "buildings": data_file("liverpool/overture_buildings_liverpool.parquet"),
        "surfaces": data_file("liverpool/overture_segments_liverpool.parquet"),
        "terrain": "flat",
    }


@pytest.fixture(scope="session")
def monaco_dir(scene_cache) -> Path:
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    return compile_scene(make_spec(**monaco_options(), terrain_tolerance_m=None), cache_dir=scene_cache).path


@pytest.fixture(scope="session")
def monaco_bounded_dir(scene_cache) -> Path:
    """Monaco with the default, error-bounded ground."""
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    return compile_scene(make_spec(**monaco_options()), cache_dir=scene_cache).path


@pytest.fixture(scope="session")
def monaco_scene(monaco_dir):
    from owrt import rt

    return rt.load_scene(monaco_dir)
