"""The default, error-bounded ground on Monaco: 20x fewer triangles, one conforming surface within the tolerance."""

import json
import zipfile

import numpy as np
import pytest
import rasterio
import shapely

from owrt import rt
from owrt.geometry import tin
from owrt.geometry.footprints import to_local
from owrt.geometry.grid import Grid
from owrt.spec import DEFAULT_TERRAIN_TOLERANCE_M as TOLERANCE_M
from owrt.writer import read_ply
from tests.conftest import data_file, monaco_options
from tests.integration.helpers import TERRAIN, assert_one_conforming_ground, buildings, ground_hits, info
from tests.integration.test_monaco import ground_hits_in


def ground_triangles(directory):
    return sum(v["triangles"] for k, v in info(directory)["objects"].items() if k.startswith("terrain-"))


def grounded_footprints(directory, frame):
    return shapely.union_all(
        [
            to_local(shapely.geometry.shape(f["geometry"]), frame)
            for f in buildings(directory)
            if f["properties"]["min_height_m"] == 0
        ]
    )


def srtm(lon, lat):
    """Bilinear SRTM elevation straight from the .hgt; NaN next to a void."""
    path = data_file("monaco/N43E007.hgt.zip")
    with rasterio.open(f"/vsizip/{path}/{zipfile.ZipFile(path).namelist()[0]}") as dataset:
        z = dataset.read(1).astype(float)
    z[z < -1000] = np.nan
    size = z.shape[0] - 1
    col, row = (np.asarray(lon) - 7.0) * size, (44.0 - np.asarray(lat)) * size
    c0, r0 = np.floor(col).astype(int), np.floor(row).astype(int)
    fc, fr = col - c0, row - r0
    return (z[r0, c0] * (1 - fc) + z[r0, c0 + 1] * fc) * (1 - fr) + (
        z[r0 + 1, c0] * (1 - fc) + z[r0 + 1, c0 + 1] * fc
    ) * fr


def near_sea(directory, east, north):
    """Within 1.5 m of water: the sea is set to 0 m whatever SRTM says there."""
    near = np.zeros(len(east), bool)
    for de, dn in ((1.5, 1.5), (1.5, -1.5), (-1.5, 1.5), (-1.5, -1.5)):
        near |= ground_hits_in(
            directory, "terrain-water", np.clip(east + de, -249.99, 249.99), np.clip(north + dn, -249.99, 249.99)
        )
    return near


def test_twenty_times_fewer_ground_triangles(monaco_bounded_dir, monaco_dir):
    assert ground_triangles(monaco_bounded_dir) * 20 <= ground_triangles(monaco_dir)
    terrain = json.loads((monaco_bounded_dir / "terrain" / "scene_info.json").read_text())
    assert terrain["terrain_tolerance_m"] == TOLERANCE_M
    assert (
        json.loads((monaco_bounded_dir / "provenance.json").read_text())["assumptions"]["terrain_tolerance_m"]
        == TOLERANCE_M
    )


def test_one_surface_with_holes_exactly_under_buildings(monaco_bounded_dir):
    frame = rt.scene_frame(rt.load_scene(monaco_bounded_dir))
    footprints = grounded_footprints(monaco_bounded_dir, frame)
    rng = np.random.default_rng(11)
    east, north = rng.uniform(-249.9, 249.9, (2, 200_000))
    # the GeoJSON rounds to 1e-9 degrees (0.1 mm): leave out points that close to an outline
    clear = shapely.distance(shapely.points(east, north), footprints.boundary) > 2e-3
    inside = shapely.contains_xy(footprints, east, north)
    hits = ground_hits(monaco_bounded_dir, east[clear], north[clear])
    assert np.all(hits[~inside[clear]] == 1), "outside buildings every vertical ray meets the ground once"
    assert np.all(hits[inside[clear]] == 0), "no ground is hidden under a building"
    assert np.all(ground_hits(monaco_bounded_dir, east, north, under_buildings=True) == 1), (
        "the cut-out fills the holes"
    )
    assert inside.mean() > 0.2


def test_no_cracks_and_nothing_outside_the_square(monaco_bounded_dir):
    assert_one_conforming_ground(monaco_bounded_dir, 250.0)


def test_every_dem_sample_within_the_tolerance(monaco_bounded_dir):
    """The mesh against the SRTM read independently, at every vertex of the 1 m terrain grid."""
    scene = rt.load_scene(monaco_bounded_dir)
    frame = rt.scene_frame(scene)
    east, north = Grid.spanning(250.0, 1.0).vertex_coordinates()
    lon, lat, h = frame.to_geographic(east, north, rt.terrain_elevation(scene, east, north))
    dem = srtm(lon, lat)
    error = np.abs(h - dem)[~near_sea(monaco_bounded_dir, east, north) & np.isfinite(dem)]
    assert len(error) > 200_000
    # float32 vertices: 1e-4 m at these heights
    assert error.max() <= TOLERANCE_M + 1e-3, error.max()
    assert np.percentile(error, 50) < TOLERANCE_M / 2


