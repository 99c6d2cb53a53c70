"""Ground classes: water (with the sea behind a coastline), vegetation, pavement, bare ground."""

from __future__ import annotations

import collections

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from owrt.geometry.footprints import polygon_parts
from owrt.geometry.sea import HeightSampler, sea_area
from owrt.records import SurfaceRecord

GROUND_CLASSES = ("ground", "vegetation", "pavement", "water")  # codes 0..3; later classes win
LANE_WIDTH_M = 3.25
ROAD_WIDTH_M = {  # carriageway width by OSM/Overture road class where the data has none
    "motorway": 14.0,
    "trunk": 12.0,
    "primary": 10.0,
    "secondary": 9.0,
    "tertiary": 8.0,
    "unclassified": 6.0,
    "residential": 6.0,
    "living_street": 5.0,
    "service": 4.0,
    "pedestrian": 5.0,
    "footway": 2.0,
    "sidewalk": 2.0,
    "crosswalk": 3.0,
    "path": 1.5,
    "cycleway": 2.0,
    "steps": 2.0,
    "track": 3.0,
    "bridleway": 2.0,
    "corridor": 2.0,
    "motorway_link": 7.0,
    "trunk_link": 7.0,
    "primary_link": 6.0,
    "secondary_link": 6.0,
    "tertiary_link": 6.0,
}
DEFAULT_ROAD_WIDTH_M = 4.0
UNPAVED = {
    "unpaved",
    "gravel",
    "fine_gravel",
    "dirt",
    "earth",
    "ground",
    "grass",
    "sand",
    "mud",
    "compacted",
    "woodchips",
}


def road_width_m(record: SurfaceRecord) -> tuple[float, str]:
    """Width of a road and where it came from: 'width', 'lanes' or 'class_default'."""
    if record.width_m and record.width_m > 0:
        return record.width_m, "width"
    if record.lanes and record.lanes > 0:
        return record.lanes * LANE_WIDTH_M, "lanes"
    return ROAD_WIDTH_M.get(record.road_class or "", DEFAULT_ROAD_WIDTH_M), "class_default"


def class_polygons(
    records: list[SurfaceRecord], region: Polygon, height_m: HeightSampler | None = None
) -> tuple[dict[str, BaseGeometry], dict, BaseGeometry]:
    """Union per ground class clipped to ``region``, the counts of what was assumed, and the sea.

    ``height_m(east, north)`` is the DEM in metres above sea level (None: flat terrain); it
    checks and completes the sea (``sea.sea_area``), whose facts join the counts.
    """
    counts: collections.Counter = collections.Counter()
    shapes: dict[str, list[BaseGeometry]] = {"water": [], "vegetation": [], "pavement": []}
    coastlines, seas, roads, half_widths = [], [], [], []
    for record in records:
        if record.kind == "coastline":
            coastlines.append(record.geometry)
        elif record.kind == "sea":
            seas.append(_areas(shapely.make_valid(record.geometry)))
        elif record.kind == "road":
            if record.road_surface in UNPAVED:
                counts["unpaved_road_count"] += 1  # left as bare ground
                continue
            width, origin = road_width_m(record)
            counts[f"road_width_from_{origin}"] += 1
            roads.append(record.geometry)
            half_widths.append(width / 2)
        else:
            shapes[record.kind].append(record.geometry)
    # quad_segs=16 as BaseGeometry.buffer
    shapes["pavement"] += list(shapely.buffer(roads, half_widths, quad_segs=16, cap_style="flat")) if roads else []
    sea, sea_facts = sea_area(coastlines, seas, region, height_m)
    polygons = {
        kind: _clipped_union(geoms + ([sea] if kind == "water" else []), region) for kind, geoms in shapes.items()
    }
    return polygons, {**sea_facts, **dict(sorted(counts.items()))}, sea


def _clipped_union(geometries: list[BaseGeometry], region: Polygon) -> BaseGeometry:
    """The union of the areas of ``geometries`` inside ``region``, invalid ones repaired first."""
    geometries = np.array(geometries, dtype=object)
    invalid = ~shapely.is_valid(geometries)
    geometries[invalid] = shapely.make_valid(geometries[invalid])
    clipped = shapely.union_all(geometries).intersection(region)
    # make_valid may leave a spike as a line beside the polygon: only areas are ground
    return clipped if isinstance(clipped, (Polygon, MultiPolygon)) else _areas(clipped)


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
