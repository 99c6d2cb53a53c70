"""Building placement: footprints in the square, standing on the terrain grid, as wall and roof meshes."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from owrt.frame import SceneFrame
from owrt.geometry import buildings as bld
from owrt.geometry.footprints import GRID_M, polygon_parts, repair_all, square, to_local
from owrt.geometry.grid import Grid
from owrt.geometry.mesh import Mesh
from owrt.materials import building_material, material_for
from owrt.records import BuildingRecord

BOUNDARY_TOLERANCE_M = 0.01


@dataclasses.dataclass
class PlacedBuildings:
    """Scene objects (name -> (radio material, mesh)), a GeoJSON feature per exported building, counts and
    grounded footprints."""

    objects: dict[str, tuple[str, Mesh]]
    features: list[dict]
    counts: collections.Counter
    footprints: BaseGeometry


def place_buildings(
    records: list[BuildingRecord],
    frame: SceneFrame,
    grid: Grid | None,
    radius_m: float,
    storey_height_m: float,
    terrain_tolerance_m: float | None,
    material_profile: str,
) -> PlacedBuildings:
    """Extrude the buildings inside the square onto ``grid`` (None: no terrain, ground at z = 0).

    Over the error-bounded terrain (``terrain_tolerance_m`` set) the ground under grounded
    footprints is cut out, so their buried bottom caps are left out too: the walls reach below
    the ground all round. Roofs follow :func:`owrt.geometry.buildings.roof_z`. Walls and roofs
    whose material from the data differs from the profile's default go into their own objects,
    ``buildings-wall-<type>`` / ``buildings-roof-<type>`` (e.g. ``buildings-wall-glass``).
    """
    region = square(radius_m)
    counts: collections.Counter = collections.Counter()
    kept = _in_square(records, frame, region, counts)
    repaired, changed = repair_all([footprint for _, footprint in kept])
    if not all(repaired):
        counts["dropped_invalid_footprint_count"] += sum(not polygons for polygons in repaired)
    kept = [(record, polygons, change) for (record, _), polygons, change in zip(kept, repaired, changed) if polygons]
    parts = np.array([p for _, polygons, _ in kept for p in polygons], dtype=object)
    outlines = shapely.multipolygons(parts, indices=np.repeat(np.arange(len(kept)), [len(p) for _, p, _ in kept]))
    embed = bld.EMBED_M + (terrain_tolerance_m or 0.0) if grid else 0.0  # the mesh may sit that much lower
    cut_ground = grid is not None and terrain_tolerance_m is not None
    placed, prisms = [], []  # (record, outline, heights, z properties); (polygon, base, top, grounded, building)
    for (record, polygons, change), outline, *along in zip(kept, outlines, *_ground_under(outlines, grid)):
        counts["repaired_footprint_count"] += int(change)
        heights = bld.resolve_heights(record, storey_height_m)
        counts[f"height_from_{heights.height_source}_count"] += 1
        ground_z, uphill_z, lowest_z = map(float, along)
        top_z = bld.roof_z(ground_z, uphill_z, heights.height_m)
        base_z = ground_z + heights.min_height_m if heights.min_height_m > 0 else lowest_z - embed
        if top_z <= base_z + 0.01:
            counts["dropped_height_not_above_base_count"] += 1
            continue
        raise_m = top_z - (ground_z + heights.height_m)
        counts["roof_raised_above_uphill_ground_count"] += int(raise_m > 0)
        prisms += [(p, base_z, top_z, cut_ground and heights.min_height_m == 0, len(placed)) for p in polygons]
        placed.append(
            (
                record,
                outline,
                heights,
                {
                    "ground_z_m": round(ground_z, 4),
                    "uphill_ground_z_m": round(uphill_z, 4),
                    "base_z_m": round(base_z, 4),
                    "top_z_m": round(top_z, 4),
                    "roof_raise_m": round(raise_m, 4),
                },
            )
        )
    polygons, base_z, top_z, grounded, building = np.array(prisms, dtype=object).reshape(-1, 5).T
    grounded, building = grounded.astype(bool), building.astype(int)
    mesh, roof, face_polygon, vertex_polygon = bld.extrude_all(polygons, base_z, top_z, ~grounded)
    face_building = building[face_polygon]
    face_counts = {
        "wall": np.bincount(face_building[~roof], minlength=len(placed)),
        "roof": np.bincount(face_building[roof], minlength=len(placed)),
    }

    defaults = {surface: material_for(material_profile, surface) for surface in ("wall", "roof")}
    materials = {f"buildings-{surface}": material for surface, material in defaults.items()}  # default objects first
    object_of = {"wall": [], "roof": []}  # each building's object for its walls and its roof
    faces_in = collections.Counter()  # faces written so far to each object
    features = []
    for k, (record, _, heights, z_m) in enumerate(placed):
        placed_in = {}
        for surface, value in (
            ("wall", getattr(record, "facade_material", None)),
            ("roof", getattr(record, "roof_material", None)),
        ):
            material, named = building_material(material_profile, surface, value)
            if value:
                counts[f"{surface}_material_{named.removeprefix('itu_') if named else 'unknown'}_count"] += 1
            suffix = "" if material == defaults[surface] else f"-{material.removeprefix('itu_')}"
            name = f"buildings-{surface}{suffix}"
            materials[name] = material
            object_of[surface].append(name)
            faces = int(face_counts[surface][k])
            placed_in[f"{surface}_object"], placed_in[f"{surface}_material"] = name, material
            placed_in[f"{surface}_faces"] = [faces_in[name], faces_in[name] + faces]
            faces_in[name] += faces
        counts[f"exported_{'part' if record.is_part else 'building'}_count"] += 1
        features.append(
            {
                "type": "Feature",
                "geometry": None,  # set below, for all buildings at once
                "properties": {
                    "id": record.id,
                    "is_part": record.is_part,
                    "height_m": heights.height_m,
                    "height_source": heights.height_source,
                    "min_height_m": heights.min_height_m,
                    **z_m,
                    **placed_in,
                },
            }
        )
    lon_lat = shapely.transform(
        np.array([outline for _, outline, _, _ in placed], dtype=object),
        lambda xy: np.column_stack(frame.to_geographic(xy[:, 0], xy[:, 1])[:2]),
    )
    for feature, geometry in zip(features, shapely.set_precision(lon_lat, 1e-9)):
        feature["geometry"] = shapely.geometry.mapping(geometry)

    number = {name: i for i, name in enumerate(materials)}
    wall, top = (np.array([number[name] for name in object_of[surface]], int) for surface in ("wall", "roof"))
    face_object = np.where(roof, top[face_building], wall[face_building])
    objects = {
        name: (material, _faces_of(mesh, face_object == i, face_polygon, vertex_polygon, len(polygons)))
        for i, (name, material) in enumerate(materials.items())
    }
    return PlacedBuildings(objects, features, counts, _footprints(polygons[grounded], region))


def _in_square(records: list[BuildingRecord], frame: SceneFrame, region, counts: collections.Counter) -> list:
    """(record, footprint in the frame) of the buildings inside ``region``, but for outlines whose parts are there.

    Counts the inputs that meet the region, those excluded for crossing its boundary and the
    outlines replaced by their parts.
    """
    local = to_local(np.array([r.footprint for r in records], dtype=object), frame)
    touching = np.flatnonzero(shapely.intersects(local, region))
    within = shapely.within(local[touching], region.buffer(BOUNDARY_TOLERANCE_M))  # on the boundary counts as inside
    kept = []
    for i, inside in zip(touching, within):
        kind = "part" if records[i].is_part else "building"
        counts[f"input_{kind}_count"] += 1
        if not inside:
            counts[f"boundary_excluded_{kind}_count"] += 1
            continue
        kept.append((records[i], local[i]))
    outline = np.array([not record.is_part for record, _ in kept], bool)
    footprints = np.array([footprint for _, footprint in kept], dtype=object)
    points = shapely.point_on_surface(footprints[~outline])
    near, part = shapely.STRtree(points).query(footprints[outline])  # bounding boxes that meet
    hit = shapely.contains_xy(footprints[outline][near], *shapely.get_coordinates(points[part]).T)
    replaced = np.zeros(len(kept), bool)
    replaced[np.flatnonzero(outline)[near[hit]]] = True
    if replaced.any():
        counts["outline_replaced_by_parts_count"] += int(replaced.sum())
    return [k for k, gone in zip(kept, replaced) if not gone]


def _ground_under(outlines: np.ndarray, grid: Grid | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per outline: the lowest and highest ground along it, and the lowest of that and the grid vertices near it.

    All zeros without ``grid``.
    """
    if grid is None:
        return (np.zeros(len(outlines)),) * 3
    boundary = shapely.segmentize(shapely.boundary(outlines), grid.spacing_m / 2)
    coordinates, index = shapely.get_coordinates(boundary, return_index=True)
    along = grid.height_at(coordinates[:, 0], coordinates[:, 1])
    ground, uphill = np.full(len(outlines), np.inf), np.full(len(outlines), -np.inf)
    np.minimum.at(ground, index, along)
    np.maximum.at(uphill, index, along)
    return ground, uphill, grid.lowest_near(outlines, grid.spacing_m * 1.5, ground)