def test_between_samples_within_the_tolerance_plus_the_grid_interpolation(monaco_bounded_dir):
    scene = rt.load_scene(monaco_bounded_dir)
    frame = rt.scene_frame(scene)
    east, north = np.random.default_rng(5).uniform(-240, 240, (2, 5000))
    lon, lat, h = frame.to_geographic(east, north, rt.terrain_elevation(scene, east, north))
    error = np.abs(h - srtm(lon, lat))[~near_sea(monaco_bounded_dir, east, north)]
    # a linear 1 m triangle cuts a kink of the bilinear DEM by < 0.1 m (test_monaco, full grid)
    assert np.nanmax(error) < TOLERANCE_M + 0.1


def test_sea_at_zero_and_classes_follow_the_full_grid(monaco_bounded_dir, monaco_dir):
    scene = rt.load_scene(monaco_bounded_dir)
    frame = rt.scene_frame(scene)
    footprints = grounded_footprints(monaco_bounded_dir, frame)
    east, north = np.random.default_rng(9).uniform(-249, 249, (2, 50_000))
    keep = ~shapely.contains_xy(footprints.buffer(0.01), east, north)
    east, north = east[keep], north[keep]
    water = ground_hits_in(monaco_bounded_dir, "terrain-water", east, north)
    _, _, h = frame.to_geographic(east, north, rt.terrain_elevation(scene, east, north))
    assert water.sum() > 100 and np.all(np.abs(h[water]) < 0.01), "the harbour (the only water here) sits at 0 m"
    agree = np.mean(
        [
            np.mean(
                ground_hits_in(monaco_bounded_dir, name, east, north) == ground_hits_in(monaco_dir, name, east, north)
            )
            for name in TERRAIN
        ]
    )
    # borders are exact here and 1 m staircases in the full grid: they differ within a cell of a border
    assert agree > 0.97, agree


def test_walls_reach_below_the_ground_and_bottoms_are_left_out(monaco_bounded_dir):
    scene = rt.load_scene(monaco_bounded_dir)
    frame = rt.scene_frame(scene)
    wall = read_ply(monaco_bounded_dir / "meshes" / "buildings-wall.ply")
    checked = 0
    for feature in buildings(monaco_bounded_dir):
        props = feature["properties"]
        if props["min_height_m"] > 0:
            continue
        outline = to_local(shapely.geometry.shape(feature["geometry"]), frame)
        east, north = shapely.get_coordinates(shapely.segmentize(outline.boundary, 0.2)).T
        ground = rt.terrain_elevation(scene, np.clip(east, -250, 250), np.clip(north, -250, 250))
        assert props["base_z_m"] < ground.min(), props["id"]
        w0, w1 = props["wall_faces"]
        normals = np.cross(*(wall.vertices[wall.faces[w0:w1, i]] - wall.vertices[wall.faces[w0:w1, 0]] for i in (1, 2)))
        assert np.all(np.abs(normals[:, 2]) < 1e-6 * np.linalg.norm(normals, axis=1)), "walls only, no bottom cap"
        checked += 1
    assert checked > 200


def test_cut_and_whole_tin_triangles_share_every_vertex_off_the_millimetre_grid(tmp_path, monkeypatch):
    """Monaco at 1.3 m, a spacing of 500 / 385 m: the TIN's vertices are snapped to the 1 mm grid the cuts use."""
    from owrt.compile import compile_scene
    from owrt.geometry import ground
    from owrt.spec import make_spec

    made, error_bounded = [], ground.error_bounded
    monkeypatch.setattr(
        ground, "error_bounded", lambda grid, *args: made.append((grid, error_bounded(grid, *args))) or made[-1][1]
    )
    compile_scene(make_spec(**{**monaco_options(), "terrain_resolution_m": 1.3}), cache_dir=tmp_path)
    ((grid, mesh),) = made
    assert grid.spacing_m * 1000 % 1 > 1e-3, "a spacing that is no whole number of millimetres"
    vertices, faces = mesh.vertices, mesh.faces
    assert len(np.unique(vertices[:, :2], axis=0)) == len(vertices), "one vertex (one z) per xy"
    area = tin.cross_2d(*(vertices[faces[:, i], :2] - vertices[faces[:, 0], :2] for i in (1, 2))) / 2
    assert area.min() > 0 and area.sum() == pytest.approx(500.0**2)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    key, back = edges @ [len(vertices), 1], edges[:, ::-1] @ [len(vertices), 1]
    assert len(np.unique(key)) == len(key), "no edge is used twice in one direction (no overlaps)"
    a, b = (vertices[edges[~np.isin(key, back), i], :2] for i in (0, 1))
    on_side = ((np.abs(a[:, 0]) == 250.0) & (a[:, 0] == b[:, 0])) | ((np.abs(a[:, 1]) == 250.0) & (a[:, 1] == b[:, 1]))
    assert on_side.all(), "every edge but the square's border is shared by two faces: no T-junctions, no cracks"
    assert len(np.unique(mesh.codes)) == 4 and mesh.under_buildings.any()
