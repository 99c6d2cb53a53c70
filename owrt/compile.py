"""compile_scene: SceneSpec -> sources -> geometry -> materials -> an atomic scene directory."""

from __future__ import annotations

import concurrent.futures
import contextlib
import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import shapely

import owrt
from owrt import provenance
from owrt.errors import InvalidSpecError, SourceUnavailableError
from owrt.frame import SceneFrame
from owrt.geometry import ground
from owrt.geometry.footprints import square, to_local
from owrt.geometry.grid import Grid
from owrt.geometry.mesh import Mesh
from owrt.geometry.placement import PlacedBuildings, place_buildings
from owrt.geometry.surfaces import GROUND_CLASSES, class_polygons
from owrt.materials import material_for
from owrt.sources import SourceResult, read_layer
from owrt.sources.dem import Dem, read_dem
from owrt.spec import SceneSpec
from owrt.writer import publish, replace_atomically, scene_xml, staging_directory, write_json, write_ply

if TYPE_CHECKING:  # the network code (httpx, the HTTP cache) loads only when a layer is "auto"
    import httpx

    from owrt.sources.http import Fetcher
    from owrt.sources.network import NetworkSources

log = logging.getLogger(__name__)
Progress = Callable[[str, str], None]
DEFAULT_CACHE_ROOT = ".cache/scenes"
UNDER_BUILDINGS = "under-buildings.ply"  # ground cut out under buildings: for height queries, not for rays


@dataclasses.dataclass
class CompiledScene:
    """Where a compiled scene lives, whether it came from the cache, and stage timings."""

    path: Path
    cached: bool
    timings_s: dict[str, float]
    triangle_counts: dict[str, int]


def cache_root(cache_dir: str | os.PathLike | None = None) -> Path:
    """``cache_dir``, else ``$OWRT_SCENE_CACHE_ROOT``, else ``.cache/scenes``."""
    return Path(cache_dir or os.environ.get("OWRT_SCENE_CACHE_ROOT") or DEFAULT_CACHE_ROOT)


def compile_scene(
    spec: SceneSpec,
    cache_dir=None,
    progress: Progress | None = None,
    network: NetworkSources | None = None,
    client: httpx.Client | None = None,
    source_root=None,
) -> CompiledScene:
    """Compile ``spec`` into ``<cache root>/<spec.directory_name>``, or return the cached one.

    ``"auto"`` layers come from ``network`` (default: the public services) through ``client``;
    raw responses are cached in ``network.http_cache_dir`` (default ``<cache root>/.http``).
    With ``source_root`` (a service's source directory) the scene names its source files relative to it.
    """
    root = cache_root(cache_dir)

    def stage(name: str, message: str) -> None:
        log.info("%s: %s", name, message)
        if progress:
            progress(name, message)

    fetcher = None
    with _naming_auto_layers(spec), contextlib.ExitStack() as resources:
        if "auto" in (spec.buildings, spec.surfaces, spec.terrain_source):
            network, fetcher = _network_fetcher(resources, network, client, root, stage)
            spec = _resolve_auto(spec, network, fetcher)
        final = root / spec.directory_name
        fallback = _fallback_of(root, final.name)
        for found in (final, fallback):
            if found is not None and (found / "scene_info.json").exists():
                return CompiledScene(found, True, {}, _triangle_counts(found))
        timings: dict[str, float] = {}
        with staging_directory(root) as staging:
            built = _build(spec, staging, stage, timings, network, fetcher)
            if source_root is not None:
                for name in ("provenance.json", "scene_info.json", "terrain/scene_info.json"):
                    document = json.loads((staging / name).read_text())
                    write_json(staging / name, provenance.relative_paths(document, Path(source_root).resolve()))
            published = publish(staging, root / built.directory_name)
        if built.directory_name != final.name:  # an "auto" layer fell back to another source: find it again
            replace_atomically(root / f"{FALLBACK_PREFIX}{final.name}", lambda p: p.write_text(built.directory_name))
            final = root / built.directory_name
    stage("done", f"{final}" + ("" if published else " (compiled concurrently by another process)"))
    return CompiledScene(final, not published, timings, _triangle_counts(final))


