"""Network sources against real data served from 127.0.0.1: same scenes as the local files, faults, caching."""

import contextlib
import gzip
import json
import os
import shutil
import socket
import time

import diskcache
import httpx
import numpy as np
import pytest

from owrt.compile import compile_scene
from owrt.errors import SourceDataError, SourceUnavailableError
from owrt.sources.dem import decode_terrarium
from owrt.sources.network import NetworkSources
from owrt.spec import make_spec
from tests.conftest import LIVERPOOL, MONACO, SF, data_file
from tests.integration.helpers import buildings, info
from tests.integration.netserver import DataServer

TILES = {
    "monaco": ("monaco/terrarium_z13_from_srtm3", MONACO, 13),
    "grandcanyon": ("grandcanyon", {"latitude": 36.10, "longitude": -112.24, "radius_m": 1000.0}, 11),
    "badschandau": ("badschandau", {"latitude": 50.917, "longitude": 14.155, "radius_m": 1000.0}, 11),
}
RELEASE = "2025-01-22.0"


@pytest.fixture()
def server():
    routes = {}
    for directory, _, _ in TILES.values():
        for tile in data_file(directory).glob("*.png"):
            z, x, y = tile.stem.split("_")[-3:]
            routes[f"/tiles/{z}/{x}/{y}.png"] = tile.read_bytes()
    routes["/overpass"] = gzip.open(data_file("sf/overpass_sf_parnassus_buildings.json.gz")).read()
    routes["/stac/catalog.json"] = json.dumps(
        {
            "type": "Catalog",
            "id": "Overture Releases",
            "stac_version": "1.1.0",
            "description": "test",
            "links": [{"rel": "child", "href": f"./{r}/catalog.json"} for r in ("2024-07-22.0", RELEASE)],
        }
    ).encode()
    served = DataServer(routes)
    yield served
    served.stop()


@pytest.fixture()
def overture_root(tmp_path):
    """A local directory in Overture's release layout, made from the real Overture files."""
    root = tmp_path / "overture"
    for release, theme, kind, source in (
        (RELEASE, "buildings", "building", "liverpool/overture_buildings_liverpool.parquet"),
        (RELEASE, "transportation", "segment", "liverpool/overture_segments_liverpool.parquet"),
        ("2024-07-22.0", "buildings", "building", "overture/overture_buildings_mayen_koblenz.parquet"),
        ("2024-07-22.0", "transportation", "segment", "liverpool/overture_segments_liverpool.parquet"),
    ):
        target = root / "release" / release / f"theme={theme}" / f"type={kind}"
        target.mkdir(parents=True)
        shutil.copy(data_file(source), target / "part-00000.parquet")
    return root


def network(server, tmp_path, **changes) -> NetworkSources:
    options = {
        "overture_root": str(tmp_path / "no-overture-here"),
        "overture_stac_url": f"{server.url}/stac/catalog.json",
        "overpass_url": f"{server.url}/overpass",
        "terrain_tiles_url": server.url + "/tiles/{z}/{x}/{y}.png",
        "terrain_tiles_max_zoom": 13,
        "terrain_source_resolution_m": 10.0,
        "http_cache_dir": str(tmp_path / "http"),
        "http_backoff_s": 0.05,
    }
    return NetworkSources(**{**options, **changes})


def terrain_only(place: dict, **changes):
    return make_spec(**place, buildings="none", surfaces="none", terrain_resolution_m=10.0, **changes)


@pytest.mark.parametrize("name", list(TILES))
def test_terrain_tiles_over_http_give_the_local_scene(name, server, tmp_path):
    directory, place, zoom = TILES[name]
    local = compile_scene(terrain_only(place, terrain_source=data_file(directory)), cache_dir=tmp_path / "local").path
    remote = compile_scene(
        terrain_only(place),
        cache_dir=tmp_path / "remote",
        network=network(server, tmp_path, terrain_tiles_max_zoom=zoom),
    ).path
    ply = "meshes/terrain-ground.ply"
    assert (remote / ply).read_bytes() == (local / ply).read_bytes()
    source = json.loads((remote / "terrain" / "scene_info.json").read_text())["terrain_source"]
    assert source["zoom"] == zoom and source["tiles"] and source["url_template"].startswith(server.url)
    assert info(remote)["spec"]["terrain_source"] == {"auto": "terrarium", "zoom": zoom}
    assert server.total == len(source["tiles"])


