"""A regular triangulated grid: the terrain mesh and the measurement surface share its layout."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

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
    def spanning(cls, radius_m: float, resolution_m: float) -> "Grid":
        """A flat grid that spans [-radius_m, radius_m]^2 exactly, spacing at most ``resolution_m``."""
        cells = max(1, math.ceil(round(2 * radius_m / resolution_m, 9)))
        return cls(-radius_m, 2 * radius_m / cells, cells, np.zeros((cells + 1, cells + 1)))

    @classmethod
    def covering(cls, radius_m: float, cell_size_m: float) -> "Grid":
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

    def vertex_mask_near(self, polygon, distance_m: float) -> np.ndarray:
        """Boolean mask (flattened) of vertices within ``distance_m`` of ``polygon``."""
        import shapely

        west, south, east, north = polygon.bounds
        axis = self.axis_m()
        cols = np.nonzero((axis >= west - distance_m) & (axis <= east + distance_m))[0]
        rows = np.nonzero((axis >= south - distance_m) & (axis <= north + distance_m))[0]
        mask = np.zeros((self.cells + 1, self.cells + 1), dtype=bool)
        if len(cols) and len(rows):
            ee, nn = np.meshgrid(axis[cols], axis[rows])
            grown = polygon.buffer(distance_m)
            mask[np.ix_(rows, cols)] = shapely.contains_xy(grown, ee, nn)
        return mask.ravel()
