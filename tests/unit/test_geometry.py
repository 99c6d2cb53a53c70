"""Pure geometry: closed outward prisms, footprint repair, the terrain grid, the sea side."""

import numpy as np
import pytest
import shapely
from hypothesis import example, given, settings
from hypothesis import strategies as st
from shapely.geometry import LineString, Polygon

from owrt.geometry.buildings import extrude, resolve_heights
from owrt.geometry.footprints import repair, square
from owrt.geometry.grid import Grid
from owrt.geometry.mesh import Mesh, open_edge_count, signed_volume
from owrt.geometry.sea import sea_area
from owrt.geometry.surfaces import GROUND_CLASSES, class_polygons, classify, road_width_m
from owrt.records import BuildingRecord, SurfaceRecord
from owrt.sources import parse_length_m
from owrt.sources.dem import fill_voids


def star(n: int, radii: list[float], hole: float | None) -> Polygon:
    angles = np.linspace(0, 2 * np.pi, n, endpoint=False)
    outer = [(r * np.cos(a), r * np.sin(a)) for a, r in zip(angles, radii)]
    holes = [] if hole is None else [[(hole * np.cos(a), hole * np.sin(a)) for a in angles[::-1]]]
    return Polygon(outer, holes)


@settings(max_examples=60, deadline=None)
@given(
    st.integers(3, 24).flatmap(lambda n: st.tuples(st.just(n), st.lists(st.floats(5, 30), min_size=n, max_size=n))),
    st.booleans(),
    st.floats(-50, 50),
    st.floats(1, 200),
)
def test_extruded_prism_is_closed_and_outward(shape, with_hole, base, height):
    n, radii = shape
    polygon = star(n, radii, 2.0 if with_hole else None)
    [clean], _ = repair(polygon)
    mesh, roof = extrude(clean, base, base + height)
    assert open_edge_count(mesh.faces) == 0
    assert signed_volume(mesh) == pytest.approx(clean.area * height, rel=1e-9)
    normals = mesh.face_normals()
    assert np.all(normals[roof][:, 2] > 0)
    # walls are vertical and face away from the footprint interior
    wall = ~roof & (np.abs(normals[:, 2]) < 1e-9)
    centres = mesh.vertices[mesh.faces[wall]].mean(axis=1)
    outside = shapely.points(
        centres[:, :2] + 1e-3 * normals[wall][:, :2] / np.linalg.norm(normals[wall][:, :2], axis=1)[:, None]
    )
    assert not shapely.contains(clean, outside).any()


def test_repair_fixes_bow_tie_duplicates_and_drops_slivers():
    bow_tie = Polygon([(0, 0), (10, 10), (10, 0), (0, 10)])
    parts, changed = repair(bow_tie)
    assert changed and len(parts) == 2 and sum(p.area for p in parts) == pytest.approx(50)
    duplicated = Polygon([(0, 0), (0, 0), (10, 0), (10, 0.0000001), (10, 10), (0, 10)])
    [part], _ = repair(duplicated)
    assert len(part.exterior.coords) == 5
    sliver = Polygon([(0, 0), (40, 0), (40, 0.2), (0, 0.2)])
    assert repair(sliver) == ([], True)
    courtyard = star(8, [20] * 8, 8.0)
    [kept], changed = repair(courtyard)
    assert not changed and len(kept.interiors) == 1
    mesh, _ = extrude(kept, 0, 10)
    assert open_edge_count(mesh.faces) == 0


def test_heights_from_tag_levels_or_class():
    tagged = resolve_heights(BuildingRecord("a", None, height_m=21.0, levels=2), 3.0)
    assert (tagged.height_m, tagged.height_source) == (21.0, "height")
    levels = resolve_heights(BuildingRecord("b", None, levels=4, min_level=1), 3.0)
    assert (levels.height_m, levels.height_source, levels.min_height_m) == (12.0, "levels", 3.0)
    house = resolve_heights(BuildingRecord("c", None, building_class="house"), 3.0)
    assert (house.height_m, house.height_source) == (6.0, "class_default")


