"""Checks on compiled scene directories that read the written files back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from owrt.geometry.mesh import Mesh
from owrt.writer import read_ply

TERRAIN = ("terrain-ground", "terrain-vegetation", "terrain-pavement", "terrain-water")


def info(directory: Path) -> dict:
    return json.loads((directory / "scene_info.json").read_text())


def buildings(directory: Path) -> list[dict]:
    return json.loads((directory / "buildings.geojson").read_text())["features"]


def building_meshes(directory: Path):
    """(feature, mesh of its walls and roof with shared vertices merged, capped below if open there) per building."""
    meshes = {}
    for feature in buildings(directory):
        props = feature["properties"]
        for name in (props["wall_object"], props["roof_object"]):
            if name not in meshes:
                meshes[name] = read_ply(directory / "meshes" / f"{name}.ply")
        wall, roof = meshes[props["wall_object"]], meshes[props["roof_object"]]
        w0, w1 = props["wall_faces"]
        r0, r1 = props["roof_faces"]
        vertices = np.concatenate([wall.vertices, roof.vertices])
        faces = np.concatenate([wall.faces[w0:w1], roof.faces[r0:r1] + len(wall.vertices)])
        unique, inverse = np.unique(vertices[np.unique(faces)], axis=0, return_inverse=True)
        remap = np.full(len(vertices), -1)
        remap[np.unique(faces)] = inverse.ravel()
        yield feature, _closed_below(Mesh(unique, remap[faces]), props["base_z_m"])


def _closed_below(mesh: Mesh, base_z: float) -> Mesh:
    """A building left open below (its ground is cut out) with a fan cap over that opening.

    Asserts that every open edge lies at the base, so the cap is flat there and the signed
    volume of the capped mesh tells outward from inward.
    """
    edges = np.concatenate([mesh.faces[:, [0, 1]], mesh.faces[:, [1, 2]], mesh.faces[:, [2, 0]]])
    directed = {tuple(e) for e in edges.tolist()}
    open_edges = np.array([e for e in edges.tolist() if (e[1], e[0]) not in directed]).reshape(-1, 2)
    if not len(open_edges):
        return mesh
    assert np.allclose(mesh.vertices[open_edges.ravel(), 2], base_z, atol=2e-3), "a building is open above its base"
    centre = len(mesh.vertices)
    cap = np.column_stack([open_edges[:, 1], open_edges[:, 0], np.full(len(open_edges), centre)])
    point = [*mesh.vertices[open_edges[:, 0], :2].mean(axis=0), base_z]
    return Mesh(np.vstack([mesh.vertices, point]), np.vstack([mesh.faces, cap]))


def ground_hits(
    directory: Path, east: np.ndarray, north: np.ndarray, max_hits: int = 4, under_buildings: bool = False
) -> np.ndarray:
    """How many times a vertical ray at each (east, north) crosses the ground meshes (Mitsuba),
    with ``under_buildings`` also the ground cut out under buildings."""
    import mitsuba as mi

    files = [directory / "meshes" / f"{name}.ply" for name in TERRAIN]
    if under_buildings:
        files.append(directory / "terrain" / "under-buildings.ply")
    shapes = {f"s{i}": {"type": "ply", "filename": str(file)} for i, file in enumerate(files) if file.exists()}
    scene = mi.load_dict({"type": "scene", **shapes})
    top = float(scene.bbox().max.z) + 10.0
    counts = np.zeros(len(east), dtype=int)
    z = np.full(len(east), top)
    active = np.ones(len(east), dtype=bool)
    for _ in range(max_hits):
        ray = mi.Ray3f(
            mi.Point3f(east.astype(np.float32), north.astype(np.float32), z.astype(np.float32)), mi.Vector3f(0, 0, -1)
        )
        hit = scene.ray_intersect(ray)
        valid = np.asarray(hit.is_valid()) & active
        counts += valid
        z = np.where(valid, z - np.asarray(hit.t) - 1e-3, z)
        active = valid
    return counts


def assert_one_conforming_ground(directory: Path, radius_m: float) -> None:
    """The ground's PLYs, as float32 gives them to Mitsuba: every face counter-clockwise, no edge used twice
    one way, every edge but the square's border shared (no T-junctions, no cracks), nothing outside the square."""
    meshes = [
        read_ply(directory / "meshes" / f"{name}.ply")
        for name in TERRAIN
        if (directory / "meshes" / f"{name}.ply").exists()
    ]
    meshes.append(read_ply(directory / "terrain" / "under-buildings.ply"))
    vertices = np.concatenate([m.vertices for m in meshes])
    offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
    faces = np.concatenate([m.faces + o for m, o in zip(meshes, offsets)])
    assert np.abs(vertices[:, :2]).max() <= radius_m + 1e-4
    xy, index = np.unique(vertices[:, :2], axis=0, return_inverse=True)
    z = np.zeros(len(xy), vertices.dtype)
    z[index.ravel()] = vertices[:, 2]
    assert np.array_equal(z[index.ravel()], vertices[:, 2]), "meshes that share a vertex agree on its height"
    faces = index.ravel()[faces]
    twice_area = Mesh(np.column_stack([xy, np.zeros(len(xy))]).astype(float), faces).face_normals()[:, 2]
    assert np.all(twice_area > 0), f"{(twice_area <= 0).sum()} faces flat or turned over"
    assert twice_area.sum() / 2 == pytest.approx((2 * radius_m) ** 2, rel=1e-6)
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]).astype(np.int64)
    key, reverse = edges[:, 0] * len(xy) + edges[:, 1], edges[:, 1] * len(xy) + edges[:, 0]
    assert len(np.unique(key)) == len(key), "no edge is used twice in one direction (no overlaps)"
    a, b = xy[edges[~np.isin(key, reverse)].T]
    on_side = ((np.abs(a[:, 0]) > radius_m - 1e-4) & (a[:, 0] == b[:, 0])) | (
        (np.abs(a[:, 1]) > radius_m - 1e-4) & (a[:, 1] == b[:, 1])
    )
    assert on_side.all(), "every edge but the square's border is shared: no T-junctions, no cracks"
