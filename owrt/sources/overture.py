"""Overture Maps GeoParquet: buildings, building parts, transportation segments, base layers."""

from __future__ import annotations

import re

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import shapely
import shapely.errors
from shapely.ops import substring

from owrt.errors import SourceDataError
from owrt.records import BuildingRecord, SurfaceRecord
from owrt.sources import ODBL, OVERTURE_ATTRIBUTION, SourceResult, clean_text, file_provenance

SEA_SUBTYPES = {"ocean", "sea"}  # their surface sits at 0 m, whatever the DEM's bathymetry says
WATER_SUBTYPES = {"ocean", "lake", "pond", "reservoir", "river", "stream", "canal", "water", "lagoon", "wastewater"}
VEGETATION_SUBTYPES = {
    "forest",
    "grass",
    "shrub",
    "crop",
    "wetland",
    "moss",
    "mangrove",
    "park",
    "golf",
    "agriculture",
    "horticulture",
    "recreation",
    "cemetery",
}
PAVEMENT_CLASSES = {"parking", "pedestrian", "plaza", "square"}
ROAD_EXCLUDED_FLAGS = {"is_bridge", "is_tunnel", "is_covered"}


def _release(path: str) -> str | None:
    match = re.search(r"release/([^/]+)/", path.replace("\\", "/"))
    return match.group(1) if match else None


def _read(field: str, path: str, bounds, filesystem=None) -> pa.Table:
    west, south, east, north = bounds
    try:
        dataset = ds.dataset(path, format="parquet", filesystem=filesystem)
        names = dataset.schema.names
        if "geometry" not in names:
            raise SourceDataError(field, f"{path} has no 'geometry' column: not Overture GeoParquet")
        if "bbox" in names:
            overlap = (
                (ds.field("bbox", "xmin") <= east)
                & (ds.field("bbox", "xmax") >= west)
                & (ds.field("bbox", "ymin") <= north)
                & (ds.field("bbox", "ymax") >= south)
            )
            return dataset.to_table(filter=overlap)
        return dataset.to_table()
    except (OSError, pa.ArrowException) as exc:
        raise SourceDataError(field, f"{path} is not a readable GeoParquet file: {exc}") from exc


def data_extent(field: str, path: str, filesystem=None) -> tuple[float, float, float, float] | None:
    """(west, south, east, north) of every row of a GeoParquet file or directory (its ``bbox`` column, else
    its geometries); None when it has no rows."""
    try:
        dataset = ds.dataset(path, format="parquet", filesystem=filesystem)
        if "bbox" in dataset.schema.names:
            table = dataset.to_table(columns={k: ds.field("bbox", k) for k in ("xmin", "ymin", "xmax", "ymax")})
            low = [pc.min(table[k]).as_py() for k in ("xmin", "ymin")]
            high = [pc.max(table[k]).as_py() for k in ("xmax", "ymax")]
            extent = [*low, *high]
        else:
            geometry = dataset.to_table(columns=["geometry"]).column("geometry").to_numpy(zero_copy_only=False)
            extent = shapely.total_bounds(shapely.from_wkb(geometry)).tolist() if len(geometry) else [None] * 4
    except (OSError, pa.ArrowException, shapely.errors.ShapelyError, TypeError) as exc:
        raise SourceDataError(field, f"{path} is not a readable GeoParquet file: {exc}") from exc
    return None if any(v is None or v != v for v in extent) else tuple(float(v) for v in extent)


def _flagged_intervals(rules, wanted: set[str]) -> list[tuple[float, float]]:
    intervals = []
    for rule in rules or []:
        if wanted & set(rule.get("values") or []):
            between = rule.get("between") or [0.0, 1.0]
            intervals.append((float(between[0]), float(between[1])))
    return sorted(intervals)


def _ground_pieces(line, intervals: list[tuple[float, float]]):
    """The parts of a line outside the flagged fractional intervals."""
    pieces, start = [], 0.0
    for low, high in intervals + [(1.0, 1.0)]:
        if low > start:
            piece = substring(line, start, low, normalized=True)
            if piece.length > 0:
                pieces.append(piece)
        start = max(start, high)
    return pieces


