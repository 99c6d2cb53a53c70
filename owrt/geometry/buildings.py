"""Buildings: heights from the data or documented defaults, and closed extruded prisms."""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from shapely.geometry import Polygon

from owrt.errors import GeometryError
from owrt.geometry.mesh import Mesh
from owrt.sources import BuildingRecord

EMBED_M = 0.5  # walls reach this far below the lowest ground under the footprint
# A roof stands at least this far (one storey; the building's height if it is lower) above the highest
# ground along its outline, so that on a slope the uphill terrain never buries it.
ROOF_MIN_EXPOSED_M = 3.0
DEFAULT_HEIGHT_M = 9.0
CLASS_HEIGHT_M = {  # used when neither height nor levels are given
    "house": 6.0, "detached": 6.0, "semidetached_house": 6.0, "bungalow": 4.0, "terrace": 8.0,
    "garage": 3.0, "garages": 3.0, "shed": 3.0, "hut": 3.0, "carport": 3.0, "roof": 4.0, "kiosk": 3.0,
    "apartments": 15.0, "residential": 12.0, "commercial": 12.0, "office": 15.0, "retail": 8.0,
    "industrial": 8.0, "warehouse": 8.0, "church": 15.0, "cathedral": 25.0, "school": 10.0, "hospital": 15.0,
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
    if not top_z > base_z:
        raise GeometryError(f"top {top_z:.3f} m is not above base {base_z:.3f} m")
    rings = [np.asarray(polygon.exterior.coords)[:-1]] + [np.asarray(r.coords)[:-1] for r in polygon.interiors]
    xy = np.concatenate(rings)
    count = len(xy)
    index = {(x, y): i for i, (x, y) in enumerate(map(tuple, xy))}
    if len(index) != count:
        raise GeometryError("footprint repeats a vertex")
    vertices = np.concatenate([np.column_stack([xy, np.full(count, base_z)]), np.column_stack([xy, np.full(count, top_z)])])
    triangles = shapely.get_parts(shapely.constrained_delaunay_triangles(polygon))
    cap = []
    for triangle in triangles:
        corners = np.asarray(triangle.exterior.coords)[:3]
        try:
            ids = [index[(x, y)] for x, y in map(tuple, corners)]
        except KeyError:
            raise GeometryError("triangulation introduced a vertex") from None
        a, b, c = corners
        if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
            ids = [ids[0], ids[2], ids[1]]
        cap.append(ids)
    cap = np.asarray(cap, dtype=np.int64).reshape(-1, 3)
    walls = []
    offset = 0
    for ring in rings:
        n = len(ring)
        i = offset + np.arange(n)
        j = offset + (np.arange(n) + 1) % n
        walls.append(np.stack([i, j, j + count], 1))
        walls.append(np.stack([i, j + count, i + count], 1))
        offset += n
    faces = np.concatenate([cap + count] + ([cap[:, ::-1]] if bottom else []) + walls)
    roof = np.zeros(len(faces), dtype=bool)
    roof[: len(cap)] = True
    return Mesh(vertices, faces), roof
