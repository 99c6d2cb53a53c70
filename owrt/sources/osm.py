"""OpenStreetMap buildings and surfaces from PBF/XML files (pyosmium) and Overpass JSON."""

from __future__ import annotations

import gzip
import json
import logging
from xml.sax.saxutils import quoteattr

import osmium
import shapely
from shapely import wkb

from owrt.errors import SourceDataError, SourceUnavailableError
from owrt.sources import (
    ODBL,
    OSM_ATTRIBUTION,
    BuildingRecord,
    SourceResult,
    SurfaceRecord,
    file_provenance,
    parse_length_m,
)

log = logging.getLogger(__name__)

WATER_TAGS = {
    "natural": {"water", "bay"},
    "waterway": {"riverbank", "dock"},
    "landuse": {"reservoir", "basin"},
}
VEGETATION_TAGS = {
    "landuse": {"forest", "grass", "meadow", "orchard", "vineyard", "allotments", "village_green",
                "recreation_ground", "cemetery", "farmland", "greenfield", "plant_nursery"},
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


def _matches(tags: dict, table: dict) -> bool:
    return any(key in tags and (values is None or tags[key] in values) for key, values in table.items())


def _is_raised_or_buried(tags: dict) -> bool:
    if any(tags.get(key, "no") != "no" for key in NOT_GROUND):
        return True
    try:
        return float(tags.get("layer", "0")) < 0
    except ValueError:
        return False


def _building(oid: str, tags: dict, geometry) -> BuildingRecord | None:
    is_part = tags.get("building:part", "no") != "no"
    if not is_part and tags.get("building", "no") == "no":
        return None
    if tags.get("location") == "underground" or tags.get("building") == "underground":
        return None
    return BuildingRecord(
        id=oid,
        footprint=geometry,
        height_m=parse_length_m(tags.get("height") or tags.get("building:height")),
        min_height_m=parse_length_m(tags.get("min_height") or tags.get("building:min_height")),
        levels=parse_length_m(tags.get("building:levels")),
        min_level=parse_length_m(tags.get("building:min_level")),
        building_class=tags.get("building") if not is_part else tags.get("building:part"),
        is_part=is_part,
    )


def _way_building(oid: str, tags: dict, way) -> BuildingRecord | None:
    """A building from a closed way, its ring taken as drawn (repaired later if invalid)."""
    if not way.is_closed():
        return None
    record = _building(oid, tags, None)
    if record is None:
        return None
    try:
        ring = [(n.location.lon, n.location.lat) for n in way.nodes]
    except osmium.InvalidLocationError:
        return None
    record.footprint = shapely.Polygon(ring) if len(ring) >= 4 else shapely.LineString(ring)
    return record


def _area_surface(oid: str, tags: dict, geometry) -> SurfaceRecord | None:
    if _is_raised_or_buried(tags):
        return None
    if _matches(tags, WATER_TAGS):
        return SurfaceRecord(oid, "water", geometry)
    if tags.get("highway") and tags.get("area") != "yes":
        return None  # a closed road line (a roundabout) is a road, handled as a way
    if _matches(tags, PAVEMENT_TAGS):
        return SurfaceRecord(oid, "pavement", geometry)
    if _matches(tags, VEGETATION_TAGS):
        return SurfaceRecord(oid, "vegetation", geometry)
    return None


def _way_surface(oid: str, tags: dict, geometry) -> SurfaceRecord | None:
    if tags.get("natural") == "coastline":
        return SurfaceRecord(oid, "coastline", geometry)
    road_class = tags.get("highway")
    if road_class is None or tags.get("area") == "yes" or _is_raised_or_buried(tags):
        return None
    if road_class in {"proposed", "construction", "abandoned", "razed", "elevator", "bus_stop"}:
        return None
    return SurfaceRecord(
        oid, "road", geometry, road_class=road_class,
        width_m=parse_length_m(tags.get("width")), lanes=parse_length_m(tags.get("lanes")),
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
        return "".join(f"<tag k={quoteattr(k)} v={quoteattr(str(v))}/>" for k, v in tags.items())

    parts = ['<?xml version="1.0" encoding="UTF-8"?><osm version="0.6">']
    for nid in sorted(nodes):
        lat, lon = nodes[nid]
        parts.append(f'<node id="{nid}" version="1" lat="{lat!r}" lon="{lon!r}"/>')
    for wid, refs, tags in sorted(ways, key=lambda w: w[0]):
        parts.append(f'<way id="{wid}" version="1">' + "".join(f'<nd ref="{r}"/>' for r in refs) + tag_xml(tags) + "</way>")
    for rel in sorted(relations, key=lambda r: r["id"]):
        members = "".join(
            f'<member type="{m["type"]}" ref="{m["ref"]}" role={quoteattr(m.get("role", ""))}/>' for m in rel.get("members", [])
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
    timestamp = (payload.get("osm3s") or {}).get("timestamp_osm_base")
    return osmium.io.FileBuffer(_overpass_to_xml(payload), "osm"), timestamp


def _open(field: str, path: str):
    """A pyosmium input and the OSM base timestamp of the file."""
    if path.lower().endswith((".json", ".json.gz")):
        try:
            raw = gzip.open(path).read() if path.lower().endswith(".gz") else open(path, "rb").read()
        except OSError as exc:
            raise SourceDataError(field, f"{path} is not a readable Overpass JSON file: {exc}") from exc
        try:
            return parse_overpass(field, raw, path)
        except SourceUnavailableError as exc:  # a recorded answer with a remark stays bad
            raise SourceDataError(field, str(exc)) from exc
    try:
        reader = osmium.io.Reader(path, osmium.osm.osm_entity_bits.NOTHING)
        header = reader.header()
        timestamp = header.get("osmosis_replication_timestamp") or header.get("timestamp") or None
        reader.close()
    except RuntimeError as exc:
        raise SourceDataError(field, f"{path} is not a readable OSM file: {exc}") from exc
    return path, timestamp


def read_osm(field: str, path: str, bounds: tuple[float, float, float, float]) -> SourceResult:
    """Buildings, building parts and surfaces intersecting ``bounds`` (lon/lat) from one OSM file."""
    source, timestamp = _open(field, path)
    return read_osm_input(field, source, timestamp, bounds, file_provenance([path]), label=path)


def read_osm_input(field: str, source, timestamp, bounds, files: list[dict], label: str) -> SourceResult:
    """The records of a pyosmium input (a path or a FileBuffer) intersecting ``bounds``."""
    box = shapely.box(*bounds)
    factory = osmium.geom.WKBFactory()
    buildings: list[BuildingRecord] = []
    surfaces: list[SurfaceRecord] = []
    try:
        processor = osmium.FileProcessor(source).with_locations().with_areas()
        for obj in processor:
            if not obj.tags:
                continue
            is_area = isinstance(obj, osmium.osm.Area)
            if not is_area and not isinstance(obj, osmium.osm.Way):
                continue
            tags = dict(obj.tags)
            if is_area:
                oid = ("w" if obj.from_way() else "r") + str(obj.orig_id())
                # building ways are read as ways below: the area assembler drops invalid rings silently
                candidates = (None if obj.from_way() else _building(oid, tags, None), _area_surface(oid, tags, None))
            else:
                oid = "w" + str(obj.id)
                candidates = (_way_surface(oid, tags, None), _way_building(oid, tags, obj))
            records = [c for c in candidates if c is not None]
            if not records:
                continue
            try:
                geometry = wkb.loads(
                    factory.create_multipolygon(obj) if is_area else factory.create_linestring(obj), hex=True
                )
            except (RuntimeError, shapely.errors.GEOSException) as exc:
                if is_area or not any(isinstance(r, BuildingRecord) for r in records):
                    log.debug("skipping %s: %s", oid, exc)
                    continue
                geometry = None
            for record in records:
                if isinstance(record, BuildingRecord):
                    if record.footprint is None:
                        record.footprint = geometry
                    if record.footprint.intersects(box):
                        buildings.append(record)
                elif geometry is not None and geometry.intersects(box):
                    record.geometry = geometry
                    surfaces.append(record)
    except RuntimeError as exc:
        raise SourceDataError(field, f"{label} could not be read: {exc}") from exc
    provenance = {
        "provider": "OpenStreetMap",
        "release": timestamp,
        "licence": ODBL,
        "attribution": OSM_ATTRIBUTION,
        "files": files,
    }
    return SourceResult(buildings, surfaces, provenance)
