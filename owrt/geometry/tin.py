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

CHUNK_VERTICES = 2_000_000  # grid vertices examined at once (bounded memory)


def simplify(heights_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Faces as flat vertex indices of the (cells + 1)^2 grid, counter-clockwise from above.

    Only the triangles that are new in an iteration are checked again: a triangle that survives
    a re-triangulation keeps its worst vertex and error.
    """
    if not tolerance_m >= 0:
        raise GeometryError(f"tolerance must be >= 0 m, got {tolerance_m!r}")
    cells = heights_m.shape[0] - 1
    z = heights_m.ravel()
    col, row = np.meshgrid(np.arange(cells + 1, dtype=float), np.arange(cells + 1, dtype=float))
    points = np.column_stack([col.ravel(), row.ravel()])  # grid units: exact, and the same at any spacing
    chosen = np.zeros(len(z), dtype=bool)
    chosen[[0, cells, cells * (cells + 1), len(z) - 1]] = True
    known_keys, known_worst, known_error = _keys(np.zeros((0, 3), np.int64)), np.zeros(0, np.int64), np.zeros(0)
    while True:
        used = np.nonzero(chosen)[0]
        faces = used[Delaunay(points[used]).simplices]
        keys = _keys(faces)
        worst, error = _carried_over(keys, known_keys, known_worst, known_error)
        new = np.isnan(error)
        worst[new], error[new] = _worst_vertices(cells, z, faces[new])
        over = error > tolerance_m
        if not over.any():
            return _counter_clockwise(points, faces)
        adding = worst[over][~chosen[worst[over]]]
        if not len(adding):  # Qhull left out a vertex it was given: the loop would never end
            raise GeometryError("the terrain triangulation dropped grid vertices")
        chosen[adding] = True
        known_keys, known_worst, known_error = keys, worst, error


def _keys(faces: np.ndarray) -> np.ndarray:
    """One comparable value per face, the same for the same three vertices in any order."""
    return np.ascontiguousarray(np.sort(faces, axis=1).astype(np.int64)).view(np.dtype((np.void, 24))).ravel()


def _carried_over(keys, known_keys, known_worst, known_error):
    """Worst vertex and error of faces that existed before; -1 and NaN for new ones."""
    worst, error = np.full(len(keys), -1, np.int64), np.full(len(keys), np.nan)
    if len(known_keys):
        order = np.argsort(known_keys)
        at = np.minimum(np.searchsorted(known_keys[order], keys), len(order) - 1)
        same = known_keys[order][at] == keys
        worst[same], error[same] = known_worst[order][at][same], known_error[order][at][same]
    return worst, error


def _worst_vertices(cells: int, z: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid vertex farthest from each face's plane, among those it covers, and that distance."""
    worst, error = np.zeros(len(faces), np.int64), np.zeros(len(faces))
    side = cells + 1
    corners = np.stack([faces % side, faces // side], axis=-1).astype(float)  # (faces, 3, [col, row])
    low = corners.min(axis=1).astype(np.int64)
    width = corners[:, :, 0].max(axis=1).astype(np.int64) - low[:, 0] + 1
    counts = width * (corners[:, :, 1].max(axis=1).astype(np.int64) - low[:, 1] + 1)  # bounding-box vertices
    before = np.cumsum(counts) - counts
    start = 0
    while start < len(faces):
        end = max(start + 1, int(np.searchsorted(before, before[start] + CHUNK_VERTICES, side="left")))
        part = np.arange(start, end)
        face = np.repeat(part, counts[part])
        k = np.arange(len(face)) - (before[face] - before[start])
        at = np.column_stack([low[face, 0] + k % width[face], low[face, 1] + k // width[face]])
        vertex = at[:, 1] * side + at[:, 0]
        wa, wb = _barycentric(*(corners[face, i] for i in range(3)), at)
        inside = (wa >= -1e-9) & (wb >= -1e-9) & (1 - wa - wb >= -1e-9)
        plane = _interpolate(z, faces[face], wa, wb)
        distance = np.where(inside, np.abs(plane - z[vertex]), -1.0)
        largest = np.maximum.reduceat(distance, before[part] - before[start])
        hit = np.flatnonzero(distance == largest[face - start])
        _, first_hit = np.unique(face[hit], return_index=True)
        worst[part], error[part] = vertex[hit[first_hit]], largest
        start = end
    return worst, error


def plane_z(xy: np.ndarray, z: np.ndarray, triangles: np.ndarray, at: np.ndarray) -> np.ndarray:
    """z at ``at`` on the plane through the vertices ``triangles`` (one triangle per point)."""
    wa, wb = _barycentric(*(xy[triangles[:, i]] for i in range(3)), at)
    return _interpolate(z, triangles, wa, wb)


def _barycentric(a: np.ndarray, b: np.ndarray, c: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights of corners a and b at ``at`` (c's is 1 - both), per row."""
    area = cross_2d(b - a, c - a)
    return cross_2d(b - at, c - at) / area, cross_2d(c - at, a - at) / area


def _interpolate(z: np.ndarray, triangles: np.ndarray, wa: np.ndarray, wb: np.ndarray) -> np.ndarray:
    return wa * z[triangles[:, 0]] + wb * z[triangles[:, 1]] + (1 - wa - wb) * z[triangles[:, 2]]


def cross_2d(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-D vectors (last axis)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _counter_clockwise(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    a, b, c = (points[faces[:, i]] for i in range(3))
    flip = cross_2d(b - a, c - a) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces
