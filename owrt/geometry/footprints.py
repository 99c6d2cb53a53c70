"""Footprints: lon/lat to the scene frame, repair, and their place relative to the square."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from owrt.frame import SceneFrame

GRID_M = 0.001  # coordinates snap to 1 mm
MIN_AREA_M2 = 1.0
MIN_WIDTH_M = 0.5


def to_local(geometry: BaseGeometry, frame: SceneFrame) -> BaseGeometry:
    """The same geometry with (lon, lat) replaced by (east, north) in metres."""

    def project(coords):
        east, north, _ = frame.to_local(coords[:, 0], coords[:, 1])
        return np.column_stack([east, north])

    return shapely.transform(geometry, project)


def repair(geometry: BaseGeometry) -> tuple[list[Polygon], bool]:
    """Valid, counter-clockwise polygons (holes clockwise) and whether anything changed: see :func:`repair_all`."""
    [polygons], changed = repair_all([geometry])
    return polygons, bool(changed[0])


def repair_all(geometries) -> tuple[list[list[Polygon]], np.ndarray]:
    """Per geometry, valid counter-clockwise polygons (holes clockwise); and whether anything had to change.

    Self-intersections are resolved with ``make_valid``, duplicate points removed, and parts
    smaller than ``MIN_AREA_M2`` or thinner than ``MIN_WIDTH_M`` (slivers) dropped.
    """
    geometries = np.asarray(geometries, dtype=object)
    changed = ~shapely.is_valid(geometries)
    fixed = geometries.copy()
    fixed[changed] = shapely.make_valid(geometries[changed])
    snapped = shapely.remove_repeated_points(shapely.set_precision(fixed, GRID_M), GRID_M)
    invalid = ~shapely.is_valid(snapped)
    snapped[invalid] = shapely.make_valid(snapped[invalid])
    parts = [polygon_parts(g) for g in snapped]
    owner = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    polygons = np.array([p for ps in parts for p in ps], dtype=object)
    thick = ~shapely.is_empty(shapely.buffer(polygons, -MIN_WIDTH_M / 2, quad_segs=16))
    keep = (shapely.area(polygons) >= MIN_AREA_M2) & thick
    kept = shapely.orient_polygons(polygons[keep])
    count = len(geometries)
    coordinates = np.bincount(owner[keep], shapely.get_num_coordinates(kept), count)
    changed |= invalid | (np.bincount(owner[keep], minlength=count) != np.bincount(owner, minlength=count))
    changed |= coordinates != shapely.get_num_coordinates(geometries)
    starts = np.searchsorted(owner[keep], np.arange(count + 1))
    return [list(kept[a:b]) for a, b in zip(starts[:-1], starts[1:])], changed


def polygon_parts(geometry: BaseGeometry) -> list[Polygon]:
    """The polygons inside any nesting of multi-geometries and collections (lines and points dropped)."""
    if isinstance(geometry, Polygon):
        return [geometry]
    if isinstance(geometry, (MultiPolygon, shapely.GeometryCollection)):
        return [p for part in geometry.geoms for p in polygon_parts(part)]
    return []


def square(radius_m: float) -> Polygon:
    """The scene region in the frame."""
    return shapely.box(-radius_m, -radius_m, radius_m, radius_m)