@pytest.mark.parametrize(
    ("text", "metres"),
    [("12", 12.0), ("12.5 m", 12.5), ("3,5", 3.5), ("40 ft", 12.192), ("40'", 12.192), ("tall", None), ("-3", None)],
)
def test_parse_length(text, metres):
    assert parse_length_m(text) == (pytest.approx(metres) if metres is not None else None)


def test_grid_height_is_the_mesh_surface():
    rng = np.random.default_rng(1)
    grid = Grid(-10.0, 5.0, 4, rng.normal(0, 5, (5, 5)))
    mesh = grid.mesh()
    assert np.allclose(grid.height_at(mesh.vertices[:, 0], mesh.vertices[:, 1]), mesh.vertices[:, 2])
    assert np.all(mesh.face_normals()[:, 2] > 0)
    # inside each triangle the height is the barycentric mix of its corners
    weights = rng.dirichlet([1, 1, 1], size=len(mesh.faces))
    corners = mesh.vertices[mesh.faces]
    points = np.einsum("fk,fkd->fd", weights, corners)
    assert np.allclose(grid.height_at(points[:, 0], points[:, 1]), points[:, 2])
    east, north = grid.face_centroids()
    assert np.allclose(np.column_stack([east, north]), corners.mean(axis=1)[:, :2])


def test_sea_lies_right_of_the_coastline():
    region = square(100.0)
    # walking north along x = 20: land (left) is west, sea (right) is east
    coast = LineString([(20, -150), (20, 150)])
    sea, _ = sea_area([coast], [], region)
    assert sea.area == pytest.approx(80 * 200)
    assert sea.contains(shapely.Point(60, 0)) and not sea.contains(shapely.Point(-60, 0))
    reversed_sea, _ = sea_area([LineString(coast.coords[::-1])], [], region)
    assert reversed_sea.area == pytest.approx(120 * 200)
    island = LineString([(0, 0), (0, 30), (-30, 30), (-30, 0), (0, 0)])  # counter-clockwise: land inside
    assert sea_area([island], [], region)[0].area == pytest.approx(200 * 200 - 900)
    lagoon = LineString(island.coords[::-1])  # clockwise: the sea is inside
    assert sea_area([lagoon], [], region)[0].area == pytest.approx(900)


def test_road_width_sources_and_class_priority():
    assert road_width_m(SurfaceRecord("a", "road", None, "primary", width_m=7.0)) == (7.0, "width")
    assert road_width_m(SurfaceRecord("b", "road", None, "primary", lanes=2)) == (6.5, "lanes")
    assert road_width_m(SurfaceRecord("c", "road", None, "footway")) == (2.0, "class_default")
    polygons = {
        "vegetation": shapely.box(0, 0, 10, 10),
        "pavement": shapely.box(5, 0, 10, 10),
        "water": shapely.box(8, 0, 10, 10),
    }
    assert classify(np.array([1, 6, 9, 20.0]), np.array([5, 5, 5, 5.0]), polygons).tolist() == [1, 2, 3, 0]


def test_fill_voids_uses_neighbours_and_counts():
    z = np.arange(25, dtype=float).reshape(5, 5)
    void = np.zeros_like(z, dtype=bool)
    void[2, 2] = void[0, 0] = True
    filled, count = fill_voids(z, void)
    assert count == 2
    assert filled[2, 2] == pytest.approx(12.0)  # mean of a linear ramp's neighbours
    assert not np.isnan(filled).any()


def test_mesh_concat_keeps_meshes_apart():
    a, _ = extrude(shapely.box(0, 0, 1, 1), 0, 1)
    b, _ = extrude(shapely.box(5, 5, 6, 6), 0, 2)
    both = Mesh.concat([a, b])
    assert open_edge_count(both.faces) == 0
    assert signed_volume(both) == pytest.approx(3.0)


def test_unpaved_roads_stay_bare_ground():
    region = square(50.0)
    paved = SurfaceRecord("p", "road", LineString([(-60, 0), (60, 0)]), "residential", road_surface="asphalt")
    gravel = SurfaceRecord("g", "road", LineString([(0, -60), (0, 60)]), "track", road_surface="gravel")
    polygons, counts, _ = class_polygons([paved, gravel], region)
    assert polygons["pavement"].area == pytest.approx(100 * 6.0)
    assert counts["unpaved_road_count"] == 1


