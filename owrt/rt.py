"""The radio side: the only module that imports mitsuba and sionna.rt.

``load_scene`` compiles (or finds in the cache) and loads a scene as a plain
``sionna.rt.Scene``; ``scene_frame``, ``position`` and ``terrain_elevation`` put
geographic positions into it.
"""

from __future__ import annotations

import json
import os
import weakref
from pathlib import Path

import numpy as np

from owrt.compile import Progress, compile_scene
from owrt.errors import InvalidSpecError, SolverError
from owrt.frame import SceneFrame
from owrt.spec import make_spec

VARIANTS = {"cpu": "llvm_ad_mono_polarized", "cuda": "cuda_ad_mono_polarized"}
TERRAIN_OBJECTS = ("terrain-ground", "terrain-vegetation", "terrain-pavement", "terrain-water")
_scene_dirs: "weakref.WeakKeyDictionary[object, Path]" = weakref.WeakKeyDictionary()
_terrain_scenes: dict[Path, object] = {}


def select_device(device: str = "auto") -> str:
    """Set the Mitsuba variant for ``device`` ('auto', 'cuda', 'cpu') once per process; returns it.

    'auto' keeps a variant already set, else takes CUDA when Dr.Jit has it, else the LLVM (CPU)
    variant. Asking for a variant that differs from the one already set is a :class:`SolverError`.
    """
    if device not in ("auto", *VARIANTS):
        raise InvalidSpecError("device", f"must be one of 'auto', 'cuda', 'cpu', got {device!r}")
    import drjit as dr
    import mitsuba as mi

    current = mi.variant()
    if device == "auto":
        if current:
            return current
        wanted = VARIANTS["cuda"] if dr.has_backend(dr.JitBackend.CUDA) else VARIANTS["cpu"]
    else:
        wanted = VARIANTS[device]
    if current and current != wanted:
        raise SolverError(
            f"device={device!r} needs Mitsuba variant {wanted!r}, but {current!r} is already set in this process; "
            "choose the device before anything imports sionna.rt, or use a new process"
        )
    if device == "cuda" and not dr.has_backend(dr.JitBackend.CUDA):
        raise SolverError("device='cuda' was asked for, but Dr.Jit finds no CUDA device")
    mi.set_variant(wanted)
    return wanted


def load_scene(
    path: str | os.PathLike | None = None,
    *,
    latitude: float | None = None,
    longitude: float | None = None,
    radius_m: float | None = None,
    cache_dir: str | os.PathLike | None = None,
    device: str = "auto",
    progress: Progress | None = None,
    **options,
):
    """A ``sionna.rt.Scene`` from a compiled directory ``path``, or compiled from a place.

    With ``latitude``, ``longitude`` and ``radius_m`` the remaining keyword arguments are
    those of :func:`owrt.spec.make_spec` (``buildings``, ``surfaces``, ``terrain``,
    ``terrain_source``, ``material_profile``, ``terrain_resolution_m``, ...). Terrain objects
    keep their names (``terrain-ground`` ...); buildings are merged per material.
    """
    if path is None:
        if latitude is None or longitude is None or radius_m is None:
            raise InvalidSpecError("latitude", "give a compiled scene path, or latitude, longitude and radius_m")
        spec = make_spec(latitude, longitude, radius_m, **options)
        select_device(device)
        path = compile_scene(spec, cache_dir=cache_dir, progress=progress).path
    elif options or latitude is not None or longitude is not None or radius_m is not None:
        raise InvalidSpecError("path", "a compiled scene path takes no scene options")
    directory = Path(path)
    if not (directory / "scene.xml").is_file() or not (directory / "scene_info.json").is_file():
        raise InvalidSpecError("path", f"{str(path)!r} is not a compiled owrt scene directory")
    select_device(device)
    import sionna.rt

    scene = sionna.rt.load_scene(str(directory / "scene.xml"), merge_shapes=True, merge_shapes_exclude_regex=r"^mesh-terrain-")
    _scene_dirs[scene] = directory.resolve()
    return scene


def scene_path(scene) -> Path:
    """The compiled directory a scene was loaded from by :func:`load_scene`."""
    try:
        return _scene_dirs[scene]
    except KeyError:
        raise InvalidSpecError("scene", "this scene was not loaded with owrt.rt.load_scene") from None


def scene_info(scene) -> dict:
    """The scene's ``scene_info.json``."""
    return json.loads((scene_path(scene) / "scene_info.json").read_text())


def scene_frame(scene) -> SceneFrame:
    """The east-north-up frame of a loaded scene."""
    info = scene_info(scene)
    centre = info["center"]
    return SceneFrame(centre["latitude"], centre["longitude"], centre["height_m"], info["radius_m"])


def _terrain_scene(directory: Path):
    import mitsuba as mi

    if directory not in _terrain_scenes:
        info = json.loads((directory / "scene_info.json").read_text())
        shapes = {
            name: {"type": "ply", "filename": str(directory / obj["file"]), "face_normals": True}
            for name, obj in info["objects"].items() if name in TERRAIN_OBJECTS
        }
        _terrain_scenes[directory] = mi.load_dict({"type": "scene", **shapes}) if shapes else None
    return _terrain_scenes[directory]


def terrain_elevation(scene, east, north) -> np.ndarray:
    """z of the modelled ground at (east, north) in the scene frame, found by casting rays down.

    Terrain "flat" and "none" give 0; points outside the square are an error.
    """
    import mitsuba as mi

    east = np.atleast_1d(np.asarray(east, dtype=float))
    north = np.atleast_1d(np.asarray(north, dtype=float))
    radius = scene_info(scene)["radius_m"]
    if np.any(np.abs(east) > radius) or np.any(np.abs(north) > radius):
        raise InvalidSpecError("east/north", f"must lie within the scene square, |x|, |y| <= {radius:g} m")
    ground = _terrain_scene(scene_path(scene))
    if ground is None:
        return np.zeros(np.broadcast(east, north).shape)
    east, north = np.broadcast_arrays(east, north)
    top = float(ground.bbox().max.z) + 10.0
    origin = mi.Point3f(east.ravel().astype(np.float32), north.ravel().astype(np.float32), np.full(east.size, top, np.float32))
    ray = mi.Ray3f(origin, mi.Vector3f(0, 0, -1))
    hit = ground.ray_intersect(ray)
    z = np.where(np.asarray(hit.is_valid()), top - np.asarray(hit.t, dtype=float), np.nan)
    return z.reshape(east.shape)


def position(scene, *, latitude: float, longitude: float, height_agl: float = 0.0) -> list[float]:
    """[x, y, z] in the scene frame of the point ``height_agl`` metres above the modelled ground.

    The ground height under (latitude, longitude) is found in the mesh, and the point at that
    height plus ``height_agl`` is converted exactly, so ``to_geographic`` gives back the same
    latitude and longitude.
    """
    frame = scene_frame(scene)
    east, north, _ = frame.to_local(longitude, latitude)
    ground_z = float(terrain_elevation(scene, east, north)[0])
    _, _, ground_h = frame.to_geographic(east, north, ground_z)
    x, y, z = frame.to_local(longitude, latitude, float(ground_h) + float(height_agl))
    return [float(x), float(y), float(z)]