def _faces_of(mesh: Mesh, chosen: np.ndarray, face_polygon: np.ndarray, vertex_polygon: np.ndarray, count: int) -> Mesh:
    """The ``chosen`` faces of ``mesh`` with all the vertices of each of its ``count`` polygons that has one of them."""
    used = np.zeros(count, bool)
    used[face_polygon[chosen]] = True
    keep = used[vertex_polygon]
    return Mesh(mesh.vertices[keep], (np.cumsum(keep) - 1)[mesh.faces[chosen]])


def _footprints(polygons: np.ndarray, region) -> BaseGeometry:
    """The union of ``polygons`` on the 1 mm grid, within ``region``.

    Snapped to the grid, polygons over 2 mm apart cannot meet, so only the groups of polygons
    nearer than that to each other are unioned, each on its own, and the others kept as they are.
    """
    near, other = shapely.STRtree(polygons).query(polygons, predicate="dwithin", distance=2 * GRID_M)
    group = np.arange(len(polygons))
    while True:  # each polygon's group: the lowest index it is linked to
        lowest = group.copy()
        np.minimum.at(lowest, near, group[other])
        lowest = lowest[lowest]
        if np.array_equal(lowest, group):
            break
        group = lowest
    alone = np.bincount(group, minlength=len(polygons))[group] == 1
    linked = np.flatnonzero(~alone)
    linked = linked[np.argsort(group[linked], kind="stable")]
    groups = np.split(linked, np.flatnonzero(np.diff(group[linked])) + 1) if linked.size else []
    merged = [shapely.get_parts(shapely.union_all(polygons[g], grid_size=GRID_M)) for g in groups]
    parts = np.concatenate([polygons[alone], *merged])
    crossing = ~shapely.within(parts, region)
    parts[crossing] = shapely.intersection(parts[crossing], region)
    return shapely.MultiPolygon([p for part in parts for p in polygon_parts(part)])