def test_overpass_fallback_gives_the_recorded_scene(server, tmp_path):
    local = compile_scene(
        make_spec(**SF, buildings=data_file("sf/overpass_sf_parnassus_buildings.json.gz"), terrain="flat"),
        cache_dir=tmp_path / "local",
    ).path
    remote = compile_scene(
        make_spec(**SF, terrain="flat"), cache_dir=tmp_path / "remote", network=network(server, tmp_path)
    ).path
    assert [f["properties"] for f in buildings(remote)] == [f["properties"] for f in buildings(local)]
    assert (remote / "meshes/buildings-wall.ply").read_bytes() == (local / "meshes/buildings-wall.ply").read_bytes()
    provenance = info(remote)["provenance"]
    assert (
        provenance["building_provider"] == "OpenStreetMap" and provenance["building_release"] == "2017-10-20T23:50:02Z"
    )
    assert any("Overture unavailable" in w for w in provenance["warnings"])
    assert info(remote)["spec"]["buildings"]["auto"] == "osm-overpass"
    assert server.requests["/overpass"] == 1  # one bbox query for buildings and surfaces
    again = compile_scene(
        make_spec(**SF, terrain="flat"), cache_dir=tmp_path / "remote", network=network(server, tmp_path)
    )
    assert again.cached and again.path == remote and server.requests["/overpass"] == 1  # found again, not rebuilt


def test_overture_mirror_gives_the_local_scene(server, tmp_path, overture_root):
    files = {
        "buildings": data_file("liverpool/overture_buildings_liverpool.parquet"),
        "surfaces": data_file("liverpool/overture_segments_liverpool.parquet"),
    }
    local = compile_scene(make_spec(**LIVERPOOL, terrain="flat", **files), cache_dir=tmp_path / "local").path
    sources = network(server, tmp_path, overture_root=str(overture_root))
    remote = compile_scene(make_spec(**LIVERPOOL, terrain="flat"), cache_dir=tmp_path / "remote", network=sources).path
    assert [f["properties"] for f in buildings(remote)] == [f["properties"] for f in buildings(local)]
    assert (remote / "meshes/terrain-pavement.ply").read_bytes() == (local / "meshes/terrain-pavement.ply").read_bytes()
    assert info(remote)["provenance"]["building_release"] == RELEASE  # the newest the STAC catalogue lists
    assert info(remote)["spec"]["buildings"] == {"auto": "overture", "release": RELEASE}
    koblenz = {"latitude": 50.3462, "longitude": 7.3962, "radius_m": 120.0, "terrain": "flat", "surfaces": "none"}
    pinned = compile_scene(
        make_spec(**koblenz),
        cache_dir=tmp_path / "remote",
        network=dataclass_replace(sources, overture_release="2024-07-22.0"),
    )
    by_file = compile_scene(
        make_spec(**koblenz, buildings=data_file("overture/overture_buildings_mayen_koblenz.parquet")),
        cache_dir=tmp_path / "local",
    )
    assert info(pinned.path)["provenance"]["building_release"] == "2024-07-22.0"
    assert [f["properties"] for f in buildings(pinned.path)] == [f["properties"] for f in buildings(by_file.path)]
    assert len(buildings(pinned.path)) > 40


def dataclass_replace(sources, **changes):
    import dataclasses

    return dataclasses.replace(sources, **changes)


