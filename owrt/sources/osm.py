"""OpenStreetMap buildings and surfaces from PBF/XML files (pyosmium) and Overpass JSON."""

from __future__ import annotations

import gzip
import json
import logging
import math
import zlib
from html import escape

import numpy as np
import osmium
import osmium.version
import shapely

from owrt.errors import SourceDataError, SourceUnavailableError
from owrt.records import BuildingRecord, SurfaceRecord
from owrt.sources import ODBL, OSM_ATTRIBUTION, SourceResult, clean_text, file_provenance, parse_length_m

log = logging.getLogger(__name__)

WATER_TAGS = {
    "natural": {"water", "bay"},
    "waterway": {"riverbank", "dock"},
    "landuse": {"reservoir", "basin"},
}
VEGETATION_TAGS = {
    "landuse": {
        "forest",
        "grass",
        "meadow",
        "orchard",
        "vineyard",
        "allotments",
        "village_green",
        "recreation_ground",
        "cemetery",
        "farmland",
        "greenfield",
        "plant_nursery",
    },
    "natural": {"wood", "scrub", "grassland", "heath", "wetland", "tree_row"},
    "leisure": {"park", "garden", "golf_course", "nature_reserve", "dog_park"},
}
PAVEMENT_TAGS = {
    "amenity": {"parking", "marketplace"},
    "place": {"square"},
    "highway": {"pedestrian", "footway", "service", "platform"},
    "area:highway": None,
    "man_made": {"pier"},
}
NOT_GROUND = {"tunnel", "bridge", "covered"}
# the only keys that make a record: objects without any are dropped by osmium before Python sees them
KEYS = sorted(
    {"building", "building:part", "highway", "natural"} | set(WATER_TAGS) | set(VEGETATION_TAGS) | set(PAVEMENT_TAGS)
)


def _matches(tags: dict, table: dict) -> bool:
    for key, values in table.items():  # a loop, and one lookup a key: this runs for every object
        value = tags.get(key)
        if value is not None and (values is None or value in values):
            return True
    return False


def _is_raised_or_buried(tags: dict) -> bool:
    for key in NOT_GROUND:
        if tags.get(key, "no") != "no":
            return True
    try:
        return float(tags.get("layer", "0")) < 0
    except ValueError:
        return False


def _building(oid: str, tags: dict, geometry) -> BuildingRecord | None:
    part, building = tags.get("building:part", "no"), tags.get("building", "no")
    is_part = part != "no"
    if not is_part and building == "no" or building == "underground" or tags.get("location") == "underground":
        return None
    return BuildingRecord(
        id=oid,
        footprint=geometry,
        height_m=parse_length_m(tags.get("height") or tags.get("building:height")),
        min_height_m=parse_length_m(tags.get("min_height") or tags.get("building:min_height")),
        levels=parse_length_m(tags.get("building:levels")),
        min_level=parse_length_m(tags.get("building:min_level")),
        building_class=part if is_part else building,
        is_part=is_part,
        facade_material=clean_text(tags.get("building:material")),
        roof_material=clean_text(tags.get("roof:material")),
        roof_shape=clean_text(tags.get("roof:shape")),
    )


def _area_surface(oid: str, tags: dict, geometry) -> SurfaceRecord | None:
    if _matches(tags, WATER_TAGS):
        kind = "water"
    elif tags.get("highway") and tags.get("area") != "yes":
        return None  # a closed road line (a roundabout) is a road, handled as a way
    elif _matches(tags, PAVEMENT_TAGS):
        kind = "pavement"
    elif _matches(tags, VEGETATION_TAGS):
        kind = "vegetation"
    else:
        return None
    return None if _is_raised_or_buried(tags) else SurfaceRecord(oid, kind, geometry)


def _way_surface(oid: str, tags: dict, geometry) -> SurfaceRecord | None:
    if tags.get("natural") == "coastline":
        return SurfaceRecord(oid, "coastline", geometry)
    road_class = tags.get("highway")
    if road_class is None or tags.get("area") == "yes" or _is_raised_or_buried(tags):
        return None
    if road_class in {"proposed", "construction", "abandoned", "razed", "elevator", "bus_stop"}:
        return None
    return SurfaceRecord(
        oid,
        "road",
        geometry,
        road_class=road_class,
        width_m=parse_length_m(tags.get("width")),
        lanes=parse_length_m(tags.get("lanes")),
        road_surface=tags.get("surface"),
    )


