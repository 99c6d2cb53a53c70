"""Real extracts through the readers: clipped files (Helsinki), the bounding-box filter (Monaco),
material tags (Monaco, Helsinki, Liverpool Overture) and corrupt copies."""

import re

import osmium
import pytest
import shapely
from shapely import wkb

from owrt.errors import SourceDataError
from owrt.frame import SceneFrame
from owrt.sources import clean_text, osm, read_layer
from tests.conftest import MONACO, data_file

HELSINKI = (60.17165, 24.9443)


def scene_bounds(latitude, longitude, radius_m):
    return SceneFrame(latitude, longitude, 0.0, radius_m).lonlat_bounds(margin_m=50.0)


def is_candidate(way) -> bool:
    """Whether the reader makes a building, road, coastline or surface area of ``way``."""
    oid, tags, closed = f"w{way.id}", way.tags, way.is_closed()
    return bool(
        osm._way_surface(oid, tags, None)
        or (closed and osm._building(oid, tags, None))
        or (closed and osm._area_surface(oid, tags, None))
    )


def known_box(nodes):
    points = [(n.lon, n.lat) for n in nodes if n.location.valid()]
    return shapely.MultiPoint(points).envelope if points else None


def missing_node_oracle(path, bounds) -> tuple[int, int]:
    """Ways and multipolygons with a node or member way absent from the file, near ``bounds``."""
    region = shapely.box(*bounds)

    class Counter(osmium.SimpleHandler):
        def __init__(self):
            super().__init__()
            self.ways, self.candidates, self.relations = {}, 0, {}

        def way(self, way):
            complete = all(n.location.valid() for n in way.nodes)
            self.ways[way.id] = (complete, known_box(way.nodes))
            box = self.ways[way.id][1]
            self.candidates += not complete and is_candidate(way) and box is not None and box.intersects(region)

        def relation(self, rel):
            tags, oid = rel.tags, f"r{rel.id}"
            if tags.get("type") in ("multipolygon", "boundary") and (
                osm._building(oid, tags, None) or osm._area_surface(oid, tags, None)
            ):
                self.relations[rel.id] = [m.ref for m in rel.members if m.type == "w"]

    counter = Counter()
    counter.apply_file(str(path), locations=True)
    relations = 0
    for refs in counter.relations.values():
        members = [counter.ways[r] for r in refs if r in counter.ways]
        boxes = [box for _, box in members if box is not None]
        incomplete = len(members) < len(refs) or not all(complete for complete, _ in members)
        relations += incomplete and bool(boxes) and shapely.union_all(boxes).envelope.intersects(region)
    return counter.candidates, relations


@pytest.mark.parametrize("radius_m", [250.0, 600.0, 3000.0])
def test_helsinki_clipped_extract_skips_and_counts(radius_m):
    path = data_file("helsinki/Helsinki.osm.pbf")
    bounds = scene_bounds(*HELSINKI, radius_m)
    result = read_layer("buildings", (str(path),), bounds)
    ways, relations = missing_node_oracle(path, bounds)
    assert result.provenance["skipped"] == {"ways_missing_nodes": ways, "relations_missing_members": relations}
    if radius_m > 250:  # 250 m lies inside the clip; wider squares reach the cut edge
        assert ways > 100 and relations > 0
    assert len(result.buildings) > 100


def test_skipped_counts_add_up_over_files():
    path = str(data_file("helsinki/Helsinki.osm.pbf"))
    bounds = scene_bounds(*HELSINKI, 3000.0)
    one = read_layer("buildings", (path,), bounds).provenance["skipped"]
    two = read_layer("buildings", (path, path), bounds).provenance["skipped"]
    assert two == {key: 2 * count for key, count in one.items()} and one["ways_missing_nodes"] > 0


def unfiltered_reference(path, bounds) -> tuple[set[str], set[str]]:
    """Building and surface ids intersecting ``bounds``: every object's geometry built, then tested."""
    region, factory = shapely.box(*bounds), osmium.geom.WKBFactory()
    buildings, surfaces = set(), set()
    for obj in osmium.FileProcessor(str(path)).with_locations().with_areas():
        if isinstance(obj, osmium.osm.Way):
            oid = f"w{obj.id}"
            if obj.is_closed() and osm._building(oid, obj.tags, None):
                if shapely.Polygon([(n.lon, n.lat) for n in obj.nodes]).intersects(region):
                    buildings.add(oid)
            if osm._way_surface(oid, obj.tags, None):
                if wkb.loads(factory.create_linestring(obj), hex=True).intersects(region):
                    surfaces.add(oid)
        elif isinstance(obj, osmium.osm.Area):
            oid = ("w" if obj.from_way() else "r") + str(obj.orig_id())
            building = not obj.from_way() and osm._building(oid, obj.tags, None)
            surface = osm._area_surface(oid, obj.tags, None)
            if (building or surface) and wkb.loads(factory.create_multipolygon(obj), hex=True).intersects(region):
                if building:
                    buildings.add(oid)
                if surface:
                    surfaces.add(oid)
    return buildings, surfaces


@pytest.mark.parametrize("radius_m", [250.0, 2000.0])
def test_monaco_bbox_filter_reads_what_an_unfiltered_pass_reads(radius_m):
    path = data_file("monaco/monaco-latest.osm.pbf")
    bounds = scene_bounds(MONACO["latitude"], MONACO["longitude"], radius_m)
    result = read_layer("buildings", (str(path),), bounds)
    buildings, surfaces = unfiltered_reference(path, bounds)
    assert {b.id for b in result.buildings} == buildings and len(buildings) > 300
    assert {s.id for s in result.surfaces} == surfaces and len(surfaces) > 300
    if radius_m == 250.0:  # buildings crossing the border are kept (at 2000 m the whole town is inside)
        assert any(not shapely.box(*bounds).contains(b.footprint) for b in result.buildings)
    assert result.provenance["skipped"] == {"ways_missing_nodes": 0, "relations_missing_members": 0}


@pytest.mark.parametrize("relative", ["monaco/monaco-latest.osm.pbf", "helsinki/Helsinki.osm.pbf"])
def test_osm_building_materials_come_through(relative):
    path = data_file(relative)
    expected = {}
    keys = ("building:material", "roof:material", "roof:shape")
    processor = osmium.FileProcessor(str(path)).with_locations().with_filter(osmium.filter.KeyFilter(*keys))
    for obj in processor:
        tagged = "building" in obj.tags or "building:part" in obj.tags
        if isinstance(obj, osmium.osm.Way) and tagged and all(n.location.valid() for n in obj.nodes):
            expected[f"w{obj.id}"] = tuple(clean_text(obj.tags.get(k)) for k in keys)
    result = read_layer("buildings", (str(path),), (-180.0, -90.0, 180.0, 90.0))
    read = {b.id: (b.facade_material, b.roof_material, b.roof_shape) for b in result.buildings if b.id in expected}
    assert read == expected and len(expected) >= 10
    assert any(values[0] for values in expected.values())


def test_overture_building_materials_come_through():
    import pyarrow.parquet as pq

    path = data_file("liverpool/overture_buildings_liverpool.parquet")
    columns = ["id", "facade_material", "roof_material", "roof_shape"]
    table = pq.read_table(path, columns=columns)
    rows = {r["id"]: tuple(clean_text(r[c]) for c in columns[1:]) for r in table.to_pylist()}
    result = read_layer("buildings", (str(path),), (-180.0, -90.0, 180.0, 90.0))
    read = {b.id: (b.facade_material, b.roof_material, b.roof_shape) for b in result.buildings}
    assert read == {oid: values for oid, values in rows.items() if oid in read}
    assert sum(values[0] is not None for values in read.values()) == 41
    assert {"brick", "glass", "concrete", "stone"} == {values[0] for values in read.values()} - {None}


def corrupt_copies(tmp_path):
    pbf = data_file("monaco/monaco-latest.osm.pbf").read_bytes()
    gz = data_file("sf/overpass_sf_parnassus_buildings.json.gz").read_bytes()
    parquet = data_file("liverpool/overture_buildings_liverpool.parquet").read_bytes()
    copies = {
        "truncated.osm.pbf": pbf[: len(pbf) * 2 // 3],
        "truncated.json.gz": gz[: len(gz) // 2],
        "elements.json": b'{"elements": [{"type": "node", "id": 1}]}',
        "truncated.parquet": parquet[: len(parquet) // 2],
        "text.parquet": b"id,geometry\n1,POINT(0 0)\n",
    }
    for name, content in copies.items():
        (tmp_path / name).write_bytes(content)
    return [tmp_path / name for name in copies]


def test_corrupt_files_are_source_errors_naming_the_file(tmp_path):
    for path in corrupt_copies(tmp_path):
        with pytest.raises(SourceDataError, match=re.escape(str(path))):
            read_layer("buildings", (str(path),), scene_bounds(MONACO["latitude"], MONACO["longitude"], 250.0))


def test_overture_geometry_that_is_not_wkb_is_a_source_error(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    for name, geometry in (("wkt", ["POLYGON ((0 0, 1 0, 1 1, 0 0))"]), ("struct", [{"x": 0.0, "y": 0.0}])):
        path = tmp_path / f"{name}.parquet"
        pq.write_table(pa.table({"id": ["a"], "geometry": geometry}), path)
        with pytest.raises(SourceDataError, match=f"{re.escape(str(path))} has a 'geometry' column that is not WKB"):
            read_layer("buildings", (str(path),), (-1.0, -1.0, 2.0, 2.0))


def test_a_bug_is_no_source_error():
    """Only what the parsing libraries raise becomes a SourceDataError (a 422); a caller's bug stays itself."""
    with pytest.raises(TypeError):  # no bounds: shapely.box(*None) after pyosmium's pass
        read_layer("buildings", (str(data_file("monaco/monaco-latest.osm.pbf")),), None)