def test_warm_cache_makes_no_request(server, tmp_path):
    spec = make_spec(**MONACO, buildings="none", surfaces="none", terrain_resolution_m=10.0)
    sources = network(server, tmp_path)
    first = compile_scene(spec, cache_dir=tmp_path / "a", network=sources)
    count = server.total
    assert count > 0
    again = compile_scene(spec, cache_dir=tmp_path / "b", network=sources)  # a new scene cache, the same HTTP cache
    same = compile_scene(spec, cache_dir=tmp_path / "a", network=sources)
    offline = compile_scene(spec, cache_dir=tmp_path / "c", network=dataclass_replace(sources, offline=True))
    assert server.total == count
    assert same.cached and not again.cached and not offline.cached
    assert (again.path / "meshes/terrain-ground.ply").read_bytes() == (
        first.path / "meshes/terrain-ground.ply"
    ).read_bytes()


def cached_bodies(tmp_path) -> list[bytes]:
    with diskcache.Cache(str(tmp_path / "http")) as cache:
        return [cache[key] for key in cache.iterkeys()]


def monaco_tiles(server, tmp_path) -> list[str]:
    """The tile paths a Monaco terrain compile asks for (learnt with a throwaway HTTP cache)."""
    compile_scene(
        terrain_only(MONACO),
        cache_dir=tmp_path / "probe",
        network=network(server, tmp_path, http_cache_dir=str(tmp_path / "probe-http")),
    )
    tiles = sorted(p for p in server.requests if p.startswith("/tiles/"))
    server.requests.clear()
    return tiles


@pytest.mark.parametrize(
    ("fault", "tries"), [(["429:1"], 2), (["429:soon"], 2), (["500", "500"], 3), (["truncate"], 2), (["sleep:1.5"], 2)]
)
def test_transient_faults_are_retried(fault, tries, server, tmp_path):
    target = monaco_tiles(server, tmp_path)[0]
    server.faults[target] = list(fault)
    client = httpx.Client(timeout=0.5)
    started = time.monotonic()
    result = compile_scene(
        terrain_only(MONACO), cache_dir=tmp_path / "s", network=network(server, tmp_path), client=client
    )
    assert server.requests[target] == tries
    if fault[0] == "429:1":
        assert time.monotonic() - started >= 1.0  # Retry-After was honoured (a malformed one is ignored)
    assert (result.path / "meshes/terrain-ground.ply").exists()
    for body in cached_bodies(tmp_path):
        decode_terrarium(body, "cached")  # every cached answer is a whole, valid tile


def test_corrupt_tile_is_a_typed_error_and_never_cached(server, tmp_path):
    tiles = monaco_tiles(server, tmp_path)
    target = tiles[0]
    server.faults[target] = ["corrupt"] * 10
    with pytest.raises(SourceDataError) as caught:
        compile_scene(terrain_only(MONACO), cache_dir=tmp_path / "s", network=network(server, tmp_path))
    assert caught.value.source == "terrain_source" and "not a readable PNG" in str(caught.value)
    assert server.requests[target] == 5  # the first try and four retries
    assert len(cached_bodies(tmp_path)) == len(tiles) - 1
    assert not list((tmp_path / "s").glob("scene_*"))


def test_overpass_remark_is_an_error_not_data(server, tmp_path):
    remark = json.dumps(
        {
            "version": 0.6,
            "elements": [],
            "remark": 'runtime error: Query timed out in "query" at line 1 after 2 seconds.',
        }
    )
    server.faults["/overpass"] = [f"body:{remark}"] * 10
    with pytest.raises(SourceUnavailableError) as caught:
        compile_scene(make_spec(**SF, terrain="flat"), cache_dir=tmp_path / "s", network=network(server, tmp_path))
    assert caught.value.source == "buildings" and "Query timed out" in str(caught.value) and caught.value.retryable
    assert cached_bodies(tmp_path) == [server.routes["/stac/catalog.json"]]


def test_service_gone_and_offline_misses_name_the_source(server, tmp_path):
    sources = network(server, tmp_path)
    server.stop()
    with pytest.raises(SourceUnavailableError) as caught:
        compile_scene(terrain_only(MONACO), cache_dir=tmp_path / "s", network=sources)
    assert caught.value.source == "terrain_source" and caught.value.retryable
    with pytest.raises(SourceUnavailableError, match="offline, and not in the cache: GET http://127.0.0.1"):
        compile_scene(terrain_only(MONACO), cache_dir=tmp_path / "s", network=dataclass_replace(sources, offline=True))
    assert not list((tmp_path / "s").glob("scene_*"))