def _overpass_to_xml(payload: dict) -> bytes:
    """Turn an Overpass JSON answer (``out body`` or ``out geom``) into OSM XML for pyosmium."""
    nodes: dict[int, tuple[float, float]] = {}
    synthetic: dict[tuple[float, float], int] = {}
    ways: list[tuple[int, list[int], dict]] = []
    relations: list[dict] = []

    def node_for(point: dict) -> int:
        key = (point["lat"], point["lon"])
        if key not in synthetic:
            synthetic[key] = -(len(synthetic) + 1)
            nodes[synthetic[key]] = key
        return synthetic[key]

    seen_ways: set[int] = set()
    for element in payload.get("elements", []):
        kind = element.get("type")
        if kind == "node":
            nodes[element["id"]] = (element["lat"], element["lon"])
        elif kind == "way":
            refs = element.get("nodes", [])
            for ref, point in zip(refs, element.get("geometry") or []):
                if point:
                    nodes[ref] = (point["lat"], point["lon"])
            ways.append((element["id"], refs, element.get("tags", {})))
            seen_ways.add(element["id"])
        elif kind == "relation":
            relations.append(element)
            for member in element.get("members", []):
                if member["type"] == "way" and member.get("geometry") and member["ref"] not in seen_ways:
                    ways.append((member["ref"], [node_for(p) for p in member["geometry"]], {}))
                    seen_ways.add(member["ref"])

    def tag_xml(tags: dict) -> str:
        return "".join(f'<tag k="{escape(k)}" v="{escape(str(v))}"/>' for k, v in tags.items())

    parts = ['<?xml version="1.0" encoding="UTF-8"?><osm version="0.6">']
    for nid in sorted(nodes):
        lat, lon = nodes[nid]
        parts.append(f'<node id="{nid}" version="1" lat="{lat!r}" lon="{lon!r}"/>')
    for wid, refs, tags in sorted(ways, key=lambda w: w[0]):
        parts.append(
            f'<way id="{wid}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs) + tag_xml(tags) + "</way>"
        )
    for rel in sorted(relations, key=lambda r: r["id"]):
        members = "".join(
            f'<member type="{m["type"]}" ref="{m["ref"]}" role="{escape(m.get("role", ""))}"/>'
            for m in rel.get("members", [])
        )
        parts.append(f'<relation id="{rel["id"]}" version="1">{members}{tag_xml(rel.get("tags", {}))}</relation>')
    parts.append("</osm>")
    return "".join(parts).encode()


def parse_overpass(field: str, raw: bytes, label: str):
    """A pyosmium input from an Overpass JSON answer, and its OSM base timestamp.

    An answer with a ``remark`` (the query timed out, ran out of memory) is an error, never
    data: Overpass sends what it had so far, which would silently drop buildings.
    """
    try:
        payload = json.loads(raw)
    except ValueError as exc:
        raise SourceDataError(field, f"{label} is not Overpass JSON: {exc}") from exc
    if not isinstance(payload, dict) or "elements" not in payload:
        raise SourceDataError(field, f"{label} has no 'elements': not an Overpass JSON answer")
    if payload.get("remark"):
        raise SourceUnavailableError(field, f"{label}: Overpass reported an error: {payload['remark']}", retryable=True)
    try:
        timestamp = (payload.get("osm3s") or {}).get("timestamp_osm_base")
        return osmium.io.FileBuffer(_overpass_to_xml(payload), "osm"), timestamp
    except (KeyError, TypeError, AttributeError) as exc:  # what elements of the wrong shape raise here
        raise SourceDataError(field, f"{label} has malformed Overpass elements: {exc!r}") from exc


