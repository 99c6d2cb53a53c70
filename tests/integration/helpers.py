"""Checks on compiled scene directories that read the written files back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from owrt.geometry.mesh import Mesh
from owrt.writer import read_ply

TERRAIN = ("terrain-ground", "terrain-vegetation", "terrain-pavement", "terrain-water")


def info(directory: Path) -> dict:
    return json.loads((directory / "scene_info.json").read_text())


def buildings(directory: Path) -> list[dict]:
    return json.loads((directory / "buildings.geojson").read_text())["features"]


def building_meshes(directory: Path):
    """(feature, closed mesh of its walls and roof with shared vertices merged) per building."""
    if not (directory / "meshes" / "buildings-wall.ply").exists():
        return
    wall = read_ply(directory / "meshes" / "buildings-wall.ply")
    roof = read_ply(directory / "meshes" / "buildings-roof.ply")
    for feature in buildings(directory):
        props = feature["properties"]
        w0, w1 = props["wall_faces"]
        r0, r1 = props["roof_faces"]
        vertices = np.concatenate([wall.vertices, roof.vertices])
        faces = np.concatenate([wall.faces[w0:w1], roof.faces[r0:r1] + len(wall.vertices)])
        unique, inverse = np.unique(vertices[np.unique(faces)], axis=0, return_inverse=True)
        remap = np.full(len(vertices), -1)
        remap[np.unique(faces)] = inverse.ravel()
        yield feature, Mesh(unique, remap[faces])


def ground_hits(directory: Path, east: np.ndarray, north: np.ndarray, max_hits: int = 4) -> np.ndarray:
    """How many times a vertical ray at each (east, north) crosses the ground meshes (Mitsuba)."""
    import mitsuba as mi

    shapes = {
        name: {"type": "ply", "filename": str(directory / "meshes" / f"{name}.ply")}
        for name in TERRAIN if (directory / "meshes" / f"{name}.ply").exists()
    }
    scene = mi.load_dict({"type": "scene", **shapes})
    top = float(scene.bbox().max.z) + 10.0
    counts = np.zeros(len(east), dtype=int)
    z = np.full(len(east), top)
    active = np.ones(len(east), dtype=bool)
    for _ in range(max_hits):
        ray = mi.Ray3f(mi.Point3f(east.astype(np.float32), north.astype(np.float32), z.astype(np.float32)),
                       mi.Vector3f(0, 0, -1))
        hit = scene.ray_intersect(ray)
        valid = np.asarray(hit.is_valid()) & active
        counts += valid
        z = np.where(valid, z - np.asarray(hit.t) - 1e-3, z)
        active = valid
    return counts
