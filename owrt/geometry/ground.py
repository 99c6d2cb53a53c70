"""The ground mesh: the full grid, or an error-bounded TIN with class borders and outlines as edges.

The error-bounded ground is the TIN of :mod:`owrt.geometry.tin` (every grid vertex within the
tolerance of it), cut along the class borders (water, pavement, vegetation, simplified to half
the grid spacing), the sea and the building footprints. All of them go into one constrained
Delaunay triangulation (CDT, through ``pythoncdt``) as constraint edges: the TIN's vertices and
edges and the borders, noded among themselves on the 1 mm grid. CDT adds a vertex where a border
crosses a TIN edge, so every face lies inside one TIN triangle and inside one class, and
neighbours share every vertex on their common edges: no T-junctions, no cracks. A vertex takes
its height from the TIN triangle it lies in, so the surface is the TIN's (but at the coast, where
the sea's vertices are set to sea level). The mesh is then made safe for the PLYs' float32:
crossings it cannot tell apart become one vertex, and the rare sliver it would turn over is
collapsed (tests/integration/helpers.assert_one_conforming_ground checks the files as written).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from owrt.errors import GeometryError
from owrt.geometry import tin
from owrt.geometry.footprints import GRID_M, polygon_parts
from owrt.geometry.grid import Grid
from owrt.geometry.surfaces import GROUND_CLASSES, classify

# a vertex this close to a constraint edge counts as on it: CDT routes the edge through it instead of computing a
# crossing that rounding may put outside the edge's triangles (CDT scales it by the edge's length, as orient2d is)
ON_EDGE_M = 1e-9
SUPER_TRIANGLE = 3  # CDT's first vertices, around the input
BOX_SLACK_M = 1e-6  # a crossing that rounding puts a hair outside its TIN triangle still finds it
BORDER_SLACK_M = 1e-6  # a vertex this close to the square's side lies on it


def border_simplification_m(grid: Grid) -> float:
    """How far class borders and the sea may move when simplified: half the grid spacing."""
    return grid.spacing_m / 2


@dataclasses.dataclass
class GroundMesh:
    """Vertices (N, 3), counter-clockwise faces (M, 3), a class code and an under-a-building flag per face."""

    vertices: np.ndarray
    faces: np.ndarray
    codes: np.ndarray
    under_buildings: np.ndarray


def full_grid(grid: Grid, polygons: dict[str, BaseGeometry]) -> GroundMesh:
    """Two triangles per grid cell, each of the class at its centroid; the ground under buildings is kept."""
    faces = grid.faces()
    return GroundMesh(
        grid.mesh().vertices, faces, classify(*grid.face_centroids(), polygons), np.zeros(len(faces), bool)
    )


def error_bounded(
    grid: Grid,
    tolerance_m: float,
    polygons: dict[str, BaseGeometry],
    sea: BaseGeometry,
    footprints: BaseGeometry,
    sea_z,
    region: BaseGeometry,
) -> GroundMesh:
    """The TIN of ``grid`` at ``tolerance_m``, cut along class borders, the sea and ``footprints``.

    ``sea_z(east, north)`` is z of 0 m above sea level in the scene frame: vertices of faces at
    sea are set to it. Faces inside ``footprints`` are flagged ``under_buildings``.
    """
    import pythoncdt  # imported here: only the error-bounded ground needs it

    # GEOS cuts the regions while pydelatin runs: in part only, pydelatin holds the GIL (Monaco 1000 m: 2.0 s, not 2.2)
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
        relief_job = pool.submit(tin.simplify, grid.heights_m, tolerance_m)
        sea, footprints, regions = _regions(grid, polygons, sea, footprints, region)
        borders = [g.boundary for g in (footprints, sea, *regions.values()) if not g.is_empty]
        borders = shapely.unary_union(shapely.GeometryCollection(borders), grid_size=GRID_M)  # noded on 1 mm
        relief = relief_job.result()
    used, relief = np.unique(relief, return_inverse=True)  # only the TIN's vertices, numbered anew
    relief = relief.reshape(-1, 3)
    axis, side = _on_grid(grid.axis_m()), grid.cells + 1
    xy, z = np.column_stack([axis[used % side], axis[used // side]]), grid.heights_m.ravel()[used]
    points, edges = _constraints(xy, relief, borders)
    triangulation = pythoncdt.Triangulation(
        pythoncdt.VertexInsertionOrder.AUTO, pythoncdt.IntersectingConstraintEdges.TRY_RESOLVE, ON_EDGE_M
    )
    try:
        triangulation.insert_vertices(points)
        triangulation.insert_edges(edges)
    except RuntimeError as exc:  # CDT's own errors
        raise GeometryError(f"the ground triangulation failed: {exc}") from exc
    vertices = triangulation.vertices_array()[SUPER_TRIANGLE:]  # CDT's own triangle around them all comes first
    vertices_xy = np.column_stack([vertices["x"], vertices["y"]])
    faces = triangulation.triangles_array()["vertices"].astype(np.int64)  # counter-clockwise
    faces = faces[(faces >= SUPER_TRIANGLE).all(axis=1)] - SUPER_TRIANGLE  # cheaper than CDT's erase_super_triangle

    vz = np.empty(len(vertices_xy))
    vz[: len(xy)] = z  # the TIN's own vertices come first, in their order
    added = vertices_xy[len(xy) :]  # border vertices and crossings: on the plane of the TIN triangle they lie in
    vz[len(xy) :] = tin.plane_z(xy, z, relief[_containing(xy, relief, added)], added)
    code, at_sea, under = _classes(*vertices_xy[faces].mean(axis=1).T, regions, sea, footprints)
    sea_vertex = np.zeros(len(vertices_xy), bool)
    sea_vertex[faces[at_sea].ravel()] = True
    vz[sea_vertex] = sea_z(vertices_xy[sea_vertex, 0], vertices_xy[sea_vertex, 1])
    vertices = np.column_stack([vertices_xy, vz])
    return GroundMesh(*_as_float32_holds_it(vertices, faces, code, under, grid.axis_m()[[0, -1]]))


def _regions(
    grid: Grid, polygons: dict[str, BaseGeometry], sea: BaseGeometry, footprints: BaseGeometry, region: BaseGeometry
) -> tuple[BaseGeometry, BaseGeometry, dict[str, BaseGeometry]]:
    """The sea, the footprints and each class where it wins (outside footprints), simplified, clipped, on the 1 mm grid.

    The sea is the part of the water region within the simplification distance of the sea: along
    the coast its border is the water's own, not a second line simplified differently beside it
    (two such lines a few micrometres apart cut slivers that float32 turns over).
    """
    tolerance_m = border_simplification_m(grid)
    footprints = _areas(shapely.set_precision(footprints.intersection(region), GRID_M))
    regions, higher = {}, shapely.Polygon()
    for kind in reversed(GROUND_CLASSES[1:]):  # water, pavement, vegetation: later classes win
        own = polygons.get(kind)
        if own is not None and not own.is_empty:
            own = shapely.simplify(own, tolerance_m).intersection(region)
            regions[kind] = _areas(shapely.difference(shapely.difference(own, higher), footprints, grid_size=GRID_M))
            higher = shapely.union(higher, own)
    if not sea.is_empty:  # the water holds the sea (surfaces.class_polygons)
        sea = _areas(
            shapely.intersection(regions.get("water", Polygon()), sea.buffer(tolerance_m + GRID_M), grid_size=GRID_M)
        )
    return sea, footprints, regions


def _areas(geometry: BaseGeometry) -> Polygon | MultiPolygon:
    """The polygons of ``geometry``: an overlay on the 1 mm grid may leave a collapsed sliver as a line, and a
    collection has no boundary to cut along."""
    return geometry if isinstance(geometry, (Polygon, MultiPolygon)) else MultiPolygon(polygon_parts(geometry))


def _on_grid(xy: np.ndarray) -> np.ndarray:
    """``xy`` rounded to ``GRID_M`` exactly as GEOS rounds at that grid size (a multiple times 1 / ``GRID_M``)."""
    per_m = round(1 / GRID_M)
    return np.round(xy * per_m) / per_m


def _constraints(xy: np.ndarray, faces: np.ndarray, borders: BaseGeometry) -> tuple[np.ndarray, np.ndarray]:
    """The CDT's input: points (the ``xy`` first, unchanged, then the border vertices) and edges (TIN and borders).

    Every point is on the 1 mm grid: a border vertex on a TIN vertex becomes that vertex.
    """
    coordinates, part = shapely.get_coordinates(shapely.get_parts(borders), return_index=True)
    points = np.concatenate([xy, coordinates])
    mm = np.round(points * round(1 / GRID_M)).astype(np.int64)
    _, first, index = np.unique(mm[:, 0] << 32 | mm[:, 1] & 0xFFFFFFFF, return_index=True, return_inverse=True)
    order = np.argsort(first)  # numbered in order of first appearance: the TIN's vertices keep their numbers
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    index = rank[index.ravel()]
    joined = np.flatnonzero(part[1:] == part[:-1]) + len(xy)  # each border segment's first point
    edges = np.sort(
        np.concatenate(
            [faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]], np.column_stack([index[joined], index[joined + 1]])]
        ),
        axis=1,
    )
    keys = np.unique(edges[edges[:, 0] != edges[:, 1]] @ np.array([1 << 32, 1]))
    edges = np.column_stack([keys >> 32, keys & 0xFFFFFFFF]).astype(np.uintc)
    return np.ascontiguousarray(points[first[order]]), edges


def _containing(xy: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """For each point the face (of ``xy``, counter-clockwise) it lies in, or the one it lies least outside of."""
    corners = xy[faces]
    lower, upper = corners.min(axis=1), corners.max(axis=1)
    boxes = shapely.box(
        lower[:, 0] - BOX_SLACK_M, lower[:, 1] - BOX_SLACK_M, upper[:, 0] + BOX_SLACK_M, upper[:, 1] + BOX_SLACK_M
    )
    point, face = shapely.STRtree(boxes).query(shapely.points(points))
    a, b, c = (corners[face, i] for i in range(3))
    at = points[point]
    inside = np.minimum(
        np.minimum(tin.cross_2d(b - a, at - a), tin.cross_2d(c - b, at - b)), tin.cross_2d(a - c, at - c)
    )
    order = np.lexsort((-inside, point))  # per point, the most inside first
    first = np.diff(point[order], prepend=-1) != 0
    found = np.full(len(points), -1)
    found[point[order][first]] = face[order][first]
    if np.any(found < 0):
        raise GeometryError(f"{np.sum(found < 0)} ground vertices lie in no terrain triangle")
    return found


def _as_float32_holds_it(vertices: np.ndarray, faces: np.ndarray, code: np.ndarray, under: np.ndarray, sides_m):
    """The mesh as the PLYs' float32 holds it: vertices it cannot tell apart (crossings micrometres apart) made one,
    the faces that leaves without area dropped, the slivers it turns over collapsed, unused vertices left out."""
    xy32 = vertices[:, :2].astype(np.float32) + np.float32(0)  # -0 is 0
    _, one, index = np.unique(
        np.ascontiguousarray(xy32).view(np.uint64).ravel(), return_index=True, return_inverse=True
    )
    faces = index.ravel()[faces]
    kept = ~_repeats_a_vertex(faces)
    faces, code, under = faces[kept], code[kept], under[kept]
    kept = _collapse_turned(xy32[one].astype(float), faces, sides_m)
    used, faces = np.unique(faces[kept], return_inverse=True)
    return vertices[one[used]], faces.reshape(-1, 3), code[kept], under[kept]


def _collapse_turned(xy: np.ndarray, faces: np.ndarray, sides_m) -> np.ndarray:
    """Faces kept after an edge of each face that ``xy`` (float32's) flattens or turns over is collapsed (in place).

    Two borders that meet at a hair's angle cross a TIN edge micrometres apart; rounded to float32
    the slivers between the two crossings can turn over (Monaco 2000 m: 2 of 307,000 faces).
    Merging the two ends of one of the sliver's edges, the shortest first, either way round,
    removes it and its twin; a merge is made only where no other face then turns over and no
    vertex leaves the square's sides (``sides_m``: their low and high coordinate). A sliver no merge
    mends is left (none on our data).
    """
    kept = np.ones(len(faces), bool)
    on_border = (np.abs(xy[:, :, None] - np.asarray(sides_m)) < BORDER_SLACK_M).any(axis=(1, 2))  # the square's sides
    for face in np.flatnonzero(_twice_area(xy, faces) <= 0):
        if not kept[face] or _twice_area(xy, faces[face : face + 1])[0] > 0:
            continue  # gone or mended with an earlier one
        f = faces[face].copy()
        for k in np.argsort([np.hypot(*(xy[f[(k + 1) % 3]] - xy[f[k]])) for k in range(3)]):
            if any(
                _merged(xy, faces, kept, stay, go)
                for stay, go in ((f[k], f[(k + 1) % 3]), (f[(k + 1) % 3], f[k]))
                if not on_border[go]
            ):
                break
    return kept


def _merged(xy: np.ndarray, faces: np.ndarray, kept: np.ndarray, stay: int, go: int) -> bool:
    """Merge vertex ``go`` into ``stay`` (in place) unless a face would then turn over; whether it was."""
    rows = np.flatnonzero(kept & (faces == go).any(axis=1))
    merged = np.where(faces[rows] == go, stay, faces[rows])
    flat = _repeats_a_vertex(merged)
    if not np.all(_twice_area(xy, merged[~flat]) > 0):
        return False
    faces[rows], kept[rows[flat]] = merged, False
    return True


def _repeats_a_vertex(faces: np.ndarray) -> np.ndarray:
    return (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 2] == faces[:, 0])


def _twice_area(xy: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Twice the signed area of each face, positive counter-clockwise."""
    corners = xy[faces]
    return tin.cross_2d(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])


def _classes(east, north, regions, sea, footprints):
    """Class code, at-sea and under-a-building flags at each point."""
    code = classify(east, north, regions)
    at_sea, under = (
        shapely.contains_xy(g, east, north) if not g.is_empty else np.zeros(len(east), bool) for g in (sea, footprints)
    )
    return code, at_sea, under