def _open(field: str, path: str):
    """A pyosmium input and the OSM base timestamp of the file."""
    if path.lower().endswith((".json", ".json.gz")):
        try:
            with gzip.open(path) if path.lower().endswith(".gz") else open(path, "rb") as handle:
                raw = handle.read()
        except (OSError, EOFError, zlib.error) as exc:  # gzip.BadGzipFile is an OSError
            raise SourceDataError(field, f"{path} is not a readable Overpass JSON file: {exc}") from exc
        try:
            return parse_overpass(field, raw, path)
        except SourceUnavailableError as exc:  # a recorded answer with a remark stays bad
            raise SourceDataError(field, str(exc)) from exc
    try:
        with osmium.io.Reader(path, osmium.osm.osm_entity_bits.NOTHING) as reader:
            header = reader.header()
            timestamp = header.get("osmosis_replication_timestamp") or header.get("timestamp") or None
    except RuntimeError as exc:  # pyosmium's C++ I/O and parse errors
        raise SourceDataError(field, f"{path} is not a readable OSM file: {exc}") from exc
    return path, timestamp


def read_osm(field: str, path: str, bounds: tuple[float, float, float, float]) -> SourceResult:
    """Buildings, building parts and surfaces intersecting ``bounds`` (lon/lat) from one OSM file."""
    source, timestamp = _open(field, path)
    return read_osm_input(field, source, timestamp, bounds, file_provenance([path]), label=path)


def read_osm_input(field: str, source, timestamp, bounds, files: list[dict], label: str) -> SourceResult:
    """The records of a pyosmium input (a path or a FileBuffer) intersecting ``bounds``.

    ``provenance["skipped"]`` counts the objects the extract cannot give whole, each only where
    its known nodes overlap ``bounds``: ``ways_missing_nodes`` (ways read as buildings, roads,
    coastlines or surface areas that reference a node absent from the file) and
    ``relations_missing_members`` (building and surface multipolygons left unassembled because a
    member way, or a node of one, is absent). What pyosmium cannot read is a ``SourceDataError`` naming
    ``label``; anything else (a bug) propagates as it is.
    """
    try:
        buildings, surfaces, skipped, extent = _read_records(source, bounds)
    except (RuntimeError, osmium.InvalidLocationError) as exc:  # pyosmium's I/O and parse errors, a bad coordinate
        raise SourceDataError(field, f"{label} could not be read: {exc}") from exc
    provenance = {
        "provider": "OpenStreetMap",
        "reader": f"pyosmium {osmium.version.pyosmium_release}",
        "release": timestamp,
        "licence": ODBL,
        "attribution": OSM_ATTRIBUTION,
        "files": files,
        "skipped": skipped,
    }
    return SourceResult(buildings, surfaces, provenance, extent)


class _Multipolygons:
    """An area pre-filter keeping the building and surface multipolygons, with their member ways."""

    def __init__(self):
        self.members: dict[int, list[int]] = {}

    def relation(self, relation) -> bool:
        tags = relation.tags
        oid = "r" + str(relation.id)
        if tags.get("type") not in ("multipolygon", "boundary") or not (
            _building(oid, tags, None) or _area_surface(oid, tags, None)
        ):
            return True  # dropped: never assembled
        self.members[relation.id] = [m.ref for m in relation.members if m.type == "w"]
        return False


def _overlaps(coords: list[tuple[float, float]], bounds) -> bool:
    """Whether the bounding box of lon/lat ``coords`` overlaps ``bounds``."""
    if not coords:
        return False
    west, south, east, north = bounds
    lons, lats = zip(*coords)
    return min(lons) <= east and max(lons) >= west and min(lats) <= north and max(lats) >= south


def _known_coords(nodes) -> list[tuple[float, float]]:
    return [(n.lon, n.lat) for n in nodes if n.location.valid()]


