"""compile_scene: SceneSpec -> sources -> geometry -> materials -> an atomic scene directory."""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import platform
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import numpy as np
import shapely

import owrt
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.geometry import buildings as bld
from owrt.geometry.footprints import GRID_M, repair, square, to_local
from owrt.geometry.mesh import Mesh
from owrt.geometry import ground
from owrt.geometry.surfaces import GROUND_CLASSES, class_polygons
from owrt.geometry.grid import Grid
from owrt.materials import material_for
from owrt.sources import SourceResult, read_layer
from owrt.sources.dem import Dem, read_dem
from owrt.sources.http import Fetcher
from owrt.sources.network import (
    NetworkSources,
    read_auto_buildings,
    read_overture_layer,
    read_terrain_tiles,
    resolve_release,
    terrain_zoom,
)
from owrt.spec import SceneSpec
from owrt.writer import publish, scene_xml, staging_directory, write_json, write_ply

log = logging.getLogger(__name__)
Progress = Callable[[str, str], None]
DEFAULT_CACHE_ROOT = ".cache/scenes"
BOUNDARY_TOLERANCE_M = 0.01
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
    spec: SceneSpec, cache_dir=None, progress: Progress | None = None,
    network: NetworkSources | None = None, client: httpx.Client | None = None,
) -> CompiledScene:
    """Compile ``spec`` into ``<cache root>/<spec.directory_name>``, or return the cached one.

    ``"auto"`` layers come from ``network`` (default: the public services) through ``client``;
    raw responses are cached in ``network.http_cache_dir`` (default ``<cache root>/.http``).
    """
    root = cache_root(cache_dir)

    def stage(name: str, message: str) -> None:
        log.info("%s: %s", name, message)
        if progress:
            progress(name, message)

    fetcher = None
    if "auto" in (spec.buildings, spec.surfaces, spec.terrain_source):
        network = network or NetworkSources()
        fetcher = Fetcher(client, network.http_cache_dir or root / ".http", offline=network.offline,
                          retries=network.http_retries, backoff_s=network.http_backoff_s,
                          max_concurrency=network.http_max_concurrency,
                          progress=lambda message: stage("download", message))
        spec = _resolve_auto(spec, network, fetcher)
    final = root / spec.directory_name
    if (final / "scene_info.json").exists():
        return CompiledScene(final, True, {}, _triangle_counts(final))
    timings: dict[str, float] = {}
    with staging_directory(root, spec.key) as staging:
        spec = _build(spec, staging, stage, timings, network, fetcher)
        final = root / spec.directory_name
        published = publish(staging, final)
    stage("done", f"{final}" + ("" if published else " (compiled concurrently by another process)"))
    return CompiledScene(final, not published, timings, _triangle_counts(final))


def _resolve_auto(spec: SceneSpec, network: NetworkSources, fetcher: Fetcher) -> SceneSpec:
    """The spec with the identity of each "auto" layer: the Overture release, the terrarium zoom."""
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


def _read_sources(spec: SceneSpec, bounds, network, fetcher) -> tuple[SourceResult, SourceResult, Dem | None, dict]:
    """The three layers, and the identities of "auto" layers that fell back to another source."""
    empty = SourceResult([], [], {"provider": None, "release": None, "files": []})
    used: dict = {}
    if spec.buildings == "auto":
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
        surfaces = read_overture_layer("surfaces", bounds, network, spec.source_ids["surfaces"]["release"])
    else:
        surfaces = read_layer("surfaces", spec.surfaces, bounds) if isinstance(spec.surfaces, tuple) else empty
    if spec.terrain != "elevation":
        dem = None
    elif spec.terrain_source == "auto":
        dem = read_terrain_tiles(bounds, spec.source_ids["terrain_source"]["zoom"], network, fetcher)
    else:
        dem = read_dem(spec.terrain_source, bounds)
    return buildings, surfaces, dem, used


