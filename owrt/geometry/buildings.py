"""Buildings: heights from the data or documented defaults, and closed extruded prisms."""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from shapely.geometry import Polygon

from owrt.errors import GeometryError
from owrt.geometry.mesh import Mesh
from owrt.records import BuildingRecord

EMBED_M = 0.5  # walls reach this far below the lowest ground under the footprint
# A roof stands at least this far (one storey; the building's height if it is lower) above the highest
# ground along its outline, so that on a slope the uphill terrain never buries it.
ROOF_MIN_EXPOSED_M = 3.0
DEFAULT_HEIGHT_M = 9.0
CLASS_HEIGHT_M = {  # used when neither height nor levels are given
    "house": 6.0,
    "detached": 6.0,
    "semidetached_house": 6.0,
    "bungalow": 4.0,
    "terrace": 8.0,
    "garage": 3.0,
    "garages": 3.0,
    "shed": 3.0,
    "hut": 3.0,
    "carport": 3.0,
    "roof": 4.0,
    "kiosk": 3.0,
    "apartments": 15.0,
    "residential": 12.0,
    "commercial": 12.0,
    "office": 15.0,
    "retail": 8.0,
    "industrial": 8.0,
    "warehouse": 8.0,
    "church": 15.0,
    "cathedral": 25.0,
    "school": 10.0,
    "hospital": 15.0,
}


@dataclasses.dataclass
class Heights:
    """Top and base above the reference ground, and where each came from."""

    height_m: float
    min_height_m: float
    height_source: str
    min_height_source: str


def resolve_heights(record: BuildingRecord, storey_height_m: float) -> Heights:
    """Height from ``height``, else levels x ``storey_height_m``, else a class default."""
    if record.height_m is not None and record.height_m > 0:
        height, source = float(record.height_m), "height"
    elif record.levels is not None and record.levels > 0:
        height, source = float(record.levels) * storey_height_m, "levels"
    else:
        height, source = CLASS_HEIGHT_M.get(record.building_class or "", DEFAULT_HEIGHT_M), "class_default"
    if record.min_height_m is not None and record.min_height_m > 0:
        base, base_source = float(record.min_height_m), "min_height"
    elif record.min_level is not None and record.min_level > 0:
        base, base_source = float(record.min_level) * storey_height_m, "min_level"
    else:
        base, base_source = 0.0, "ground"
    return Heights(height, base, source, base_source)


def roof_z(ground_z_m: float, uphill_z_m: float, height_m: float) -> float:
    """The roof: ``height_m`` above the lowest outline ground, raised where the uphill ground needs it.

    Heights are measured from the lowest ground (OSM Simple 3D Buildings), so that rule stands
    unless it leaves less than ``ROOF_MIN_EXPOSED_M`` (or ``height_m``) above ``uphill_z_m``.
    """
    return max(ground_z_m + height_m, uphill_z_m + min(height_m, ROOF_MIN_EXPOSED_M))


def extrude(polygon: Polygon, base_z: float, top_z: float, bottom: bool = True) -> tuple[Mesh, np.ndarray]:
    """A closed, outward-facing prism over ``polygon`` (CCW exterior, CW holes); open below without ``bottom``.

    Returns the mesh and a boolean per face that is True for the roof (the top cap).
    """
    mesh, roof, _, _ = extrude_all([polygon], [base_z], [top_z], [bottom])
    return mesh, roof


def extrude_all(polygons, base_z, top_z, bottom) -> tuple[Mesh, np.ndarray, np.ndarray, np.ndarray]:
    """The prisms of :func:`extrude` over ``polygons`` (a base, top and bottom flag each), one after another.

    Each prism has its outline at the base, then at the top, and the faces roof, bottom, walls.
    Returns the mesh, the roof flag of each face, and the polygon of each face and of each vertex.
    """
    polygons = np.asarray(polygons, dtype=object)
    base_z, top_z, bottom = np.asarray(base_z, float), np.asarray(top_z, float), np.asarray(bottom, bool)
    if not (top_z > base_z).all():
        k = np.flatnonzero(~(top_z > base_z))[0]
        raise GeometryError(f"top {top_z[k]:.3f} m is not above base {base_z[k]:.3f} m")
    rings, ring_polygon = shapely.get_rings(polygons, return_index=True)
    xy, ring = shapely.get_coordinates(rings, return_index=True)
    closing = np.diff(ring, append=len(rings)) != 0  # each ring's last point repeats its first
    xy, ring = xy[~closing], ring[~closing]
    owner = ring_polygon[ring]
    count = np.bincount(owner, minlength=len(polygons))
    low = np.arange(len(xy)) + (np.cumsum(count) - count)[owner]  # each prism: its outline at the base, then the top
    high = low + count[owner]
    vertices = np.empty((2 * len(xy), 3))
    vertices[low] = np.column_stack([xy, base_z[owner]])
    vertices[high] = np.column_stack([xy, top_z[owner]])
    triangles, cap_polygon = shapely.get_parts(shapely.constrained_delaunay_triangles(polygons), return_index=True)
    corners = shapely.get_coordinates(triangles).reshape(-1, 4, 2)[:, :3]
    cap = _vertex_of(xy, owner, corners.reshape(-1, 2), np.repeat(cap_polygon, 3)).reshape(-1, 3)
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    clockwise = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]) < 0
    cap[clockwise] = cap[clockwise][:, [0, 2, 1]]
    last, first = np.diff(ring, append=len(rings)) != 0, np.diff(ring, prepend=-1) != 0
    i = np.arange(len(xy))
    j = np.where(last, np.flatnonzero(first)[np.cumsum(first) - 1], i + 1)  # the next vertex along the ring
    under = bottom[cap_polygon]
    faces = np.concatenate(
        [
            high[cap],
            low[cap[under, ::-1]],
            np.column_stack([low[i], low[j], high[j]]),
            np.column_stack([low[i], high[j], high[i]]),
        ]
    )
    polygon = np.concatenate([cap_polygon, cap_polygon[under], owner, owner])
    kind = np.repeat([0, 1, 2, 2], [len(cap), under.sum(), len(xy), len(xy)])
    wall = np.concatenate(
        [np.zeros(len(cap) + under.sum(), int), 2 * ring, 2 * ring + 1]
    )  # each ring's walls in two runs
    order = np.lexsort((wall, kind, polygon))
    vertex_polygon = np.repeat(np.arange(len(polygons)), 2 * count)
    return Mesh(vertices, faces[order]), kind[order] == 0, polygon[order], vertex_polygon


def _vertex_of(xy: np.ndarray, owner: np.ndarray, points: np.ndarray, point_owner: np.ndarray) -> np.ndarray:
    """For each of ``points``, the index of the vertex in ``xy`` of the same polygon (``owner``) at the same place."""
    polygon, coordinates = np.concatenate([owner, point_owner]), np.concatenate([xy, points])
    is_point = np.arange(len(polygon)) >= len(xy)
    order = np.lexsort((is_point, coordinates[:, 1], coordinates[:, 0], polygon))  # vertices first among equals
    p, q = polygon[order], coordinates[order]
    new = np.ones(len(order), bool)
    new[1:] = (p[1:] != p[:-1]) | (q[1:] != q[:-1]).any(axis=1)
    same = np.empty(len(order), np.int64)
    same[order] = order[new][np.cumsum(new) - 1]  # the first of its equals
    if (same[: len(xy)] != np.arange(len(xy))).any():
        raise GeometryError("footprint repeats a vertex")
    if (same[len(xy) :] >= len(xy)).any():
        raise GeometryError("triangulation introduced a vertex")
    return same[len(xy) :]
