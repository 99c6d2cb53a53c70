"""Overture base layers (water, land_cover, land_use) map onto ground classes; a small file in the release layout."""

import pyarrow as pa
import pyarrow.parquet as pq
import shapely

from owrt.sources.overture import read_overture


def write_layer(path, rows):
    geometry = [shapely.to_wkb(g) for g, _, _ in rows]
    bbox = [dict(zip(("xmin", "ymin", "xmax", "ymax"), g.bounds)) for g, _, _ in rows]
    table = pa.table(
        {
            "id": [f"id{i}" for i in range(len(rows))],
            "subtype": [s for _, s, _ in rows],
            "class": [c for _, _, c in rows],
            "bbox": pa.array(bbox, pa.struct([(k, pa.float32()) for k in ("xmin", "xmax", "ymin", "ymax")])),
            "geometry": geometry,
        }
    )
    path.parent.mkdir(parents=True)
    pq.write_table(table, path)


def test_base_layers_classify_by_type_subtype_and_class(tmp_path):
    box = shapely.box(7.0, 43.0, 7.001, 43.001)
    far = shapely.box(9.0, 45.0, 9.001, 45.001)
    release = tmp_path / "release" / "2025-01-22.0"
    write_layer(
        release / "theme=base" / "type=water" / "part-0.parquet", [(box, "ocean", "ocean"), (far, "lake", "lake")]
    )
    write_layer(
        release / "theme=base" / "type=land_cover" / "part-0.parquet",
        [(box, "forest", "forest"), (box, "barren", "barren")],
    )
    write_layer(
        release / "theme=base" / "type=land_use" / "part-0.parquet",
        [(box, "park", "park"), (box, "transportation", "parking")],
    )
    bounds = (6.99, 42.99, 7.01, 43.01)
    kinds = {}
    for layer in ("water", "land_cover", "land_use"):
        result = read_overture("surfaces", str(release / "theme=base" / f"type={layer}" / "part-0.parquet"), bounds)
        kinds[layer] = [s.kind for s in result.surfaces]
        assert result.provenance["release"] == "2025-01-22.0"
    assert kinds == {"water": ["sea"], "land_cover": ["vegetation"], "land_use": ["vegetation", "pavement"]}


def test_ocean_is_sea_at_sea_level():
    from owrt.geometry.surfaces import class_polygons
    from owrt.records import SurfaceRecord

    region = shapely.box(-100, -100, 100, 100)
    ocean = SurfaceRecord("o", "sea", shapely.box(0, -200, 200, 200))
    polygons, _, sea = class_polygons([ocean], region)
    assert sea.area == 100 * 200 and polygons["water"].area == 100 * 200