def read_elevation(spec: SceneSpec, cache_dir=None, network: NetworkSources | None = None, progress=None) -> Dem | None:
    """The DEM under ``spec``'s square as its compile reads it (None unless its terrain is "elevation");
    an "auto" terrain source comes from ``network`` and its HTTP cache under ``cache_dir``."""
    if spec.terrain != "elevation":
        return None
    with _naming_auto_layers(spec), contextlib.ExitStack() as resources:
        fetcher = None
        if spec.terrain_source == "auto":
            network, fetcher = _network_fetcher(resources, network, None, cache_root(cache_dir), progress)
            spec = _resolve_auto(spec, network, fetcher)
        return _elevation(spec, _source_bounds(spec), network, fetcher)


def _network_fetcher(resources: contextlib.ExitStack, network, client, root: Path, stage) -> tuple:
    """(network sources, a Fetcher caching under ``root``/.http unless they name a cache), closed with ``resources``."""
    from owrt.sources.http import Fetcher
    from owrt.sources.network import NetworkSources

    network = network or NetworkSources()
    fetcher = Fetcher(
        client,
        network.http_cache_dir or root / ".http",
        offline=network.offline,
        retries=network.http_retries,
        backoff_s=network.http_backoff_s,
        max_concurrency=network.http_max_concurrency,
        progress=lambda message: stage and stage("download", message),
    )
    resources.enter_context(fetcher)  # closes its cache, and its client unless ``client`` was given
    return network, fetcher


FALLBACK_PREFIX = ".fallback-"  # <root>/.fallback-<directory> names the scene built instead of <directory>
FALLBACK_REUSE_S = 86400.0  # after this, the preferred source is tried again


def _fallback_of(root: Path, directory: str) -> Path | None:
    """The scene built the last time ``directory``'s preferred source was unavailable, if recent."""
    note = root / f"{FALLBACK_PREFIX}{directory}"
    try:
        if time.time() - note.stat().st_mtime < FALLBACK_REUSE_S:
            return root / note.read_text().strip()
    except FileNotFoundError:
        pass
    return None


AUTO_INSTEAD = {  # what to pass instead of "auto" to compile without the network
    "buildings": 'buildings="none" (--buildings none) or building files (OSM .osm.pbf/.osm/.json, Overture .parquet)',
    "surfaces": 'surfaces="none" (--surfaces none) or surface files (an OSM file carries roads, water and land cover)',
    "terrain_source": 'terrain="flat" (--terrain flat) or terrain files (GeoTIFF, .hgt, terrarium tiles, PMTiles)',
}


@contextlib.contextmanager
def _naming_auto_layers(spec: SceneSpec):
    """A network failure names the "auto" layers that needed the network and what to pass instead."""
    try:
        yield
    except SourceUnavailableError as exc:
        auto = [name for name in AUTO_INSTEAD if getattr(spec, name) == "auto"]
        if not auto:
            raise
        hint = "; ".join(f'{name} is "auto", which reads the network: pass {AUTO_INSTEAD[name]}' for name in auto)
        message = str(exc).removeprefix(f"{exc.source}: ")
        raise SourceUnavailableError(exc.source, f"{message} ({hint})", retryable=exc.retryable) from exc


def _resolve_auto(spec: SceneSpec, network: NetworkSources, fetcher: Fetcher) -> SceneSpec:
    """The spec with the identity of each "auto" layer: the Overture release, the terrarium zoom."""
    from owrt.sources.network import resolve_release, terrain_zoom

    ids = dict(spec.source_ids)
    if "auto" in (spec.buildings, spec.surfaces):
        release = resolve_release(network, fetcher)
        for name in ("buildings", "surfaces"):
            if getattr(spec, name) == "auto":
                ids[name] = {"auto": "overture", "release": release}
    if spec.terrain_source == "auto":
        zoom = terrain_zoom(spec.latitude, spec.terrain_resolution_m, network)
        ids["terrain_source"] = {"auto": "terrarium", "zoom": zoom}
    return dataclasses.replace(spec, source_ids=ids)