@settings(max_examples=20, deadline=None)
@given(st.integers(2, 60), st.floats(0.05, 2.0), st.integers(0, 2**31 - 1))
def test_tin_is_conforming_and_within_tolerance(n, tolerance, seed):
    from owrt.geometry.tin import simplify

    rng = np.random.default_rng(seed)
    heights = np.cumsum(np.cumsum(rng.normal(0, 0.3, (n + 1, n + 1)), 0), 1)
    faces = simplify(heights, tolerance)
    xs, ys = np.meshgrid(np.arange(n + 1), np.arange(n + 1))
    mesh = Mesh(np.column_stack([xs.ravel(), ys.ravel(), heights.ravel()]).astype(float), faces)
    normals = mesh.face_normals()
    assert np.all(normals[:, 2] > 0) and np.isclose(normals[:, 2].sum() / 2, n * n)
    # every grid vertex lies within the tolerance of the face that covers it
    for face in faces:
        corners = mesh.vertices[face]
        lo, hi = corners[:, :2].min(0).astype(int), corners[:, :2].max(0).astype(int)
        px, py = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        a, b, c = corners
        d = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        wb = ((px - a[0]) * (c[1] - a[1]) - (py - a[1]) * (c[0] - a[0])) / d
        wc = ((b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0])) / d
        inside = (wb >= -1e-9) & (wc >= -1e-9) & (wb + wc <= 1 + 1e-9)
        plane = a[2] + wb * (b[2] - a[2]) + wc * (c[2] - a[2])
        assert np.all(np.abs(plane - heights[py, px])[inside] <= tolerance + 1e-9)
    # interior edges pair up (no T-junctions)
    assert open_edge_count(faces) == sum(
        1 for f in faces for i in range(3) if _on_boundary(mesh.vertices[f[i]], mesh.vertices[f[(i + 1) % 3]], n)
    )


def test_a_spike_left_by_make_valid_is_no_ground_class():
    """make_valid turns a polygon with a spike into a polygon and a line: only the area is kept."""
    from owrt.geometry.ground import error_bounded

    region = square(16.0)
    spiky = Polygon([(0, 0), (8, 0), (8, 8), (0, 8), (0, 4), (-6, 4), (0, 4)])
    assert shapely.make_valid(spiky).geom_type == "GeometryCollection"
    polygons, _, sea = class_polygons([SurfaceRecord("v", "vegetation", spiky)], region)
    assert polygons["vegetation"].geom_type in ("Polygon", "MultiPolygon")
    assert polygons["vegetation"].area == pytest.approx(64.0)
    grid = Grid.spanning(16.0, 1.0)
    ground = error_bounded(grid, 0.1, polygons, sea, shapely.Polygon(), lambda e, n: np.zeros(len(e)), region)
    vegetation = ground.codes == GROUND_CLASSES.index("vegetation")
    assert Mesh(ground.vertices, ground.faces[vegetation]).face_normals()[:, 2].sum() / 2 == pytest.approx(64.0)


def test_a_sliver_that_collapses_on_the_1mm_grid_keeps_its_class_border():
    """A 0.3 mm strip becomes a line on the 1 mm grid: the region is then a collection, which has no
    boundary; its polygon's border must still cut the ground (Monaco 1000 m had 6,300 m2 of bare ground
    as vegetation so)."""
    from owrt.geometry.ground import error_bounded

    region = square(16.0)
    vegetation = shapely.union(shapely.box(0, 0, 8, 8), shapely.box(8, 4, 12, 4.0003))
    assert shapely.difference(vegetation, shapely.box(-9, -9, -8, -8), grid_size=1e-3).geom_type == "GeometryCollection"
    grid = Grid.spanning(16.0, 1.0)  # flat: the TIN alone is two triangles
    ground = error_bounded(
        grid,
        0.1,
        {"vegetation": vegetation},
        shapely.Polygon(),
        shapely.box(-9, -9, -8, -8),
        lambda e, n: np.zeros(len(e)),
        region,
    )
    kept = ground.codes == GROUND_CLASSES.index("vegetation")
    assert Mesh(ground.vertices, ground.faces[kept]).face_normals()[:, 2].sum() / 2 == pytest.approx(64.0, abs=1e-6)


