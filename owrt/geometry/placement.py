"""Building placement: footprints in the square, standing on the terrain grid, as wall and roof meshes."""

from __future__ import annotations

import collections
import dataclasses

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from owrt.frame import SceneFrame
from owrt.geometry import buildings as bld
from owrt.geometry.footprints import GRID_M, repair, square, to_local
from owrt.geometry.grid import Grid
from owrt.geometry.mesh import Mesh
from owrt.materials import building_material, material_for
from owrt.sources import BuildingRecord

BOUNDARY_TOLERANCE_M = 0.01


@dataclasses.dataclass
class PlacedBuildings:
    """Scene objects (name -> (radio material, mesh)), one GeoJSON feature per exported building, counts, grounded footprints."""

    objects: dict[str, tuple[str, Mesh]]
    features: list[dict]
    counts: collections.Counter
    footprints: BaseGeometry


def place_buildings(
    records: list[BuildingRecord], frame: SceneFrame, grid: Grid | None, radius_m: float,
    storey_height_m: float, terrain_tolerance_m: float | None, material_profile: str,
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
    defaults = {surface: material_for(material_profile, surface) for surface in ("wall", "roof")}
    meshes: dict[str, list[Mesh]] = {f"buildings-{surface}": [] for surface in defaults}  # default objects first
    materials = {f"buildings-{surface}": material for surface, material in defaults.items()}
    faces_in = collections.Counter()  # faces written so far to each object
    features, grounded = [], []
    cut_ground = grid is not None and terrain_tolerance_m is not None
    for record, local in kept:
        if not record.is_part and shapely.contains_xy(local, part_points[:, 0], part_points[:, 1]).any():
            counts["outline_replaced_by_parts_count"] += 1
            continue
        polygons, changed = repair(local)
        if not polygons:
            counts["dropped_invalid_footprint_count"] += 1
            continue
        counts["repaired_footprint_count"] += int(changed)
        heights = bld.resolve_heights(record, storey_height_m)
        counts[f"height_from_{heights.height_source}_count"] += 1
        outline = shapely.MultiPolygon(polygons)
        if grid is None:
            ground_z = uphill_z = lowest_z = 0.0
        else:
            boundary = shapely.get_coordinates(shapely.segmentize(outline.boundary, grid.spacing_m / 2))
            along = grid.height_at(boundary[:, 0], boundary[:, 1])
            ground_z, uphill_z = float(along.min()), float(along.max())
            lowest_z = min(grid.lowest_near(outline, grid.spacing_m * 1.5), ground_z)
        top_z = bld.roof_z(ground_z, uphill_z, heights.height_m)
        embed = bld.EMBED_M + (terrain_tolerance_m or 0.0) if grid else 0.0  # the mesh may sit that much lower
        base_z = ground_z + heights.min_height_m if heights.min_height_m > 0 else lowest_z - embed
        if top_z <= base_z + 0.01:
            counts["dropped_height_not_above_base_count"] += 1
            continue
        raise_m = top_z - (ground_z + heights.height_m)
        counts["roof_raised_above_uphill_ground_count"] += int(raise_m > 0)
        on_ground = heights.min_height_m == 0
        prisms = [bld.extrude(p, base_z, top_z, bottom=not (cut_ground and on_ground)) for p in polygons]
        if cut_ground and on_ground:
            grounded.extend(polygons)
        parts = {"wall": Mesh.concat([Mesh(m.vertices, m.faces[~roof]) for m, roof in prisms]),
                 "roof": Mesh.concat([Mesh(m.vertices, m.faces[roof]) for m, roof in prisms])}
        placed = {}
        for surface, value in (("wall", getattr(record, "facade_material", None)),
                               ("roof", getattr(record, "roof_material", None))):
            material, named = building_material(material_profile, surface, value)
            if value:
                counts[f"{surface}_material_{named.removeprefix('itu_') if named else 'unknown'}_count"] += 1
            suffix = "" if material == defaults[surface] else f"-{material.removeprefix('itu_')}"
            name = f"buildings-{surface}{suffix}"
            materials[name] = material
            meshes.setdefault(name, []).append(parts[surface])
            placed[f"{surface}_object"], placed[f"{surface}_material"] = name, material
            placed[f"{surface}_faces"] = [faces_in[name], faces_in[name] + len(parts[surface].faces)]
            faces_in[name] += len(parts[surface].faces)
        counts[f"exported_{'part' if record.is_part else 'building'}_count"] += 1
        lon_lat = shapely.transform(outline, lambda xy: np.column_stack(frame.to_geographic(xy[:, 0], xy[:, 1])[:2]))
        features.append({
            "type": "Feature",
            "geometry": shapely.geometry.mapping(shapely.set_precision(lon_lat, 1e-9)),
            "properties": {
                "id": record.id, "is_part": record.is_part, "height_m": heights.height_m,
                "height_source": heights.height_source, "min_height_m": heights.min_height_m,
                "ground_z_m": round(ground_z, 4), "uphill_ground_z_m": round(uphill_z, 4),
                "base_z_m": round(base_z, 4), "top_z_m": round(top_z, 4), "roof_raise_m": round(raise_m, 4),
                **placed,
            },
        })
    footprints = shapely.union_all(grounded, grid_size=GRID_M).intersection(region) if grounded else shapely.Polygon()
    objects = {name: (materials[name], Mesh.concat(parts)) for name, parts in meshes.items()}
    return PlacedBuildings(objects, features, counts, footprints)
