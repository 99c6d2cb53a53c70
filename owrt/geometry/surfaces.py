"""Ground classes: water (with the sea behind a coastline), vegetation, pavement, bare ground."""

from __future__ import annotations

import collections

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

from owrt.geometry.footprints import polygon_parts
from owrt.sources import SurfaceRecord

GROUND_CLASSES = ("ground", "vegetation", "pavement", "water")  # codes 0..3; later classes win
LANE_WIDTH_M = 3.25
ROAD_WIDTH_M = {  # carriageway width by OSM/Overture road class where the data has none
    "motorway": 14.0, "trunk": 12.0, "primary": 10.0, "secondary": 9.0, "tertiary": 8.0,
    "unclassified": 6.0, "residential": 6.0, "living_street": 5.0, "service": 4.0, "pedestrian": 5.0,
    "footway": 2.0, "sidewalk": 2.0, "crosswalk": 3.0, "path": 1.5, "cycleway": 2.0, "steps": 2.0,
    "track": 3.0, "bridleway": 2.0, "corridor": 2.0,
    "motorway_link": 7.0, "trunk_link": 7.0, "primary_link": 6.0, "secondary_link": 6.0, "tertiary_link": 6.0,
}
DEFAULT_ROAD_WIDTH_M = 4.0
UNPAVED = {"unpaved", "gravel", "fine_gravel", "dirt", "earth", "ground", "grass", "sand", "mud", "compacted", "woodchips"}


def road_width_m(record: SurfaceRecord) -> tuple[float, str]:
    """Width of a road and where it came from: 'width', 'lanes' or 'class_default'."""
    if record.width_m and record.width_m > 0:
        return record.width_m, "width"
    if record.lanes and record.lanes > 0:
        return record.lanes * LANE_WIDTH_M, "lanes"
    return ROAD_WIDTH_M.get(record.road_class or "", DEFAULT_ROAD_WIDTH_M), "class_default"


def sea_polygon(coastlines: list[BaseGeometry], region: Polygon) -> BaseGeometry:
    """The part of ``region`` to the right of the coastlines (OSM: land lies on the left)."""
    lines = [g for g in (c.intersection(region) for c in coastlines) if not g.is_empty]
    lines = [p for g in lines for p in shapely.get_parts(g) if p.geom_type == "LineString"]
    if not lines:
        return Polygon()
    segments = np.concatenate([
        np.stack([np.asarray(line.coords)[:-1], np.asarray(line.coords)[1:]], 1) for line in lines
    ])
    coast = shapely.MultiLineString(lines)
    faces = shapely.get_parts(shapely.polygonize(shapely.get_parts(shapely.unary_union([region.exterior, coast]))))
    sea = []
    for face in faces:
        oriented = orient(face, 1.0)  # the face lies left of every edge of every ring
        rings = [np.asarray(r.coords) for r in (oriented.exterior, *oriented.interiors)]
        start = np.concatenate([r[:-1] for r in rings])
        end = np.concatenate([r[1:] for r in rings])
        middle = (start + end) / 2
        on_coast = shapely.distance(shapely.points(middle), coast) < 1e-4
        if not on_coast.any():
            continue
        votes = 0.0
        for p, q, m in zip(start[on_coast], end[on_coast], middle[on_coast]):
            a, b = segments[:, 0], segments[:, 1]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", m - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0, 1)
            nearest = np.argmin(np.linalg.norm(a + t[:, None] * ab - m, axis=1))
            votes += np.sign(np.dot(q - p, ab[nearest])) * np.linalg.norm(q - p)
        if votes < 0:  # the face runs against the coastline: it lies on its right, the sea side
            sea.append(face)
    return shapely.unary_union(sea) if sea else Polygon()


def class_polygons(
    records: list[SurfaceRecord], region: Polygon
) -> tuple[dict[str, BaseGeometry], dict, BaseGeometry]:
    """Union per ground class clipped to ``region``, the counts of what was assumed, and the sea."""
    counts: collections.Counter = collections.Counter()
    shapes: dict[str, list[BaseGeometry]] = {"water": [], "vegetation": [], "pavement": []}
    coastlines, seas = [], []
    for record in records:
        if record.kind == "coastline":
            coastlines.append(record.geometry)
        elif record.kind == "sea":
            seas.append(shapely.make_valid(record.geometry))
        elif record.kind == "road":
            if record.road_surface in UNPAVED:
                counts["unpaved_road_count"] += 1  # left as bare ground
                continue
            width, origin = road_width_m(record)
            counts[f"road_width_from_{origin}"] += 1
            shapes["pavement"].append(record.geometry.buffer(width / 2, cap_style="flat"))
        else:
            shapes[record.kind].append(record.geometry)
    sea = _areas(shapely.union_all([sea_polygon(coastlines, region), *seas]).intersection(region))
    counts["coastline_count"] = len(coastlines)
    polygons = {  # make_valid may leave a spike as a line beside the polygon: only areas are ground
        kind: _areas(shapely.unary_union([shapely.make_valid(g) for g in geoms] + ([sea] if kind == "water" else [])).intersection(region))
        for kind, geoms in shapes.items()
    }
    return polygons, {"sea_area_m2": round(sea.area, 1), **dict(sorted(counts.items()))}, sea


def _areas(geometry: BaseGeometry) -> BaseGeometry:
    """The polygonal part of ``geometry`` as one (Multi)Polygon, empty if it has none."""
    parts = polygon_parts(geometry)
    return shapely.union_all(parts) if parts else Polygon()


def classify(east: np.ndarray, north: np.ndarray, polygons: dict[str, BaseGeometry]) -> np.ndarray:
    """Class code (index into ``GROUND_CLASSES``) of each point; water > pavement > vegetation."""
    codes = np.zeros(len(east), dtype=np.int8)
    for code, kind in enumerate(GROUND_CLASSES[1:], start=1):
        geometry = polygons.get(kind)
        if geometry is not None and not geometry.is_empty:
            shapely.prepare(geometry)
            codes[shapely.contains_xy(geometry, east, north)] = code
    return codes