def _kind(row: dict, geometry, path: str) -> str | None:
    feature_type = row.get("type") or next(
        (t for t in ("building_part", "building", "segment", "water", "land_cover", "land_use") if f"type={t}" in path),
        None,
    )
    if feature_type is None:
        feature_type = (
            "building_part"
            if "building_id" in row
            else ("segment" if geometry.geom_type.endswith("LineString") and row.get("subtype") else "building")
        )
    return feature_type


def read_overture(field: str, path: str, bounds, filesystem=None, files: list[dict] | None = None) -> SourceResult:
    """Records intersecting ``bounds`` (lon/lat) from an Overture GeoParquet file or directory.

    Only row groups whose ``bbox`` column statistics overlap ``bounds`` are read. What pyarrow or
    shapely cannot read is a ``SourceDataError`` naming ``path``; anything else (a bug) propagates.
    """
    table = _read(field, path, bounds, filesystem)
    try:
        geometries = shapely.from_wkb(table.column("geometry").to_numpy(zero_copy_only=False))
    except (shapely.errors.ShapelyError, TypeError, pa.ArrowException) as exc:  # TypeError: values not bytes
        raise SourceDataError(field, f"{path} has a 'geometry' column that is not WKB: {exc}") from exc
    try:
        buildings, surfaces = _records(table, geometries, path, bounds)
    except shapely.errors.ShapelyError as exc:  # e.g. a road segment that is no line
        raise SourceDataError(field, f"{path} has rows that are not Overture features: {exc}") from exc
    provenance = {
        "provider": "Overture Maps Foundation",
        "reader": f"pyarrow {pa.__version__}",
        "release": _release(path),
        "licence": ODBL,
        "attribution": OVERTURE_ATTRIBUTION,
        "files": files if files is not None else file_provenance([path]),
    }
    return SourceResult(buildings, surfaces, provenance)


def _records(table: pa.Table, geometries, path: str, bounds) -> tuple[list[BuildingRecord], list[SurfaceRecord]]:
    """The buildings and surfaces of ``table`` (with its ``geometries``) intersecting ``bounds``."""
    box = shapely.box(*bounds)
    rows = table.drop_columns(["geometry"]).to_pylist()
    buildings: list[BuildingRecord] = []
    surfaces: list[SurfaceRecord] = []
    for row, geometry in zip(rows, geometries):
        if geometry is None or not geometry.intersects(box):
            continue
        kind = _kind(row, geometry, path)
        oid = str(row.get("id"))
        if kind in ("building", "building_part"):
            if row.get("is_underground"):
                continue
            buildings.append(
                BuildingRecord(
                    id=oid,
                    footprint=geometry,
                    height_m=row.get("height"),
                    min_height_m=row.get("min_height"),
                    levels=row.get("num_floors"),
                    min_level=row.get("min_floor"),
                    building_class=row.get("class"),
                    is_part=kind == "building_part",
                    has_parts=bool(row.get("has_parts")),
                    facade_material=clean_text(row.get("facade_material")),
                    roof_material=clean_text(row.get("roof_material")),
                    roof_shape=clean_text(row.get("roof_shape")),
                )
            )
        elif kind == "segment":
            if row.get("subtype") != "road":
                continue
            width = next((rule.get("value") for rule in row.get("width_rules") or [] if rule.get("value")), None)
            surface = next((rule.get("value") for rule in row.get("road_surface") or [] if rule.get("value")), None)
            intervals = _flagged_intervals(row.get("road_flags"), ROAD_EXCLUDED_FLAGS)
            for i, piece in enumerate(_ground_pieces(geometry, intervals)):
                surfaces.append(
                    SurfaceRecord(
                        f"{oid}:{i}", "road", piece, road_class=row.get("class"), width_m=width, road_surface=surface
                    )
                )
        elif kind in ("water", "land_cover", "land_use") and geometry.geom_type.endswith("Polygon"):
            subtype, cls = row.get("subtype"), row.get("class")
            if subtype in SEA_SUBTYPES or cls in SEA_SUBTYPES:
                surfaces.append(SurfaceRecord(oid, "sea", geometry))
            elif kind == "water" or subtype in WATER_SUBTYPES:
                surfaces.append(SurfaceRecord(oid, "water", geometry))
            elif cls in PAVEMENT_CLASSES:
                surfaces.append(SurfaceRecord(oid, "pavement", geometry))
            elif subtype in VEGETATION_SUBTYPES or cls in VEGETATION_SUBTYPES:
                surfaces.append(SurfaceRecord(oid, "vegetation", geometry))
    return buildings, surfaces
