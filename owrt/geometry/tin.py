"""Error-bounded terrain: a Delaunay TIN grown by greedy insertion of the worst grid vertex.

Start from the square's four corners; while some grid vertex lies more than ``tolerance_m``
from the triangle that covers it (every vertex is checked, exactly), add the worst vertex of
every such triangle and triangulate again. Delaunay triangulations are conforming by
construction (no T-junctions), and the greedy choice spends vertices only where the relief
needs them: 2-3 times fewer triangles than a right-triangulated irregular network (RTIN) at the
same tolerance on Monaco.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import Delaunay

from owrt.errors import GeometryError


def simplify(heights_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Faces as flat vertex indices of the (cells + 1)^2 grid, counter-clockwise from above."""
    cells = heights_m.shape[0] - 1
    z = heights_m.ravel()
    col, row = np.meshgrid(np.arange(cells + 1, dtype=float), np.arange(cells + 1, dtype=float))
    points = np.column_stack([col.ravel(), row.ravel()])  # grid units: exact, and the same at any spacing
    chosen = np.zeros(len(z), dtype=bool)
    chosen[[0, cells, cells * (cells + 1), len(z) - 1]] = True
    while True:
        used = np.nonzero(chosen)[0]
        triangulation = Delaunay(points[used])
        faces = used[triangulation.simplices]
        host = triangulation.find_simplex(points, tol=1e-6)
        if (host < 0).any():
            raise GeometryError("a grid vertex lies outside the triangulation of the square")
        error = np.abs(plane_z(points, z, faces[host], points) - z)
        over = error > tolerance_m
        if not over.any():
            return _counter_clockwise(points, faces)
        order = np.lexsort((-error, host))  # by triangle, worst first
        worst = order[np.r_[True, host[order][1:] != host[order][:-1]]]
        chosen[worst[over[worst]]] = True


def plane_z(xy: np.ndarray, z: np.ndarray, triangles: np.ndarray, at: np.ndarray) -> np.ndarray:
    """z at ``at`` on the plane through the vertices ``triangles`` (one triangle per point)."""
    pa, pb, pc = (xy[triangles[:, i]] for i in range(3))
    area = cross_2d(pb - pa, pc - pa)
    wa = cross_2d(pb - at, pc - at) / area
    wb = cross_2d(pc - at, pa - at) / area
    return wa * z[triangles[:, 0]] + wb * z[triangles[:, 1]] + (1 - wa - wb) * z[triangles[:, 2]]


def cross_2d(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-D vectors (last axis)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _counter_clockwise(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (points[faces[:, i]] for i in range(3))
    flip = cross_2d(b - a, c - a) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces
