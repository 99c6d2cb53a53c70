"""Error-bounded terrain: a TIN with every grid vertex within ``tolerance_m`` of the triangle that covers it.

The TIN is pydelatin's (a compiled greedy insertion of the worst vertex into a Delaunay
triangulation, which computes in float32); every grid vertex is then checked exactly, in
float64. Only where that check fails does the greedy loop of :func:`greedy` run, seeded with
pydelatin's vertices and the ones that failed. Delaunay triangulations are conforming by
construction (no T-junctions), and the greedy choice spends vertices only where the relief
needs them: 2-3 times fewer triangles than a right-triangulated irregular network (RTIN) at the
same tolerance on Monaco.
"""

from __future__ import annotations

import numpy as np

from owrt.errors import GeometryError

CHUNK_VERTICES = 2_000_000  # grid vertices examined at once (bounded memory)


def simplify(heights_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Faces as flat vertex indices of the (cells + 1)^2 grid, counter-clockwise from above."""
    from pydelatin import Delatin  # imported here: its package metadata look-up slows start-up

    if not tolerance_m >= 0:
        raise GeometryError(f"tolerance must be >= 0 m, got {tolerance_m!r}")
    side = heights_m.shape[0]
    rounding_m = np.finfo(np.float32).eps * np.abs(heights_m).max()  # pydelatin's float32: aim that much lower
    delatin = Delatin(heights_m, max_error=max(tolerance_m - rounding_m, 0.0))
    col, row_from_top = np.rint(delatin.vertices[:, :2]).astype(np.int64).T  # pydelatin counts rows from the top
    used = (side - 1 - row_from_top) * side + col
    faces = _counter_clockwise(side, used[delatin.triangles.astype(np.int64)])
    chosen = np.zeros(side * side, dtype=bool)
    chosen[used] = True
    if _tiles_the_square(side, faces):
        worst, error = _worst_vertices(side - 1, heights_m.ravel(), faces)
        over = error > tolerance_m
        if not over.any():
            return faces
        chosen[worst[over]] = True
    return greedy(heights_m, tolerance_m, chosen)


def greedy(heights_m: np.ndarray, tolerance_m: float, chosen: np.ndarray | None = None) -> np.ndarray:
    """The Delaunay TIN of the ``chosen`` grid vertices (default: the corners), grown by the worst vertices.

    While some grid vertex lies more than ``tolerance_m`` from the triangle that covers it, add
    the worst vertex of every such triangle and triangulate again. Only the triangles that are
    new in an iteration are checked again: a triangle that survives a re-triangulation keeps its
    worst vertex and error.
    """
    from scipy.spatial import Delaunay  # imported here: scipy slows start-up

    if not tolerance_m >= 0:
        raise GeometryError(f"tolerance must be >= 0 m, got {tolerance_m!r}")
    side = heights_m.shape[0]
    z = heights_m.ravel()
    if chosen is None:
        chosen = np.zeros(len(z), dtype=bool)
    chosen[[0, side - 1, side * (side - 1), len(z) - 1]] = True
    points = np.column_stack([np.arange(len(z)) % side, np.arange(len(z)) // side]).astype(float)  # grid units
    known_keys, known_worst, known_error = _keys(np.zeros((0, 3), np.int64)), np.zeros(0, np.int64), np.zeros(0)
    while True:
        used = np.nonzero(chosen)[0]
        faces = _counter_clockwise(side, used[Delaunay(points[used]).simplices])
        keys = _keys(faces)
        worst, error = _carried_over(keys, known_keys, known_worst, known_error)
        new = np.isnan(error)
        worst[new], error[new] = _worst_vertices(side - 1, z, faces[new])
        over = error > tolerance_m
        if not over.any():
            return faces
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


def _tiles_the_square(side: int, faces: np.ndarray) -> bool:
    """Whether the counter-clockwise ``faces`` have positive areas that add up to the grid's square."""
    twice_area = _twice_area(faces % side, faces // side)
    return bool(np.all(twice_area > 0) and twice_area.sum() == 2 * (side - 1) ** 2)


def _twice_area(col: np.ndarray, row: np.ndarray) -> np.ndarray:
    """Twice the signed area of each triangle of integer corners (F, 3), exact."""
    return (col[:, 1] - col[:, 0]) * (row[:, 2] - row[:, 0]) - (row[:, 1] - row[:, 0]) * (col[:, 2] - col[:, 0])


def _worst_vertices(cells: int, z: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The grid vertex farthest from each counter-clockwise face's plane, among those it covers, and that distance.

    A vertex covered by a face is one inside it or on its border, found exactly in integers
    (row by row, the columns between the face's edges); the distance is computed in float64.
    Faces are examined in chunks of about ``CHUNK_VERTICES`` covered vertices.
    """
    side = cells + 1
    col, row = faces % side, faces // side
    edge_points = sum(np.gcd(col[:, i] - col[:, i - 1], row[:, i] - row[:, i - 1]) for i in range(3))
    counts = (_twice_area(col, row) + edge_points) // 2 + 1  # Pick's theorem: the vertices each face covers
    before = np.cumsum(counts) - counts
    worst, error = np.zeros(len(faces), np.int64), np.zeros(len(faces))
    start = 0
    while start < len(faces):
        end = max(start + 1, int(np.searchsorted(before, before[start] + CHUNK_VERTICES, side="left")))
        part = slice(start, end)
        worst[part], error[part] = _worst_in(side, z, faces[part], col[part], row[part])
        start = end
    return worst, error


def _worst_in(side: int, z: np.ndarray, faces: np.ndarray, col: np.ndarray, row: np.ndarray):
    """:func:`_worst_vertices` of one chunk; ``col`` and ``row`` are the faces' corners (F, 3)."""
    z0 = z[faces[:, 0]]
    dc, dr, dz = col[:, 1:] - col[:, :1], row[:, 1:] - row[:, :1], z[faces[:, 1:]] - z0[:, None]
    twice_area = dc[:, 0] * dr[:, 1] - dr[:, 0] * dc[:, 1]
    slope_col = (dz[:, 0] * dr[:, 1] - dz[:, 1] * dr[:, 0]) / twice_area  # the plane's gradient
    slope_row = (dz[:, 1] * dc[:, 0] - dz[:, 0] * dc[:, 1]) / twice_area
    # one run per face and row it spans: the columns left of (or on) all three edges
    low = row.min(axis=1)
    rows = row.max(axis=1) - low + 1
    first_run = np.cumsum(rows) - rows
    face = np.repeat(np.arange(len(faces)), rows)
    at_row = np.arange(len(face)) - np.repeat(first_run - low, rows)
    first, last = col.min(axis=1)[face], col.max(axis=1)[face]
    for i in range(3):
        ci, ri, cj, rj = col[face, i], row[face, i], col[face, i - 2], row[face, i - 2]  # edge i -> i + 1
        a, t = ri - rj, (cj - ci) * (at_row - ri) + (rj - ri) * ci  # inside: a * column + t >= 0
        first = np.where(a > 0, np.maximum(first, -(t // np.where(a > 0, a, 1))), first)
        last = np.where(a < 0, np.minimum(last, t // np.where(a < 0, -a, 1)), last)
    width = np.maximum(last - first + 1, 0)
    run_begins = np.cumsum(width) - width
    run = np.repeat(np.arange(len(face)), width)
    step = np.arange(len(run)) - np.repeat(run_begins, width)
    start_z = z0[face] + (first - col[face, 0]) * slope_col[face] + (at_row - row[face, 0]) * slope_row[face]
    vertex = (at_row * side + first)[run] + step
    distance = np.abs(start_z[run] + step * slope_col[face][run] - z[vertex])
    for k in range(3):  # the corners lie on the plane: exactly, not up to rounding
        at = first_run + row[:, k] - low
        distance[run_begins[at] + col[:, k] - first[at]] = 0
    covered = np.bincount(face, weights=width, minlength=len(faces)).astype(np.int64)
    begins = np.cumsum(covered) - covered
    some = covered > 0
    largest = np.zeros(len(faces))
    largest[some] = np.maximum.reduceat(distance, begins[some])
    hit = np.flatnonzero(distance == np.repeat(largest, covered))
    owner = face[run[hit]]
    first_hit = np.r_[True, owner[1:] != owner[:-1]]  # hits come face by face
    worst = faces[:, 0].copy()
    worst[owner[first_hit]] = vertex[hit[first_hit]]
    return worst, largest


def plane_z(xy: np.ndarray, z: np.ndarray, triangles: np.ndarray, at: np.ndarray) -> np.ndarray:
    """z at ``at`` on the plane through the vertices ``triangles`` (one triangle per point)."""
    wa, wb = _barycentric(*(xy[triangles[:, i]] for i in range(3)), at)
    return wa * z[triangles[:, 0]] + wb * z[triangles[:, 1]] + (1 - wa - wb) * z[triangles[:, 2]]


def _barycentric(a: np.ndarray, b: np.ndarray, c: np.ndarray, at: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weights of corners a and b at ``at`` (c's is 1 - both), per row."""
    area = cross_2d(b - a, c - a)
    return cross_2d(b - at, c - at) / area, cross_2d(c - at, a - at) / area


def cross_2d(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-D vectors (last axis)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _counter_clockwise(side: int, faces: np.ndarray) -> np.ndarray:
    """``faces`` of the ``side`` x ``side`` grid, turned counter-clockwise from above (in place)."""
    flip = _twice_area(faces % side, faces // side) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces
