"""The ground mesh: the full grid, or an error-bounded TIN with class borders and outlines as edges.

The error-bounded ground is the TIN of :mod:`owrt.geometry.tin` (every grid vertex within the
tolerance of it), its vertices on a 1 mm grid, cut along the class borders (water, pavement,
vegetation, simplified to half the grid spacing), the sea and the building footprints. Only the
TIN triangles within ``NEAR_M`` of those lines are cut: their edges and the lines are noded
together on the 1 mm grid, the faces between them are triangulated without new vertices
(constrained Delaunay), and each vertex takes its height from the TIN triangle it lies in. The
other triangles are kept whole. Every face lies inside one TIN triangle, so the surface is the
TIN's (but at the coast, where the sea's vertices are set to sea level), and neighbours share
every vertex on their common edges: no T-junctions, no cracks. Snap rounding on the 1 mm grid
puts a vertex only at a TIN vertex or within 0.71 mm of a line, and on an edge only where the
edge passes within 0.71 mm of it: an edge of a triangle kept whole, over ``NEAR_M`` from every
line, gains none.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from owrt.geometry import tin
from owrt.geometry.footprints import GRID_M
from owrt.geometry.grid import Grid
from owrt.geometry.surfaces import GROUND_CLASSES, classify

MIN_AREA_M2 = 1e-9  # triangles flatter than this (collinear noded points) are left out
NEAR_M = 2 * GRID_M  # TIN triangles this close to a line are cut: over twice the 1 mm pixel's half-diagonal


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
    return GroundMesh(grid.mesh().vertices, faces, classify(*grid.face_centroids(), polygons), np.zeros(len(faces), bool))


def error_bounded(
    grid: Grid, tolerance_m: float, polygons: dict[str, BaseGeometry], sea: BaseGeometry,
    footprints: BaseGeometry, sea_z, region: BaseGeometry,
) -> GroundMesh:
    """The TIN of ``grid`` at ``tolerance_m``, cut along class borders, the sea and ``footprints``.

    ``sea_z(east, north)`` is z of 0 m above sea level in the scene frame: vertices of faces at
    sea are set to it. Faces inside ``footprints`` are flagged ``under_buildings``.
    """
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:  # GEOS cuts the regions while pydelatin runs
        relief_job = pool.submit(tin.simplify, grid.heights_m, tolerance_m)
        sea, footprints, regions = _regions(grid, polygons, sea, footprints, region)
        relief = relief_job.result()
    used, relief = np.unique(relief, return_inverse=True)  # only the TIN's vertices, numbered anew
    relief = relief.reshape(-1, 3)
    axis, side = _on_grid(grid.axis_m()), grid.cells + 1
    xy, z = np.column_stack([axis[used % side], axis[used // side]]), grid.heights_m.ravel()[used]
    borders = [g.boundary for g in (footprints, sea, *regions.values()) if not g.is_empty]
    triangles = shapely.polygons(xy[relief])
    tree = shapely.STRtree(triangles)
    cut = np.zeros(len(relief), bool)
    cut[tree.query(_segments(borders), predicate="dwithin", distance=NEAR_M)[1]] = True
    cells, inner, cell_host = _cells(xy, relief, cut, tree, borders)
    piece_corners, cell = shapely.get_coordinates(shapely.constrained_delaunay_triangles(cells), return_index=True)
    piece_corners, cell = piece_corners.reshape(-1, 4, 2)[:, :3], cell[::4]  # closed triangles: 4 points each

    # a face not cut lies in one region (none is within NEAR_M of it): its classes are read at its
    # centroid; a cell's at an interior point; both against the very geometries whose borders were
    # noded (not the unsnapped ones, which differ by up to 0.5 mm)
    whole = np.flatnonzero(~cut)
    corners = np.concatenate([xy[relief[whole]], piece_corners])
    host = np.concatenate([whole, cell_host[cell]])
    code, at_sea, under = _classes(*np.concatenate([xy[relief[whole]].mean(axis=1), inner]).T, regions, sea, footprints)
    face_at = np.concatenate([np.arange(len(whole)), len(whole) + cell])  # where each face's classes were read

    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    cross = tin.cross_2d(b - a, c - a)
    keep = np.abs(cross) / 2 >= MIN_AREA_M2
    corners, host, face_at = corners[keep], host[keep], face_at[keep]
    corners[cross[keep] < 0] = corners[cross[keep] < 0][:, [0, 2, 1]]
    corners = corners.reshape(-1, 2)
    mm = np.round(corners * round(1 / GRID_M)).astype(np.int64)  # on the 1 mm grid: one key per xy
    _, one, inverse = np.unique(mm[:, 0] << 32 | mm[:, 1] & 0xFFFFFFFF, return_index=True, return_inverse=True)
    vertices_xy, faces = corners[one], inverse.reshape(-1, 3)
    first = np.full(len(vertices_xy), len(faces.ravel()))
    np.minimum.at(first, faces.ravel(), np.arange(faces.size))
    vz = tin.plane_z(xy, z, relief[host[first // 3]], vertices_xy)  # the TIN triangle of its first face
    sea_vertex = np.zeros(len(vertices_xy), bool)
    sea_vertex[faces[at_sea[face_at]].ravel()] = True
    vz[sea_vertex] = sea_z(vertices_xy[sea_vertex, 0], vertices_xy[sea_vertex, 1])
    return GroundMesh(np.column_stack([vertices_xy, vz]), faces, code[face_at], under[face_at])


def _regions(grid: Grid, polygons: dict[str, BaseGeometry], sea: BaseGeometry, footprints: BaseGeometry,
             region: BaseGeometry) -> tuple[BaseGeometry, BaseGeometry, dict[str, BaseGeometry]]:
    """The sea, the footprints and each class where it wins (outside footprints), simplified, clipped, on the 1 mm grid."""
    sea = shapely.set_precision(shapely.simplify(sea, border_simplification_m(grid)).intersection(region), GRID_M)
    footprints = shapely.set_precision(footprints.intersection(region), GRID_M)
    regions, higher = {}, shapely.Polygon()
    for kind in reversed(GROUND_CLASSES[1:]):  # water, pavement, vegetation: later classes win
        own = polygons.get(kind)
        if own is not None and not own.is_empty:
            own = shapely.simplify(own, border_simplification_m(grid)).intersection(region)
            regions[kind] = shapely.difference(shapely.difference(own, higher), footprints, grid_size=GRID_M)
            higher = shapely.union(higher, own)
    return sea, footprints, regions


def _on_grid(xy: np.ndarray) -> np.ndarray:
    """``xy`` rounded to ``GRID_M`` exactly as GEOS rounds at that grid size (a multiple times 1 / ``GRID_M``)."""
    per_m = round(1 / GRID_M)
    return np.round(xy * per_m) / per_m


def _segments(lines: list[BaseGeometry]) -> np.ndarray:
    """Every segment of ``lines`` as a two-point line."""
    coordinates, part = shapely.get_coordinates(shapely.get_parts(lines), return_index=True)
    joined = np.flatnonzero(part[1:] == part[:-1])
    return shapely.linestrings(np.stack([coordinates[joined], coordinates[joined + 1]], axis=1))


def _cells(xy: np.ndarray, faces: np.ndarray, cut: np.ndarray, tree: shapely.STRtree, borders: list[BaseGeometry]):
    """The ``cut`` ``faces`` cut along ``borders``: the cells, an interior point of each, the face each lies in.

    ``tree`` holds all faces. Only the cut ones are noded, so a hole in them (faces not cut,
    inside a ring of cut ones) comes out as a cell too: it is left out.
    """
    lines = [*_edges(xy, faces[cut]), *borders]
    noded = shapely.unary_union(shapely.GeometryCollection(lines), grid_size=GRID_M)
    cells = shapely.get_parts(shapely.polygonize([noded]))
    inner = shapely.point_on_surface(cells)
    cell, face = tree.query(inner, predicate="intersects")
    cell, first = np.unique(cell[cut[face]], return_index=True)
    return cells[cell], shapely.get_coordinates(inner[cell]), face[cut[face]][first]


def _classes(east, north, regions, sea, footprints):
    """Class code, at-sea and under-a-building flags at each point."""
    code = classify(east, north, regions)
    at_sea, under = (shapely.contains_xy(g, east, north) if not g.is_empty else np.zeros(len(east), bool)
                     for g in (sea, footprints))
    return code, at_sea, under


def _edges(xy: np.ndarray, faces: np.ndarray):
    """Each edge of ``faces`` once, as a line."""
    pairs = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1).astype(np.int64)
    _, one = np.unique(pairs[:, 0] << 32 | pairs[:, 1], return_index=True)
    return shapely.linestrings(xy[pairs[one].ravel()].reshape(-1, 2, 2))