@pytest.mark.parametrize("seed", [25, 58, 141, 177, 0, 1])
def test_float32_keeps_the_ground_whole_4_km_from_the_centre(seed):
    """Class corners a hair from grid vertices, 4 km out where float32 steps are 0.5 mm: CDT's crossings
    micrometres apart must not leave a face flat or turned over once written. Seeds 25, 58, 141 and 177
    did when only one end of the sliver's shortest edge could move."""
    from owrt.geometry.ground import error_bounded

    rng = np.random.default_rng(seed)
    origin, side = 4000.0, 32.0
    grid = Grid(origin, 1.0, 32, rng.normal(size=(33, 33)))
    polygons = {}
    for kind in ("vegetation", "pavement", "water"):
        corners = [
            np.round(origin + rng.uniform(0, side, (int(rng.integers(3, 7)), 2))) + rng.normal(0, 1e-4, (1, 2))
            for _ in range(4)
        ]
        parts = shapely.get_parts(shapely.union_all([shapely.make_valid(Polygon(c)) for c in corners]))
        polygons[kind] = shapely.union_all(parts[shapely.get_type_id(parts) == 3])
    region = shapely.box(origin, origin, origin + side, origin + side)
    ground = error_bounded(grid, 0.1, polygons, Polygon(), Polygon(), lambda e, n: np.zeros(len(e)), region)
    xy, index = np.unique(ground.vertices[:, :2].astype(np.float32), axis=0, return_inverse=True)
    faces = index.ravel()[ground.faces]
    mesh = Mesh(np.column_stack([xy, np.zeros(len(xy))]).astype(float), faces)
    area = mesh.face_normals()[:, 2] / 2
    assert np.all(area > 0) and area.sum() == pytest.approx(side**2, rel=1e-9)
    assert open_edge_count(faces) == sum(
        1 for f in faces for i in range(3) if _on_boundary(xy[f[i]], xy[f[(i + 1) % 3]], origin + side, origin=origin)
    )


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.05, 1.0))
@example(425, 1.0)  # water and sea simplified apart: a face in the one but not the other
def test_error_bounded_ground_is_cut_along_borders_and_footprints(seed, tolerance):
    from owrt.geometry.grid import Grid
    from owrt.geometry.ground import error_bounded
    from owrt.geometry.surfaces import classify

    rng = np.random.default_rng(seed)
    grid = Grid.spanning(32.0, 1.0)
    grid.heights_m = np.cumsum(np.cumsum(rng.normal(0, 0.05, grid.heights_m.shape), 0), 1)
    region = shapely.box(-32, -32, 32, 32)
    blobs = [shapely.Point(*rng.uniform(-30, 30, 2)).buffer(rng.uniform(2, 12)) for _ in range(4)]
    polygons = {
        "vegetation": blobs[0].intersection(region),
        "pavement": shapely.union(blobs[1], blobs[2]).intersection(region),
        "water": blobs[3].intersection(region),
    }
    sea = blobs[3].intersection(shapely.box(-32, -32, 32, 0))
    footprints = shapely.box(*rng.uniform(-30, -5, 2), *rng.uniform(5, 30, 2)).difference(blobs[3])
    east, north = grid.vertex_coordinates()
    grid.heights_m[
        shapely.contains_xy(sea.buffer(1.5), east, north).reshape(grid.heights_m.shape)
    ] = -7.0  # as compile sets the sea
    ground = error_bounded(grid, tolerance, polygons, sea, footprints, lambda e, n: np.full(len(e), -7.0), region)
    mesh = Mesh(ground.vertices, ground.faces)
    area = mesh.face_normals()[:, 2] / 2
    assert np.all(area > 0) and area.sum() == pytest.approx(64 * 64)
    centroid = mesh.vertices[ground.faces].mean(1)
    simplified = {k: shapely.simplify(g, grid.spacing_m / 2) for k, g in polygons.items()}
    sea = simplified["water"].intersection(sea.buffer(grid.spacing_m / 2 + 1e-3))  # the water near the sea is sea
    borders = shapely.union_all([g.boundary for g in (*simplified.values(), sea, footprints)])
    clear = shapely.distance(borders, shapely.points(centroid[:, :2])) > 1e-3  # lines are noded on a 1 mm grid
    under = shapely.contains_xy(footprints, centroid[:, 0], centroid[:, 1])
    assert np.array_equal(ground.under_buildings[clear], under[clear])
    ground_classes = clear & ~under  # classes are not cut under buildings
    assert np.array_equal(ground.codes[ground_classes], classify(*centroid[ground_classes, :2].T, simplified))
    at_sea = clear & shapely.contains_xy(sea, centroid[:, 0], centroid[:, 1])
    assert np.all(mesh.vertices[ground.faces[at_sea], 2] == -7.0)
    # interior edges pair up across classes and footprints: no T-junctions
    assert open_edge_count(ground.faces) == sum(
        1
        for f in ground.faces
        for i in range(3)
        if _on_boundary(mesh.vertices[f[i]], mesh.vertices[f[(i + 1) % 3]], 32.0, origin=-32.0)
    )
    # away from the sea every grid vertex lies within the tolerance of the surface
    land = ~shapely.contains_xy(sea.buffer(1.5), east, north)
    assert np.all(np.abs(_surface_z(mesh, east, north) - grid.heights_m.ravel())[land] <= tolerance + 1e-9)