def _triangle_counts(path: Path) -> dict[str, int]:
    info = json.loads((path / "scene_info.json").read_text())
    return {name: obj["triangles"] for name, obj in info["objects"].items()}


@dataclasses.dataclass
class Layers:
    """What the sources stage read: buildings, surfaces, the DEM (None without elevation)."""

    buildings: SourceResult
    surfaces: SourceResult
    dem: Dem | None


@dataclasses.dataclass
class Terrain:
    """The frame, the terrain grid (None for terrain "none"), the class polygons, the sea and facts."""

    frame: SceneFrame
    grid: Grid | None
    polygons: dict
    sea: shapely.Geometry
    facts: dict


def _read_sources(spec: SceneSpec, network, fetcher) -> tuple[Layers, SceneSpec]:
    """The three layers, and the spec with the identities of "auto" layers that fell back to another source."""
    bounds = _source_bounds(spec)
    if bounds[2] - bounds[0] > 180 and (
        spec.terrain == "elevation" or spec.buildings != "none" or spec.surfaces != "none"
    ):
        raise InvalidSpecError(
            "longitude",
            "a scene that crosses the antimeridian can only be compiled "
            "without source data (buildings and surfaces 'none', terrain 'flat' or 'none')",
        )
    empty = SourceResult([], [], {"provider": None, "release": None, "files": []})
    used: dict = {}
    if spec.buildings == "auto":
        from owrt.sources.network import read_auto_buildings

        buildings, fallback = read_auto_buildings(bounds, network, fetcher, spec.source_ids["buildings"]["release"])
        if fallback:
            used["buildings"] = fallback
    else:
        buildings = read_layer("buildings", spec.buildings, bounds) if isinstance(spec.buildings, tuple) else empty
    if spec.surfaces == spec.buildings and (spec.surfaces != "auto" or "buildings" in used):
        surfaces = buildings  # one OSM file or one Overpass answer carries both
        if "buildings" in used:
            used["surfaces"] = used["buildings"]
    elif spec.surfaces == "auto":
        from owrt.sources.network import read_overture_layer

        surfaces = read_overture_layer("surfaces", bounds, network, spec.source_ids["surfaces"]["release"])
    else:
        surfaces = read_layer("surfaces", spec.surfaces, bounds) if isinstance(spec.surfaces, tuple) else empty
    dem = _elevation(spec, bounds, network, fetcher) if spec.terrain == "elevation" else None
    return Layers(buildings, surfaces, dem), dataclasses.replace(spec, source_ids={**spec.source_ids, **used})


def _source_bounds(spec: SceneSpec) -> tuple[float, float, float, float]:
    """The lon/lat bounds the sources are read over: the square with a margin for the terrain's edge."""
    frame0 = SceneFrame(spec.latitude, spec.longitude, 0.0, spec.radius_m)
    return frame0.lonlat_bounds(margin_m=max(50.0, 3 * spec.terrain_resolution_m))


def _elevation(spec: SceneSpec, bounds, network, fetcher) -> Dem:
    if spec.terrain_source == "auto":
        from owrt.sources.network import read_terrain_tiles

        return read_terrain_tiles(bounds, spec.source_ids["terrain_source"]["zoom"], network, fetcher)
    return read_dem(spec.terrain_source, bounds)


