"""Triangle meshes and the checks every compiled mesh must pass."""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Mesh:
    """Vertices (N, 3) float64 in the scene frame and faces (M, 3) int, counter-clockwise seen from outside."""

    vertices: np.ndarray
    faces: np.ndarray

    @classmethod
    def empty(cls) -> Mesh:
        return cls(np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64))

    @classmethod
    def concat(cls, meshes: list[Mesh]) -> Mesh:
        """One mesh holding all of ``meshes`` (vertices are not shared between them)."""
        meshes = [m for m in meshes if len(m.faces)]
        if not meshes:
            return cls.empty()
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return cls(
            np.concatenate([m.vertices for m in meshes]),
            np.concatenate([m.faces + o for m, o in zip(meshes, offsets)]),
        )

    def face_normals(self) -> np.ndarray:
        """Unnormalised face normals (twice the area)."""
        a, b, c = (self.vertices[self.faces[:, i]] for i in range(3))
        return np.cross(b - a, c - a)


def open_edge_count(faces: np.ndarray) -> int:
    """Directed edges not balanced by as many opposite ones: 0 for a closed, consistently oriented surface.

    Two closed prisms that touch along an edge (a repaired bow-tie footprint) still count as closed.
    """
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    counts: dict[tuple[int, int], int] = {}
    for a, b in map(tuple, edges):
        counts[(a, b)] = counts.get((a, b), 0) + 1
    return sum(1 for (a, b), n in counts.items() if counts.get((b, a), 0) != n)


def signed_volume(mesh: Mesh) -> float:
    """Volume by the divergence theorem: positive when the normals point outwards."""
    a, b, c = (mesh.vertices[mesh.faces[:, i]] for i in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)