def _surface_z(mesh: Mesh, east: np.ndarray, north: np.ndarray) -> np.ndarray:
    """z of the (single-valued) triangulated surface at each point, found by barycentric search."""
    z = np.full(len(east), np.nan)
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    for k, (x, y) in enumerate(zip(east, north)):
        d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        wb = ((x - a[:, 0]) * (c[:, 1] - a[:, 1]) - (y - a[:, 1]) * (c[:, 0] - a[:, 0])) / d
        wc = ((b[:, 0] - a[:, 0]) * (y - a[:, 1]) - (b[:, 1] - a[:, 1]) * (x - a[:, 0])) / d
        inside = np.nonzero((wb >= -1e-7) & (wc >= -1e-7) & (wb + wc <= 1 + 1e-7))[0]
        f = inside[0]
        z[k] = a[f, 2] + wb[f] * (b[f, 2] - a[f, 2]) + wc[f] * (c[f, 2] - a[f, 2])
    return z


def _on_boundary(p, q, n, origin=0.0):
    """Whether the edge p-q runs along a side of the square [origin, n]^2."""
    return (p[0] == q[0] and p[0] in (origin, n)) or (p[1] == q[1] and p[1] in (origin, n))


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 90), st.floats(0.3, 3.0), st.integers(1, 9), st.integers(0, 2**16))
def test_faces_in_equals_testing_every_centroid(cells, spacing_m, block_cells, seed):
    """Block culling gives exactly the centroid test, for any block size, holes and parts included."""
    rng = np.random.default_rng(seed)
    grid = Grid(-cells * spacing_m / 2, spacing_m, cells, np.zeros((cells + 1, cells + 1)))
    half = cells * spacing_m / 2
    blobs = [shapely.Point(*rng.uniform(-half, half, 2)).buffer(rng.uniform(0.1, 0.6) * half) for _ in range(3)]
    geometry = shapely.union_all(blobs[:2]).difference(blobs[2])
    assert np.array_equal(grid.faces_in(geometry, block_cells), shapely.contains_xy(geometry, *grid.face_centroids()))


@settings(max_examples=30, deadline=None)
@given(st.integers(1, 40), st.floats(0.0, 1.0), st.integers(0, 2**16))
def test_face_vertices_are_the_vertices_of_the_marked_faces(cells, fraction, seed):
    grid = Grid.spanning(cells / 2, 1.0)
    marked = np.random.default_rng(seed).random(2 * cells * cells) < fraction
    expected = np.zeros((cells + 1) ** 2, bool)
    expected[grid.faces()[marked].ravel()] = True
    assert np.array_equal(grid.face_vertices(marked), expected)
