"""A regular triangulated grid: the terrain mesh and the measurement surface share its layout."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely

from owrt.geometry.mesh import Mesh


@dataclasses.dataclass
class Grid:
    """``cells`` x ``cells`` squares of ``spacing_m`` from (``origin_m``, ``origin_m``), two triangles each.

    ``heights_m[i, j]`` is z at east = origin + j * spacing, north = origin + i * spacing (rows
    run south to north, columns west to east). Cell k = i * cells + j holds triangles 2k =
    (v00, v01, v11) and 2k + 1 = (v00, v11, v10), counter-clockwise seen from above.
    """

    origin_m: float
    spacing_m: float
    cells: int
    heights_m: np.ndarray

    @classmethod
    def spanning(cls, radius_m: float, resolution_m: float) -> Grid:
        """A flat grid that spans [-radius_m, radius_m]^2 exactly, spacing at most ``resolution_m``."""
        cells = max(1, math.ceil(round(2 * radius_m / resolution_m, 9)))
        return cls(-radius_m, 2 * radius_m / cells, cells, np.zeros((cells + 1, cells + 1)))

    @classmethod
    def covering(cls, radius_m: float, cell_size_m: float) -> Grid:
        """A flat grid of exactly ``cell_size_m`` from the south-west corner, ceil(2r / cell) cells a side."""
        cells = max(1, math.ceil(round(2 * radius_m / cell_size_m, 9)))
        return cls(-radius_m, cell_size_m, cells, np.zeros((cells + 1, cells + 1)))

    def axis_m(self) -> np.ndarray:
        """Vertex coordinates along one axis, west to east (and south to north)."""
        return self.origin_m + np.arange(self.cells + 1) * self.spacing_m

    def vertex_coordinates(self) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) of every vertex, flattened row by row."""
        east, north = np.meshgrid(self.axis_m(), self.axis_m())
        return east.ravel(), north.ravel()

    def faces(self) -> np.ndarray:
        """All triangles in cell order, two per cell."""
        n = self.cells
        i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        v00 = (i * (n + 1) + j).ravel()
        v01, v10, v11 = v00 + 1, v00 + n + 1, v00 + n + 2
        return np.stack([np.stack([v00, v01, v11], 1), np.stack([v00, v11, v10], 1)], 1).reshape(-1, 3)

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) of every cell's centre, in cell order."""
        axis = self.axis_m()[:-1] + self.spacing_m / 2
        east, north = np.meshgrid(axis, axis)
        return east.ravel(), north.ravel()

    def face_centroids(self) -> tuple[np.ndarray, np.ndarray]:
        """(east, north) of every triangle's centroid, in face order."""
        axis = self.axis_m()[:-1]
        east, north = np.meshgrid(axis, axis)
        s = self.spacing_m
        east = np.stack([east.ravel() + 2 * s / 3, east.ravel() + s / 3], 1).ravel()
        north = np.stack([north.ravel() + s / 3, north.ravel() + 2 * s / 3], 1).ravel()
        return east, north

    def faces_in(self, geometry, block_cells: int = 16) -> np.ndarray:
        """Boolean mask (face order) of the triangles whose centroid lies in ``geometry``.

        Blocks of ``block_cells`` squared cells that lie wholly inside or outside are decided at
        once; only the centroids of blocks that the border crosses are tested one by one.
        """
        n, b = self.cells, block_cells
        blocks = -(-n // b)
        inside = np.zeros((blocks * b, blocks * b, 2), dtype=bool)  # [row, column, lower/upper triangle]
        if not geometry.is_empty:
            shapely.prepare(geometry)
            edges = self.origin_m + np.arange(blocks + 1) * b * self.spacing_m
            rows, cols = np.meshgrid(np.arange(blocks), np.arange(blocks), indexing="ij")
            boxes = shapely.box(edges[cols], edges[rows], edges[cols + 1], edges[rows + 1])
            whole = shapely.contains_properly(geometry, boxes)
            inside[:] = np.repeat(np.repeat(whole, b, axis=0), b, axis=1)[:, :, None]
            offsets = (np.arange(b) + np.array([[2 / 3], [1 / 3]])) * self.spacing_m  # [lower, upper] centroid offsets
            for r, c in zip(*np.nonzero(shapely.intersects(geometry, boxes) & ~whole)):
                east = edges[c] + offsets[:, None, :]  # (2, 1, b): along columns
                north = edges[r] + offsets[::-1, :, None]  # (2, b, 1): lower triangles sit at 1/3, upper at 2/3
                hit = shapely.contains_xy(geometry, *np.broadcast_arrays(east, north))
                inside[r * b : (r + 1) * b, c * b : (c + 1) * b] = np.moveaxis(hit, 0, -1)
        return inside[:n, :n].ravel()

    def face_vertices(self, faces: np.ndarray) -> np.ndarray:
        """Boolean mask (flattened) of the vertices of the triangles ``faces`` marks (a mask in face order)."""
        n = self.cells
        lower, upper = faces.reshape(n, n, 2).transpose(2, 0, 1)
        either = lower | upper
        vertices = np.zeros((n + 1, n + 1), dtype=bool)
        vertices[:-1, :-1] |= either  # v00 of both triangles
        vertices[1:, 1:] |= either  # v11 of both
        vertices[:-1, 1:] |= lower  # v01
        vertices[1:, :-1] |= upper  # v10
        return vertices.ravel()

    def mesh(self) -> Mesh:
        east, north = self.vertex_coordinates()
        return Mesh(np.column_stack([east, north, self.heights_m.ravel()]), self.faces())

    def height_at(self, east, north) -> np.ndarray:
        """z of the triangulated surface at (east, north), exactly as the mesh has it."""
        s, n, z = self.spacing_m, self.cells, self.heights_m
        u = (np.asarray(east, float) - self.origin_m) / s
        v = (np.asarray(north, float) - self.origin_m) / s
        j = np.clip(np.floor(u).astype(int), 0, n - 1)
        i = np.clip(np.floor(v).astype(int), 0, n - 1)
        fx, fy = u - j, v - i
        z00, z01, z10, z11 = z[i, j], z[i, j + 1], z[i + 1, j], z[i + 1, j + 1]
        lower = z00 + fx * (z01 - z00) + fy * (z11 - z01)
        upper = z00 + fy * (z10 - z00) + fx * (z11 - z10)
        return np.where(fy <= fx, lower, upper)

    def lowest_near(self, polygons, distance_m: float, ceiling) -> np.ndarray:
        """Per polygon, the lowest z of the vertices within ``distance_m`` of it, or its ``ceiling`` where lower.

        Only the vertices under the polygon's grown bounding box and below its ceiling are looked at.
        """
        polygons, ceiling = np.asarray(polygons, dtype=object), np.asarray(ceiling, float)
        axis = self.axis_m()
        owner, rows, cols = points_in_boxes(axis, shapely.bounds(polygons).reshape(-1, 4), distance_m)
        low = self.heights_m[rows, cols] < ceiling[owner]
        owner, rows, cols = owner[low], rows[low], cols[low]
        grown, need = np.empty(len(polygons), dtype=object), np.zeros(len(polygons), bool)
        need[owner] = True
        grown[need] = shapely.buffer(polygons[need], distance_m, quad_segs=16)
        shapely.prepare(grown[need])
        near = shapely.contains_xy(grown[owner], axis[cols], axis[rows])
        lowest = ceiling.copy()
        np.minimum.at(lowest, owner[near], self.heights_m[rows[near], cols[near]])
        return lowest


def points_in_boxes(axis: np.ndarray, bounds: np.ndarray, grow_m: float = 0.0) -> tuple[np.ndarray, ...]:
    """Every point (axis[row], axis[column]) of a square lattice inside each box, row by row.

    ``bounds`` holds a (west, south, east, north) box per row, grown by ``grow_m``; returns
    (owner, rows, columns): the box index and the lattice indices of each such point.
    """
    c0, r0 = np.searchsorted(axis, bounds[:, :2] - grow_m, side="left").T
    c1, r1 = np.searchsorted(axis, bounds[:, 2:] + grow_m, side="right").T
    width = np.maximum(c1 - c0, 0)
    sizes = width * np.maximum(r1 - r0, 0)
    owner = np.repeat(np.arange(len(bounds)), sizes)
    k = np.arange(sizes.sum()) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    return owner, r0[owner] + k // width[owner], c0[owner] + k % width[owner]