def _read_records(source, bounds) -> tuple[list[BuildingRecord], list[SurfaceRecord], dict[str, int], tuple | None]:
    """Buildings, surfaces, skipped counts and the lon/lat extent of every record (in ``bounds`` or not);
    only objects with a key in ``KEYS`` reach Python, and their geometries are built and tested
    against ``bounds`` together after the pass."""
    factory = osmium.geom.WKBFactory()
    multipolygons = _Multipolygons()
    processor = (
        osmium.FileProcessor(source)
        .with_locations()
        .with_areas(osmium.filter.KeyFilter(*KEYS), multipolygons)
        .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY | osmium.osm.AREA))
        .with_filter(osmium.filter.KeyFilter(*KEYS))
    )
    found: list[tuple[BuildingRecord | SurfaceRecord, str]] = []  # in file order, with their hex WKB
    rings: list[int] = []  # where in found the way buildings are, their WKB the nodes as a line
    assembled: set[int] = set()
    ways_missing_nodes = 0
    for obj in processor:
        tags = obj.tags  # looked up in C++: copying every object's tags to a dict costs more than the rest
        if isinstance(obj, osmium.osm.Area):
            from_way, orig_id = obj.from_way(), obj.orig_id()
            oid = ("w" if from_way else "r") + str(orig_id)
            if not from_way:
                assembled.add(orig_id)
            # building ways are read as ways below: the area assembler drops invalid rings silently
            building = None if from_way else _building(oid, tags, None)
            records = [r for r in (building, _area_surface(oid, tags, None)) if r]
            if records and (geometry := _wkb(factory.create_multipolygon, obj, oid)):
                found += [(record, geometry) for record in records]
            continue
        if len(obj.nodes) < 2:  # no line, nor a node of one that counts as missing
            continue
        oid = "w" + str(obj.id)
        closed = obj.is_closed()
        building = _building(oid, tags, None) if closed else None
        surface = _way_surface(oid, tags, None)
        try:
            nodes = factory.create_linestring(obj, osmium.geom.use_nodes.ALL)  # raises on any missing node
        except osmium.InvalidLocationError:
            if building or surface or (closed and _area_surface(oid, tags, None)):
                ways_missing_nodes += _overlaps(_known_coords(obj.nodes), bounds)
            continue
        if building is not None:  # the ring as drawn, repaired later if invalid
            rings.append(len(found))
            found.append((building, nodes))
        if surface is not None and (line := _wkb(factory.create_linestring, obj, oid)):
            found.append((surface, line))
    geometries = shapely.from_wkb([bytes.fromhex(hex_wkb) for _, hex_wkb in found], on_invalid="ignore")
    polygons = np.array(rings, dtype=int)[shapely.get_num_coordinates(geometries[rings]) >= 4]
    coords, index = shapely.get_coordinates(geometries[polygons], return_index=True)
    geometries[polygons] = shapely.polygons(shapely.linearrings(coords, indices=index))
    buildings: list[BuildingRecord] = []
    surfaces: list[SurfaceRecord] = []
    for (record, _), geometry, inside in zip(found, geometries, shapely.intersects(geometries, shapely.box(*bounds))):
        if geometry is None:
            log.debug("skipping %s: invalid WKB", record.id)
        elif inside and isinstance(record, BuildingRecord):
            record.footprint = geometry
            buildings.append(record)
        elif inside:
            record.geometry = geometry
            surfaces.append(record)
    unassembled = {rid: refs for rid, refs in multipolygons.members.items() if rid not in assembled}
    skipped = {
        "ways_missing_nodes": ways_missing_nodes,
        "relations_missing_members": _count_incomplete(source, unassembled, bounds) if unassembled else 0,
    }
    extent = shapely.total_bounds(geometries) if len(geometries) else [math.nan] * 4
    return buildings, surfaces, skipped, None if np.isnan(extent).any() else tuple(map(float, extent))


def _wkb(create, obj, oid: str) -> str | None:
    """``create(obj)``, the hex WKB of an object's geometry, or None (logged) where it has none."""
    try:
        return create(obj)
    except RuntimeError as exc:
        log.debug("skipping %s: %s", oid, exc)
        return None


def _count_incomplete(source, members: dict[int, list[int]], bounds) -> int:
    """How many relations (``members``: their way ids) lack a way or a node of one, counting only
    those whose known nodes overlap ``bounds``."""
    wanted = {ref for refs in members.values() for ref in refs}
    processor = (
        osmium.FileProcessor(source, osmium.osm.NODE | osmium.osm.WAY)
        .with_locations()
        .with_filter(osmium.filter.EntityFilter(osmium.osm.WAY))
        .with_filter(osmium.filter.IdFilter(wanted))
    )
    ways = {way.id: (_known_coords(way.nodes), len(way.nodes)) for way in processor}
    count = 0
    for refs in members.values():
        complete = all(ref in ways and len(ways[ref][0]) == ways[ref][1] for ref in refs)
        known = [c for ref in refs if ref in ways for c in ways[ref][0]]
        count += not complete and _overlaps(known, bounds)
    return count