def _terrain(spec: SceneSpec, layers: Layers) -> Terrain:
    """The frame at the centre's modelled height, the grid with the DEM's heights, the class polygons and the sea."""
    frame0 = SceneFrame(spec.latitude, spec.longitude, 0.0, spec.radius_m)
    if spec.terrain == "none":
        return Terrain(frame0, None, {}, shapely.Polygon(), {})
    region = square(spec.radius_m)
    records = layers.surfaces.surfaces
    local = [
        dataclasses.replace(r, geometry=g)
        for r, g in zip(records, to_local(np.array([r.geometry for r in records], dtype=object), frame0))
    ]
    frame, dem = frame0, layers.dem

    def height_m(east, north):  # the DEM above sea level: checks and completes the sea
        return dem.sample(*frame0.to_geographic(east, north)[:2])

    grid = Grid.spanning(spec.radius_m, spec.terrain_resolution_m)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:  # GEOS and NumPy release the GIL: two cores
        classes = pool.submit(class_polygons, local, region, height_m if dem is not None else None)
        if dem is not None:
            lon, lat, up_0, up_per_m = frame0.lattice_to_geographic(grid.axis_m())
            h = dem.sample(lon, lat)
        polygons, counts, sea = classes.result()
    facts = {"surface_counts": counts}
    if dem is not None:
        if not sea.is_empty:
            at_sea = grid.face_vertices(grid.faces_in(sea))
            h[at_sea] = 0.0  # the sea surface sits at 0 m; bathymetry is not terrain
            facts["sea_vertex_count"] = int(at_sea.sum())
        centre_h = float(dataclasses.replace(grid, heights_m=h.reshape(grid.heights_m.shape)).height_at(0.0, 0.0))
        frame = SceneFrame(spec.latitude, spec.longitude, centre_h, spec.radius_m)
        grid.heights_m = (up_0 + up_per_m * h - centre_h).reshape(
            grid.heights_m.shape
        )  # the frame's up at the DEM's heights
        facts["dem_height_range_m"] = [round(float(h.min()), 3), round(float(h.max()), 3)]
    return Terrain(frame, grid, polygons, sea, facts)


def _buildings(spec: SceneSpec, layers: Layers, terrain: Terrain) -> PlacedBuildings:
    """The buildings of the square standing on the terrain grid."""
    return place_buildings(
        layers.buildings.buildings,
        terrain.frame,
        terrain.grid,
        spec.radius_m,
        spec.storey_height_m,
        spec.terrain_tolerance_m,
        spec.material_profile,
    )


def _ground(spec: SceneSpec, terrain: Terrain, footprints) -> ground.GroundMesh:
    """The full grid, or the error-bounded ground cut along class borders and ``footprints``."""
    if spec.terrain_tolerance_m is None:
        return ground.full_grid(terrain.grid, terrain.polygons)
    frame = terrain.frame

    def sea_z(east, north):  # 0 m above sea level: on elevation terrain it follows the Earth's curve
        if spec.terrain == "flat":
            return np.zeros(len(east))
        lon, lat, _ = frame.to_geographic(east, north)
        return np.asarray(frame.to_local(lon, lat, np.zeros(len(east)))[2])

    return ground.error_bounded(
        terrain.grid, spec.terrain_tolerance_m, terrain.polygons, terrain.sea, footprints, sea_z, square(spec.radius_m)
    )