def _terrain(spec: SceneSpec, surfaces: SourceResult, dem: Dem | None):
    """The frame, the terrain grid with the DEM's heights, the class polygons, the sea, and facts."""
    frame0 = SceneFrame(spec.latitude, spec.longitude, 0.0, spec.radius_m)
    region = square(spec.radius_m)
    local = [dataclasses.replace(r, geometry=to_local(r.geometry, frame0)) for r in surfaces.surfaces]
    polygons, counts, sea = class_polygons(local, region)
    grid = Grid.spanning(spec.radius_m, spec.terrain_resolution_m)
    facts = {"surface_counts": counts}
    frame = frame0
    if dem is not None:
        east, north = grid.vertex_coordinates()
        lon, lat, _ = frame0.to_geographic(east, north)
        h = dem.sample(lon, lat)
        if not sea.is_empty:
            sea_faces = shapely.contains_xy(sea, *grid.face_centroids())
            at_sea = np.unique(grid.faces()[sea_faces])
            h[at_sea] = 0.0  # the sea surface sits at 0 m; bathymetry is not terrain
            facts["sea_vertex_count"] = int(len(at_sea))
        centre_h = float(dataclasses.replace(grid, heights_m=h.reshape(grid.heights_m.shape)).height_at(0.0, 0.0))
        frame = SceneFrame(spec.latitude, spec.longitude, centre_h, spec.radius_m)
        grid.heights_m = np.asarray(frame.to_local(lon, lat, h)[2]).reshape(grid.heights_m.shape)
        facts["dem_height_range_m"] = [round(float(h.min()), 3), round(float(h.max()), 3)]
    return frame, grid, polygons, sea, facts


def _ground_mesh(spec: SceneSpec, frame: SceneFrame, grid: Grid, polygons, sea, footprints) -> ground.GroundMesh:
    """The full grid, or the error-bounded ground cut along class borders and ``footprints``."""
    if spec.terrain_tolerance_m is None:
        return ground.full_grid(grid, polygons)

    def sea_z(east, north):  # 0 m above sea level: on elevation terrain it follows the Earth's curve
        if spec.terrain == "flat":
            return np.zeros(len(east))
        lon, lat, _ = frame.to_geographic(east, north)
        return np.asarray(frame.to_local(lon, lat, np.zeros(len(east)))[2])

    return ground.error_bounded(grid, spec.terrain_tolerance_m, polygons, sea, footprints, sea_z, square(spec.radius_m))


