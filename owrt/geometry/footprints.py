"""Footprints: lon/lat to the scene frame, repair, and their place relative to the square."""

from __future__ import annotations

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry
from shapely.geometry.polygon import orient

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
    """Valid, counter-clockwise polygons (holes clockwise) and whether anything had to change.

    Self-intersections are resolved with ``make_valid``, duplicate points removed, and parts
    smaller than ``MIN_AREA_M2`` or thinner than ``MIN_WIDTH_M`` (slivers) dropped.
    """
    changed = not geometry.is_valid
    fixed = shapely.make_valid(geometry) if changed else geometry
    snapped = shapely.set_precision(fixed, GRID_M)
    snapped = shapely.remove_repeated_points(snapped, GRID_M)
    if not snapped.is_valid:
        snapped, changed = shapely.make_valid(snapped), True
    polygons = polygon_parts(snapped)
    kept = [
        orient(p, 1.0)
        for p in polygons
        if p.area >= MIN_AREA_M2 and not p.buffer(-MIN_WIDTH_M / 2).is_empty
    ]
    changed = changed or len(kept) != len(polygons) or sum(map(shapely.get_num_coordinates, kept)) != shapely.get_num_coordinates(geometry)
    return kept, changed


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
