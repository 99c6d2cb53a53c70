"""Error-bounded terrain: a right-triangulated irregular network (RTIN) over a 2^k grid.

Longest-edge bisection of the square's two halves, split where the surface needs it:
a triangle stays whole only when every grid vertex it covers lies within ``tolerance_m`` of its
plane (checked exactly, not just at the hypotenuse midpoints). Neighbours share the midpoint
that decides a split, which keeps the mesh conforming: no T-junctions, no cracks.
"""

from __future__ import annotations

import numpy as np


def hierarchy(cells: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(a, b, c) integer (column, row) corners per level: a-b the hypotenuse, c the right angle.

    Level 0 halves the square; the children of triangle i of a level are 2i and 2i + 1.
    """
    a = np.array([[0, 0], [cells, cells]])
    b = np.array([[cells, cells], [0, 0]])
    c = np.array([[cells, 0], [0, cells]])
    levels = [(a, b, c)]
    while True:
        a, b, c = levels[-1]
        if np.abs(a - b).max() <= 1:  # legs of one cell: the leaves
            return levels
        m = (a + b) // 2
        levels.append((np.stack([a, c], 1).reshape(-1, 2), np.stack([c, b], 1).reshape(-1, 2),
                       np.stack([m, m], 1).reshape(-1, 2)))


def simplify(heights_m: np.ndarray, tolerance_m: float) -> np.ndarray:
    """Faces as flat vertex indices, counter-clockwise from above; ``heights_m`` is (cells + 1)^2, cells = 2^k."""
    cells = heights_m.shape[0] - 1
    if cells & (cells - 1):
        raise ValueError("the grid must have 2^k cells a side")
    z = heights_m.ravel()
    levels = hierarchy(cells)

    def index(p: np.ndarray) -> np.ndarray:
        return p[:, 1] * (cells + 1) + p[:, 0]

    forced = np.zeros(z.size)
    while True:
        errors = _propagate(levels, z, forced, index)
        faces, violations = _extract(levels, errors, z, tolerance_m, index)
        if not violations:
            return faces
        for level, triangles in violations:  # split these too, and (by propagation) all they touch
            a, b, _ = levels[level]
            forced[index((a[triangles] + b[triangles]) // 2)] = np.inf


def _propagate(levels, z, forced, index) -> np.ndarray:
    """Per-vertex split errors, bottom-up: a midpoint carries the worst error beneath it (martini)."""
    errors = forced.copy()
    for level in range(len(levels) - 2, -1, -1):
        a, b, _ = levels[level]
        m = index((a + b) // 2)
        error = np.abs(z[m] - (z[index(a)] + z[index(b)]) / 2)
        if level + 1 < len(levels) - 1:
            ca, cb, _ = levels[level + 1]
            error = np.maximum(error, errors[index((ca + cb) // 2)].reshape(-1, 2).max(axis=1))
        np.maximum.at(errors, m, error)
    return errors


def _extract(levels, errors, z, tolerance_m, index):
    """Split top-down where the shared midpoint error exceeds the tolerance; check what stays whole."""
    faces, violations = [], []
    active = np.arange(2)
    for level, (a, b, c) in enumerate(levels):
        a, b, c = a[active], b[active], c[active]
        if level == len(levels) - 1:
            keep = np.ones(len(active), dtype=bool)
        else:
            keep = errors[index((a + b) // 2)] <= tolerance_m
        if keep.any():
            bad = _over_tolerance(a[keep], b[keep], c[keep], z, tolerance_m, index) if level < len(levels) - 1 else None
            if bad is not None and bad.any():
                violations.append((level, active[keep][bad]))
            tri = np.stack([index(a[keep]), index(b[keep]), index(c[keep])], 1)
            cross = (b[keep] - a[keep])[:, 0] * (c[keep] - a[keep])[:, 1] - (b[keep] - a[keep])[:, 1] * (c[keep] - a[keep])[:, 0]
            tri[cross < 0] = tri[cross < 0][:, [0, 2, 1]]
            faces.append(tri)
        split = active[~keep]
        active = np.stack([2 * split, 2 * split + 1], 1).ravel()
    return np.concatenate(faces), violations


def _over_tolerance(a, b, c, z, tolerance_m, index) -> np.ndarray:
    """True for triangles whose plane misses a covered grid vertex by more than the tolerance."""
    low = np.minimum(np.minimum(a, b), c)
    side = int((np.maximum(np.maximum(a, b), c) - low).max())
    cells = int(np.sqrt(z.size)) - 1
    offsets = np.stack(np.meshgrid(np.arange(side + 1), np.arange(side + 1)), -1).reshape(-1, 2)
    chunk = max(1, 2_000_000 // len(offsets))  # bounded memory
    result = np.zeros(len(a), dtype=bool)
    for start in range(0, len(a), chunk):
        s = slice(start, start + chunk)
        points = low[s, None, :] + offsets[None, :, :]
        pa, pb, pc = a[s, None, :], b[s, None, :], c[s, None, :]
        area = cross_2d(pb - pa, pc - pa)
        wa = cross_2d(pb - points, pc - points) / area
        wb = cross_2d(pc - points, pa - points) / area
        wc = 1.0 - wa - wb
        inside = (wa >= -1e-9) & (wb >= -1e-9) & (wc >= -1e-9)
        plane = wa * z[index(a[s])][:, None] + wb * z[index(b[s])][:, None] + wc * z[index(c[s])][:, None]
        grid = z[index(np.clip(points.reshape(-1, 2), 0, cells))].reshape(plane.shape)
        result[s] = (np.where(inside, np.abs(plane - grid), 0.0) > tolerance_m).any(axis=1)
    return result


def cross_2d(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the cross product of 2-D vectors (last axis)."""
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]