def _buildings(spec: SceneSpec, records, frame: SceneFrame, grid: Grid | None):
    """Wall and roof meshes, one GeoJSON feature per exported building, the counts, and the grounded footprints.

    Over the error-bounded terrain the ground under grounded footprints is cut out, so their
    buried bottom caps are left out too: the walls reach below the ground all round.
    """
    region = square(spec.radius_m)
    counts: collections.Counter = collections.Counter()
    kept = []
    for record in records:
        local = to_local(record.footprint, frame)
        if not local.intersects(region):
            continue
        kind = "part" if record.is_part else "building"
        counts[f"input_{kind}_count"] += 1
        if not local.within(region.buffer(BOUNDARY_TOLERANCE_M)):  # on the boundary counts as inside
            counts[f"boundary_excluded_{kind}_count"] += 1
            continue
        kept.append((record, local))
    part_points = np.array([local.representative_point().coords[0] for r, local in kept if r.is_part]).reshape(-1, 2)
    walls, roofs, features, grounded = [], [], [], []
    cut_ground = grid is not None and spec.terrain_tolerance_m is not None
    wall_faces = roof_faces = 0
    for record, local in kept:
        if not record.is_part and shapely.contains_xy(local, part_points[:, 0], part_points[:, 1]).any():
            counts["outline_replaced_by_parts_count"] += 1
            continue
        polygons, changed = repair(local)
        if not polygons:
            counts["dropped_invalid_footprint_count"] += 1
            continue
        counts["repaired_footprint_count"] += int(changed)
        heights = bld.resolve_heights(record, spec.storey_height_m)
        counts[f"height_from_{heights.height_source}_count"] += 1
        outline = shapely.MultiPolygon(polygons)
        if grid is None:
            ground_z = lowest_z = 0.0
        else:
            boundary = shapely.get_coordinates(shapely.segmentize(outline.boundary, grid.spacing_m / 2))
            ground_z = float(grid.height_at(boundary[:, 0], boundary[:, 1]).min())
            near = grid.vertex_mask_near(outline, grid.spacing_m * 1.5)
            lowest_z = float(min(grid.heights_m.ravel()[near].min(initial=ground_z), ground_z))
        top_z = ground_z + heights.height_m
        embed = bld.EMBED_M + (spec.terrain_tolerance_m or 0.0) if grid else 0.0  # the mesh may sit that much lower
        base_z = ground_z + heights.min_height_m if heights.min_height_m > 0 else lowest_z - embed
        if top_z <= base_z + 0.01:
            counts["dropped_height_not_above_base_count"] += 1
            continue
        on_ground = heights.min_height_m == 0
        prisms = [bld.extrude(p, base_z, top_z, bottom=not (cut_ground and on_ground)) for p in polygons]
        if cut_ground and on_ground:
            grounded.extend(polygons)
        wall = Mesh.concat([Mesh(m.vertices, m.faces[~roof]) for m, roof in prisms])
        roof = Mesh.concat([Mesh(m.vertices, m.faces[roof]) for m, roof in prisms])
        walls.append(wall)
        roofs.append(roof)
        counts[f"exported_{'part' if record.is_part else 'building'}_count"] += 1
        lon_lat = shapely.transform(outline, lambda xy: np.column_stack(frame.to_geographic(xy[:, 0], xy[:, 1])[:2]))
        features.append({
            "type": "Feature",
            "geometry": shapely.geometry.mapping(shapely.set_precision(lon_lat, 1e-9)),
            "properties": {
                "id": record.id, "is_part": record.is_part, "height_m": heights.height_m,
                "height_source": heights.height_source, "min_height_m": heights.min_height_m,
                "ground_z_m": round(ground_z, 4), "base_z_m": round(base_z, 4), "top_z_m": round(top_z, 4),
                "wall_faces": [wall_faces, wall_faces + len(wall.faces)],
                "roof_faces": [roof_faces, roof_faces + len(roof.faces)],
            },
        })
        wall_faces += len(wall.faces)
        roof_faces += len(roof.faces)
    footprints = shapely.union_all(grounded, grid_size=GRID_M).intersection(region) if grounded else shapely.Polygon()
    return Mesh.concat(walls), Mesh.concat(roofs), features, counts, footprints


def _submesh(vertices: np.ndarray, faces: np.ndarray) -> Mesh:
    """``faces`` with only the vertices they use."""
    used, compact = np.unique(faces, return_inverse=True)
    return Mesh(vertices[used], compact.reshape(-1, 3))


def _software_versions() -> dict:
    import osmium.version
    import pyarrow
    import pyproj
    import rasterio

    return {
        "owrt": owrt.__version__, "compiler": owrt.COMPILER_VERSION, "python": platform.python_version(),
        "numpy": np.__version__, "shapely": shapely.__version__, "geos": shapely.geos_version_string,
        "pyproj": pyproj.__version__, "proj": pyproj.proj_version_str, "pyosmium": osmium.version.pyosmium_release,
        "pyarrow": pyarrow.__version__, "rasterio": rasterio.__version__, "gdal": rasterio.__gdal_version__,
    }