def _submesh(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """``faces`` with only the vertices they use."""
    used, compact = np.unique(faces, return_inverse=True)
    return Mesh(vertices[used], compact.reshape(-1, 3))


def _write(
    spec: SceneSpec,
    out: Path,
    stage: Progress,
    layers: Layers,
    terrain: Terrain,
    placed: PlacedBuildings,
    surface: ground.GroundMesh | None,
) -> None:
    """Meshes, scene.xml, scene_info.json, terrain/scene_info.json, buildings.geojson and provenance.json."""
    (out / "meshes").mkdir()
    (out / "terrain").mkdir()
    objects: dict[str, dict] = {}

    def add(name: str, material: str, mesh: Mesh) -> None:
        if len(mesh.faces):
            write_ply(out / "meshes" / f"{name}.ply", mesh)
            stage("write", f"meshes/{name}.ply: {len(mesh.faces)} triangles")
            objects[name] = {
                "file": f"meshes/{name}.ply",
                "material": material,
                "triangles": int(len(mesh.faces)),
                "vertices": int(len(mesh.vertices)),
            }

    if surface is not None:
        for code, name in enumerate(GROUND_CLASSES):
            add(
                f"terrain-{name}",
                material_for(spec.material_profile, name),
                _submesh(surface.vertices, surface.faces[(surface.codes == code) & ~surface.under_buildings]),
            )
        if surface.under_buildings.any():
            write_ply(
                out / "terrain" / UNDER_BUILDINGS, _submesh(surface.vertices, surface.faces[surface.under_buildings])
            )
    for name, (material, mesh) in placed.objects.items():
        add(name, material, mesh)
    (out / "scene.xml").write_text(scene_xml(objects), encoding="utf-8")

    counts, grid, frame, dem = placed.counts, terrain.grid, terrain.frame, layers.dem
    building_prov = layers.buildings.provenance
    write_json(
        out / "scene_info.json",
        {
            "owrt_version": owrt.__version__,
            "key": spec.key,
            "spec": spec.canonical(),
            "center": {"latitude": spec.latitude, "longitude": spec.longitude, "height_m": frame.height_m},
            "radius_m": spec.radius_m,
            "terrain": spec.terrain,
            "material_profile": spec.material_profile,
            "objects": objects,
            "provenance": provenance.summary(counts, terrain.facts, dem, building_prov, layers.surfaces.provenance),
        },
    )
    write_json(
        out / "terrain" / "scene_info.json",
        {
            "terrain": spec.terrain,
            "terrain_resolution_m": spec.terrain_resolution_m,
            "grid": None if grid is None else {"cells": grid.cells, "spacing_m": grid.spacing_m},
            "terrain_source": None if dem is None else {**dem.provenance, "void_filled_count": dem.void_count},
            "surface_source": {
                "provider": layers.surfaces.provenance["provider"],
                "release": layers.surfaces.provenance.get("release"),
            },
            "class_triangle_counts": None
            if surface is None
            else {name: objects.get(f"terrain-{name}", {}).get("triangles", 0) for name in GROUND_CLASSES},
            "terrain_tolerance_m": spec.terrain_tolerance_m,
            "under_buildings": None
            if surface is None or not surface.under_buildings.any()
            else {
                "file": f"terrain/{UNDER_BUILDINGS}",
                "triangles": int(surface.under_buildings.sum()),
            },
            **terrain.facts,
        },
    )
    sources = {"buildings": building_prov, "surfaces": layers.surfaces.provenance}
    if dem is not None:
        sources["terrain"] = dem.provenance
    write_json(out / "buildings.geojson", {"type": "FeatureCollection", "features": placed.features}, indent=None)
    simplification_m = (
        None if grid is None or spec.terrain_tolerance_m is None else ground.border_simplification_m(grid)
    )
    materials = {
        **provenance.surface_materials(spec.material_profile),
        **{name: material for name, (material, _) in placed.objects.items() if name in objects},
    }
    write_json(out / "provenance.json", provenance.record(spec, frame, sources, materials, simplification_m))


def _build(spec: SceneSpec, out: Path, stage: Progress, timings: dict[str, float], network, fetcher) -> SceneSpec:
    """Write the scene into ``out``, one stage after another; returns the spec of the data actually used."""
    start = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal start
        now = time.perf_counter()
        timings[name] = now - start
        start = now

    stage("sources", "reading buildings, surfaces and elevation")
    layers, spec = _read_sources(spec, network, fetcher)
    lap("sources")
    stage("terrain", f"{spec.terrain} terrain at {spec.terrain_resolution_m:g} m and ground classes")
    terrain = _terrain(spec, layers)
    lap("terrain")
    stage("buildings", f"{len(layers.buildings.buildings)} footprints from {layers.buildings.provenance['provider']}")
    placed = _buildings(spec, layers, terrain)
    lap("buildings")
    surface = None
    if terrain.grid is not None:
        stage(
            "ground",
            "full grid"
            if spec.terrain_tolerance_m is None
            else f"error-bounded at {spec.terrain_tolerance_m:g} m, cut along class borders and footprints",
        )
        surface = _ground(spec, terrain, placed.footprints)
        lap("ground")
    stage("write", "meshes, scene.xml and provenance")
    _write(spec, out, stage, layers, terrain, placed, surface)
    lap("write")
    return spec
