"""Monaco, La Condamine (real OSM, SRTM and harbour), full 1 m grid: the compiled scene checked against its inputs."""

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import rasterio

from owrt import rt
from owrt.geometry.mesh import open_edge_count, signed_volume
from tests.conftest import MONACO, data_file, monaco_options
from tests.integration.helpers import TERRAIN, building_meshes, buildings, ground_hits, info


def test_cli_compiles_the_same_directory_as_the_library(monaco_dir, tmp_path):
    options = monaco_options()
    command = [
        sys.executable,
        "-m",
        "owrt.cli",
        "scene",
        "compile",
        "--lat",
        str(MONACO["latitude"]),
        "--lon",
        str(MONACO["longitude"]),
        "--radius",
        str(MONACO["radius_m"]),
        "--buildings",
        str(options["buildings"]),
        "--terrain-source",
        str(options["terrain_source"]),
        "--terrain-resolution",
        "1",
        "--terrain-tolerance",
        "full",
        "--output",
        str(tmp_path),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    path = tmp_path / done.stdout.strip().split("/")[-1]
    assert path.name == monaco_dir.name
    assert "terrain:" in done.stderr and "buildings:" in done.stderr  # progress per stage
    for name in ("scene.xml", "scene_info.json", "provenance.json", "terrain/scene_info.json"):
        assert (path / name).read_bytes() == (monaco_dir / name).read_bytes()


def test_scene_loads_with_plain_sionna_and_owrt(monaco_dir, monaco_scene):
    import sionna.rt

    plain = sionna.rt.load_scene(str(monaco_dir / "scene.xml"))
    assert len(plain.objects) >= 2
    assert set(TERRAIN) <= set(monaco_scene.objects)
    materials = {name: obj.radio_material.name for name, obj in monaco_scene.objects.items()}
    assert materials["terrain-ground"] == "itu_medium_dry_ground"
    assert materials["terrain-water"] == "itu_wet_ground"
    assert materials["terrain-pavement"] == "itu_concrete"
    assert materials["terrain-vegetation"] == "itu_wood"
    assert rt.scene_path(monaco_scene) == monaco_dir.resolve()


def test_every_building_is_closed_and_outward(monaco_dir):
    count = 0
    for feature, mesh in building_meshes(monaco_dir):
        assert open_edge_count(mesh.faces) == 0, feature["properties"]["id"]
        assert signed_volume(mesh) > 0, feature["properties"]["id"]
        count += 1
    assert (
        count
        == info(monaco_dir)["provenance"]["exported_building_count"]
        + info(monaco_dir)["provenance"]["exported_part_count"]
    )
    assert count > 200


def test_ground_is_one_surface_without_cracks_or_overlaps(monaco_dir):
    rng = np.random.default_rng(7)
    east, north = rng.uniform(-249.9, 249.9, (2, 200_000))
    hits = ground_hits(monaco_dir, east, north)
    assert np.all(hits == 1), f"{np.sum(hits == 0)} rays found no ground, {np.sum(hits > 1)} found it twice"
    classes = json.loads((monaco_dir / "terrain" / "scene_info.json").read_text())["class_triangle_counts"]
    assert all(classes[c] > 0 for c in ("ground", "pavement", "water", "vegetation"))
    assert sum(classes.values()) == 2 * 500 * 500


def dem_oracle(lon, lat):
    """Bilinear SRTM elevation straight from the .hgt (pixel centres on whole arc-seconds)."""
    path = data_file("monaco/N43E007.hgt.zip")
    name = zipfile.ZipFile(path).namelist()[0]
    with rasterio.open(f"/vsizip/{path}/{name}") as dataset:
        z = dataset.read(1).astype(float)
    size = z.shape[0] - 1  # 1201 samples: 1200 intervals per degree, row 0 at 44 N
    col = (np.asarray(lon) - 7.0) * size
    row = (44.0 - np.asarray(lat)) * size
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = col - c0, row - r0
    corners = z[r0, c0], z[r0, c0 + 1], z[r0 + 1, c0], z[r0 + 1, c0 + 1]
    assert min(c.min() for c in corners) > -1000, "the oracle points avoid SRTM voids"
    return (corners[0] * (1 - fc) + corners[1] * fc) * (1 - fr) + (corners[2] * (1 - fc) + corners[3] * fc) * fr


def test_ground_heights_match_the_dem(monaco_dir, monaco_scene):
    frame = rt.scene_frame(monaco_scene)
    rng = np.random.default_rng(3)
    east, north = rng.uniform(-240, 240, (2, 3000))
    z = rt.terrain_elevation(monaco_scene, east, north)
    lon, lat, h = frame.to_geographic(east, north, z)
    water = ground_hits_in(monaco_dir, "terrain-water", east, north)
    # land triangles that touch the sea share its 0 m vertices: the coastline is at sea level
    coast = np.zeros_like(water)
    for de, dn in ((1.5, 1.5), (1.5, -1.5), (-1.5, 1.5), (-1.5, -1.5)):
        coast |= ground_hits_in(monaco_dir, "terrain-water", east + de, north + dn)
    error = np.abs(h - dem_oracle(lon, lat))[~coast]
    # The mesh interpolates the DEM linearly over 1 m triangles; where a triangle straddles a
    # kink of the bilinear DEM (a pixel-centre line) it may cut it by up to 1/4 m x the change
    # of slope, a few centimetres on Monaco's slopes. Elsewhere the error is float32 rounding.
    assert np.percentile(error, 99) < 0.01, np.percentile(error, 99)
    assert error.max() < 0.1, error.max()
    assert np.all(np.abs(h[water]) < 0.01), "the sea sits at 0 m"
    assert water.sum() > 0 and coast.sum() > water.sum()


def ground_hits_in(directory, name, east, north):
    import mitsuba as mi

    scene = mi.load_dict({"type": "scene", "s": {"type": "ply", "filename": str(directory / "meshes" / f"{name}.ply")}})
    ray = mi.Ray3f(
        mi.Point3f(east.astype(np.float32), north.astype(np.float32), np.full(len(east), 1e4, np.float32)),
        mi.Vector3f(0, 0, -1),
    )
    return np.asarray(scene.ray_intersect(ray).is_valid())


def test_building_bases_never_float(monaco_dir, monaco_scene):
    frame = rt.scene_frame(monaco_scene)
    import shapely

    for feature in buildings(monaco_dir):
        props = feature["properties"]
        if props["min_height_m"] > 0:
            continue
        outline = shapely.geometry.shape(feature["geometry"])
        lon, lat = shapely.get_coordinates(shapely.segmentize(outline.boundary, 2e-6)).T
        east, north, _ = frame.to_local(lon, lat)
        ground = rt.terrain_elevation(monaco_scene, np.clip(east, -250, 250), np.clip(north, -250, 250))
        assert props["base_z_m"] < ground.min(), props["id"]
        assert props["top_z_m"] == pytest.approx(
            props["ground_z_m"] + props["height_m"] + props["roof_raise_m"], abs=1e-3
        )


def test_frame_and_position_agree_with_the_terrain(monaco_scene):
    frame = rt.scene_frame(monaco_scene)
    assert rt.terrain_elevation(monaco_scene, 0.0, 0.0)[0] == pytest.approx(0.0, abs=1e-3)
    x, y, z = rt.position(monaco_scene, latitude=43.7370, longitude=7.4200, height_agl=25.0)
    assert z - rt.terrain_elevation(monaco_scene, x, y)[0] == pytest.approx(25.0, abs=1e-3)
    lon, lat, _ = frame.to_geographic(x, y, z)
    assert (lon, lat) == (pytest.approx(7.4200, abs=1e-9), pytest.approx(43.7370, abs=1e-9))


def test_counts_and_provenance_match_the_input(monaco_dir):
    provenance = info(monaco_dir)["provenance"]
    counts = provenance["counts"]
    assert counts["input_building_count"] == (
        counts["exported_building_count"]
        + counts["boundary_excluded_building_count"]
        + counts.get("outline_replaced_by_parts_count", 0)
        + counts.get("dropped_invalid_footprint_count", 0)
    )
    assert provenance["building_provider"] == "OpenStreetMap"
    assert provenance["building_release"] == "2021-04-21T20:21:46Z"
    assert any("crossing the square boundary" in w for w in provenance["warnings"])
    full = json.loads((monaco_dir / "provenance.json").read_text())
    assert "ODbL-1.0" in full["licences"]
    assert "© OpenStreetMap contributors" in full["attribution"]
    assert full["frame"]["origin"]["latitude"] == MONACO["latitude"]
    assert full["sources"]["terrain"]["files"][0]["sha256"]
    terrain = json.loads((monaco_dir / "terrain" / "scene_info.json").read_text())
    assert terrain["terrain_source"]["provider"] == "SRTM"
    assert 60 < terrain["terrain_source"]["source_resolution_m"] < 95
    assert terrain["surface_source"]["provider"] == "OpenStreetMap"