def _build(spec: SceneSpec, out: Path, stage: Progress, timings: dict[str, float], network, fetcher) -> SceneSpec:
    """Write the scene into ``out``; returns the spec of the data actually used (after any fallback)."""
    start = time.perf_counter()

    def lap(name: str) -> None:
        nonlocal start
        now = time.perf_counter()
        timings[name] = now - start
        start = now

    stage("sources", "reading buildings, surfaces and elevation")
    frame0 = SceneFrame(spec.latitude, spec.longitude, 0.0, spec.radius_m)
    bounds = frame0.lonlat_bounds(margin_m=max(50.0, 3 * spec.terrain_resolution_m))
    if bounds[2] - bounds[0] > 180 and (spec.terrain == "elevation" or spec.buildings != "none" or spec.surfaces != "none"):
        raise InvalidSpecError("longitude", "a scene that crosses the antimeridian can only be compiled "
                               "without source data (buildings and surfaces 'none', terrain 'flat' or 'none')")
    building_source, surface_source, dem, fallbacks = _read_sources(spec, bounds, network, fetcher)
    spec = dataclasses.replace(spec, source_ids={**spec.source_ids, **fallbacks})
    lap("sources")

    stage("terrain", f"{spec.terrain} terrain at {spec.terrain_resolution_m:g} m and ground classes")
    if spec.terrain == "none":
        frame, grid, ground_facts = frame0, None, {}
    else:
        frame, grid, polygons, sea, ground_facts = _terrain(spec, surface_source, dem)
    lap("terrain")

    stage("buildings", f"{len(building_source.buildings)} footprints from {building_source.provenance['provider']}")
    wall, roof, features, counts, footprints = _buildings(spec, building_source.buildings, frame, grid)
    lap("buildings")

    surface = None
    if grid is not None:
        stage("ground", "full grid" if spec.terrain_tolerance_m is None else
              f"error-bounded at {spec.terrain_tolerance_m:g} m, cut along class borders and footprints")
        surface = _ground_mesh(spec, frame, grid, polygons, sea, footprints)
        lap("ground")

    stage("write", "meshes, scene.xml and provenance")
    (out / "meshes").mkdir()
    (out / "terrain").mkdir()
    objects: dict[str, dict] = {}

    def add(name: str, surface: str, mesh: Mesh) -> None:
        if len(mesh.faces):
            write_ply(out / "meshes" / f"{name}.ply", mesh)
            stage("write", f"meshes/{name}.ply: {len(mesh.faces)} triangles")
            objects[name] = {
                "file": f"meshes/{name}.ply", "material": material_for(spec.material_profile, surface),
                "triangles": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
            }

    if surface is not None:
        for code, name in enumerate(GROUND_CLASSES):
            add(f"terrain-{name}", name, _submesh(surface.vertices, surface.faces[(surface.codes == code) & ~surface.under_buildings]))
        if surface.under_buildings.any():
            write_ply(out / "terrain" / UNDER_BUILDINGS, _submesh(surface.vertices, surface.faces[surface.under_buildings]))
    add("buildings-wall", "wall", wall)
    add("buildings-roof", "roof", roof)
    (out / "scene.xml").write_text(scene_xml(objects), encoding="utf-8")

    warnings = _warnings(counts, ground_facts, dem, building_source)
    building_prov = building_source.provenance
    info = {
        "owrt_version": owrt.__version__,
        "key": spec.key,
        "spec": spec.canonical(),
        "center": {"latitude": spec.latitude, "longitude": spec.longitude, "height_m": frame.height_m},
        "radius_m": spec.radius_m,
        "terrain": spec.terrain,
        "material_profile": spec.material_profile,
        "objects": objects,
        "provenance": {
            "building_provider": building_prov["provider"],
            "building_release": building_prov.get("release"),
            "exported_building_count": counts["exported_building_count"],
            "exported_part_count": counts["exported_part_count"],
            "boundary_excluded_building_count": counts["boundary_excluded_building_count"],
            "counts": dict(sorted(counts.items())),
            "warnings": warnings,
        },
    }
    write_json(out / "scene_info.json", info)
    terrain_info = {
        "terrain": spec.terrain,
        "terrain_resolution_m": spec.terrain_resolution_m,
        "grid": None if grid is None else {"cells": grid.cells, "spacing_m": grid.spacing_m},
        "terrain_source": None if dem is None else {
            **dem.provenance, "void_filled_count": dem.void_count,
        },
        "surface_source": {
            "provider": surface_source.provenance["provider"],
            "release": surface_source.provenance.get("release"),
        },
        "class_triangle_counts": None if surface is None else {
            name: objects.get(f"terrain-{name}", {}).get("triangles", 0) for name in GROUND_CLASSES
        },
        "terrain_tolerance_m": spec.terrain_tolerance_m,
        "under_buildings": None if surface is None or not surface.under_buildings.any() else {
            "file": f"terrain/{UNDER_BUILDINGS}", "triangles": int(surface.under_buildings.sum()),
        },
        **ground_facts,
    }
    write_json(out / "terrain" / "scene_info.json", terrain_info)
    sources = {"buildings": building_prov, "surfaces": surface_source.provenance}
    if dem is not None:
        sources["terrain"] = dem.provenance
    write_json(out / "buildings.geojson", {"type": "FeatureCollection", "features": features})
    write_json(out / "provenance.json", {
        "sources": sources,
        "releases": {name: s.get("release") for name, s in sources.items()},
        "licences": sorted({s["licence"] for s in sources.values() if s.get("licence")}),
        "attribution": sorted({s["attribution"] for s in sources.values() if s.get("attribution")}),
        "frame": frame.as_dict(),
        "material_profile": spec.material_profile,
        "materials": {surface: material_for(spec.material_profile, surface)
                      for surface in (*GROUND_CLASSES, "wall", "roof")},
        "assumptions": {
            "storey_height_m": spec.storey_height_m, "building_class_heights_m": bld.CLASS_HEIGHT_M,
            "default_building_height_m": bld.DEFAULT_HEIGHT_M, "wall_embedding_m": bld.EMBED_M,
            "terrain_tolerance_m": spec.terrain_tolerance_m,
            "class_border_simplification_m": None if grid is None or spec.terrain_tolerance_m is None
            else ground.border_simplification_m(grid),
        },
        "software": _software_versions(),
    })
    lap("write")
    return spec