def test_user_agent_names_owrt(server, tmp_path):
    from owrt.sources.http import Fetcher

    seen = []
    transport = httpx.HTTPTransport()

    class Recording(httpx.BaseTransport):
        def handle_request(self, request):
            seen.append(request.headers["User-Agent"])
            return transport.handle_request(request)

    Fetcher(httpx.Client(transport=Recording())).fetch(
        "test", f"{server.url}/stac/catalog.json", validate=lambda b: None
    )
    assert seen and seen[0].startswith("owrt/")
    assert np.all([s == seen[0] for s in seen])


def open_files_under(directory) -> list[str]:
    """The files below ``directory`` this process holds open (Linux: /proc/self/fd)."""
    found = []
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):  # a descriptor closed meanwhile
            target = os.readlink(f"/proc/self/fd/{fd}")
            found += [target] if target.startswith(str(directory)) else []
    return found


def test_a_fetcher_leaves_a_given_client_alone_and_closes_what_it_opened(tmp_path):
    from owrt.sources.http import USER_AGENT, Fetcher

    seen = []

    def answer(request):
        seen.append(request.headers["User-Agent"])
        return httpx.Response(200, content=b"ok")

    client = httpx.Client(transport=httpx.MockTransport(answer))
    headers = dict(client.headers)
    with Fetcher(client, tmp_path / "http") as fetcher:
        assert fetcher.fetch("test", "http://mirror/a", validate=lambda b: None) == b"ok"
        assert (
            fetcher.fetch_many("test", ["http://mirror/b", "http://mirror/c"], validate=lambda b: None) == [b"ok"] * 2
        )
        assert open_files_under(tmp_path / "http")  # the cache is open while fetching
    assert seen == [USER_AGENT] * 3  # each request names owrt ...
    assert dict(client.headers) == headers and not client.is_closed  # ... and the caller's client is as it was
    assert not open_files_under(tmp_path / "http")  # the cache's connections (one per thread) are closed
    client.headers["User-Agent"] = "owrt-mirror-check/1"
    Fetcher(client).fetch("test", "http://mirror/d", validate=lambda b: None)
    assert seen[-1] == "owrt-mirror-check/1"  # a User-Agent that names owrt is kept
    with Fetcher() as own:
        assert own.client.headers["User-Agent"] == USER_AGENT
    assert own.client.is_closed


def test_auto_layers_without_network_name_the_option_and_what_to_pass(tmp_path):
    """Non-OSM buildings leave surfaces "auto" to the network: a failed lookup is not retried and says what to pass."""
    calls = []

    class NoNameService(httpx.BaseTransport):
        def handle_request(self, request):
            calls.append(str(request.url))
            raise httpx.ConnectError("[Errno -2] Name or service not known", request=request) from socket.gaierror(
                -2, "Name or service not known"
            )

    spec = make_spec(**LIVERPOOL, buildings=data_file("liverpool/overture_buildings_liverpool.parquet"), terrain="flat")
    assert spec.surfaces == "auto"
    with pytest.raises(SourceUnavailableError) as caught:
        compile_scene(
            spec,
            cache_dir=tmp_path / "s",
            client=httpx.Client(transport=NoNameService()),
            network=NetworkSources(http_backoff_s=0.0),
        )
    assert len(calls) == 1 and caught.value.source == "overture_release"
    assert 'surfaces is "auto"' in str(caught.value) and 'surfaces="none"' in str(caught.value)
    assert "buildings is" not in str(caught.value)
    with pytest.raises(SourceUnavailableError, match='offline: Overture at s3://.*surfaces="none"'):
        compile_scene(
            spec,
            cache_dir=tmp_path / "s",
            client=httpx.Client(transport=NoNameService()),
            network=NetworkSources(overture_release=RELEASE, offline=True),
        )
    assert len(calls) == 1 and not list((tmp_path / "s").glob("scene_*"))
