"""The ground mesh: the full grid, or an error-bounded TIN with class borders and outlines as edges.

The error-bounded ground is the greedy Delaunay TIN of :mod:`owrt.geometry.tin` (every grid
vertex within the tolerance of it),
cut along the class borders (water, pavement, vegetation, simplified to half the grid spacing),
the sea and the building footprints: all those lines are noded together on a 1 mm grid,
the faces between them are triangulated without new vertices (constrained Delaunay), and each
vertex takes its height from the TIN triangle it lies in. Every face lies inside one TIN
triangle, so the surface is the TIN's (but at the coast, where the sea's vertices are set to
sea level), and neighbours share every vertex on their common edges: no T-junctions, no cracks.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from owrt.geometry import tin
from owrt.geometry.footprints import GRID_M
from owrt.geometry.grid import Grid
from owrt.geometry.surfaces import GROUND_CLASSES, classify

MIN_AREA_M2 = 1e-9  # triangles flatter than this (collinear noded points) are left out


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
    relief = tin.simplify(grid.heights_m, tolerance_m)
    xy = np.column_stack(grid.vertex_coordinates())
    z = grid.heights_m.ravel()
    sea = shapely.set_precision(shapely.simplify(sea, border_simplification_m(grid)).intersection(region), GRID_M)
    footprints = shapely.set_precision(footprints.intersection(region), GRID_M)
    regions, higher = {}, shapely.Polygon()  # each class where it wins, outside footprints, on the 1 mm grid
    for kind in reversed(GROUND_CLASSES[1:]):  # water, pavement, vegetation: later classes win
        own = polygons.get(kind)
        if own is not None and not own.is_empty:
            own = shapely.simplify(own, border_simplification_m(grid)).intersection(region)
            regions[kind] = shapely.difference(shapely.difference(own, higher), footprints, grid_size=GRID_M)
            higher = shapely.union(higher, own)
    borders = [region, footprints, sea, *regions.values()]
    lines = [*_edges(xy, relief), *(g.boundary for g in borders if not g.is_empty)]
    noded = shapely.unary_union(shapely.GeometryCollection(lines), grid_size=GRID_M)
    cells = shapely.get_parts(shapely.polygonize(shapely.get_parts(noded)))
    # each cell lies in one region: its classes are read at an interior point, against the very
    # geometries whose borders were noded (not the unsnapped ones, which differ by up to 0.5 mm)
    east, north = shapely.get_coordinates(shapely.point_on_surface(cells)).T
    host = shapely.STRtree(shapely.polygons(xy[relief])).query_nearest(shapely.points(east, north), all_matches=False)[1]
    cell_code = np.zeros(len(cells), dtype=np.int8)
    for kind, geometry in regions.items():
        cell_code[shapely.contains_xy(geometry, east, north)] = GROUND_CLASSES.index(kind)
    at_sea, under = (shapely.contains_xy(g, east, north) if not g.is_empty else np.zeros(len(cells), bool)
                     for g in (sea, footprints))

    triangles, cell = shapely.get_parts(shapely.constrained_delaunay_triangles(cells), return_index=True)
    corners = shapely.get_coordinates(triangles).reshape(-1, 4, 2)[:, :3]
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    cross = tin.cross_2d(b - a, c - a)
    keep = np.abs(cross) / 2 >= MIN_AREA_M2
    corners, cell = corners[keep], cell[keep]
    corners[cross[keep] < 0] = corners[cross[keep] < 0][:, [0, 2, 1]]
    vertices_xy, inverse = np.unique(corners.reshape(-1, 2), axis=0, return_inverse=True)
    faces = inverse.reshape(-1, 3)
    first = np.full(len(vertices_xy), len(faces.ravel()))
    np.minimum.at(first, faces.ravel(), np.arange(faces.size))
    owner = cell[first // 3]  # the cell of the first face using each vertex gives its height
    vz = tin.plane_z(xy, z, relief[host[owner]], vertices_xy)
    sea_vertex = np.zeros(len(vertices_xy), bool)
    sea_vertex[faces[at_sea[cell]].ravel()] = True
    vz[sea_vertex] = sea_z(vertices_xy[sea_vertex, 0], vertices_xy[sea_vertex, 1])
    return GroundMesh(np.column_stack([vertices_xy, vz]), faces, cell_code[cell], under[cell])


def _edges(xy: np.ndarray, faces: np.ndarray):
    """Each edge of ``faces`` once, as a line."""
    edges = np.unique(np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1), axis=0)
    return shapely.linestrings(xy[edges.ravel()].reshape(-1, 2, 2))