def _warnings(counts, ground_facts, dem, building_source) -> list[str]:
    notes = []
    if not counts["exported_building_count"] and not counts["exported_part_count"]:
        notes.append("no buildings in the scene square")
    for key, text in (
        ("boundary_excluded_building_count", "buildings crossing the square boundary were excluded"),
        ("boundary_excluded_part_count", "building parts crossing the square boundary were excluded"),
        ("repaired_footprint_count", "footprints were repaired (self-intersection, duplicate points, slivers)"),
        ("dropped_invalid_footprint_count", "footprints were unusable after repair and dropped"),
        ("dropped_height_not_above_base_count", "buildings had a height not above their base and were dropped"),
        ("height_from_levels_count", "building heights came from levels x storey height"),
        ("height_from_class_default_count", "building heights came from a class default"),
        ("outline_replaced_by_parts_count", "building outlines were replaced by their parts"),
    ):
        if counts[key]:
            notes.append(f"{counts[key]} {text}")
    for key, value in ground_facts.get("surface_counts", {}).items():
        if key.startswith("road_width_from_") and key != "road_width_from_width" and value:
            notes.append(f"{value} road widths assumed from {key.removeprefix('road_width_from_')}")
    if dem is not None and dem.void_count:
        notes.append(f"{dem.void_count} elevation voids filled from their neighbours")
    if building_source.provenance.get("fallback_reason"):
        notes.append(f"buildings from OpenStreetMap (Overpass): {building_source.provenance['fallback_reason']}")
    return notes
