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
from owrt.errors import GeometryError, InvalidSpecError, SolverError
from owrt.frame import SceneFrame
from owrt.spec import make_spec

VARIANTS = {"cpu": "llvm_ad_mono_polarized", "cuda": "cuda_ad_mono_polarized"}
EDGE_INSET_M = 1e-3
EDGE_OFFSETS_M = ((1e-3, 1e-3), (-1e-3, -1e-3), (1e-3, -1e-3), (-1e-3, 1e-3))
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
    network=None,
    client=None,
    **options,
):
    """A ``sionna.rt.Scene`` from a compiled directory ``path``, or compiled from a place.

    With ``latitude``, ``longitude`` and ``radius_m`` the remaining keyword arguments are
    those of :func:`owrt.spec.make_spec` (``buildings``, ``surfaces``, ``terrain``,
    ``terrain_source``, ``material_profile``, ``terrain_resolution_m``, ...). Terrain objects
    keep their names (``terrain-ground`` ...); buildings are merged per material. ``"auto"``
    layers come from ``network`` (:class:`owrt.sources.network.NetworkSources`) through the
    injected ``httpx.Client`` ``client``.
    """
    if path is None:
        if latitude is None or longitude is None or radius_m is None:
            raise InvalidSpecError("latitude", "give a compiled scene path, or latitude, longitude and radius_m")
        spec = make_spec(latitude, longitude, radius_m, **options)
        select_device(device)
        path = compile_scene(spec, cache_dir=cache_dir, progress=progress, network=network, client=client).path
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
        files = [obj["file"] for name, obj in info["objects"].items() if name in TERRAIN_OBJECTS]
        under = json.loads((directory / "terrain" / "scene_info.json").read_text()).get("under_buildings")
        shapes = {  # with the ground cut out under buildings: heights are asked for there too
            f"s{i}": {"type": "ply", "filename": str(directory / file), "face_normals": True}
            for i, file in enumerate(files + ([under["file"]] if under else []))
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
    shape = np.broadcast(east, north).shape
    radius = scene_info(scene)["radius_m"]
    if np.any(np.abs(east) > radius) or np.any(np.abs(north) > radius):
        raise InvalidSpecError("east/north", f"must lie within the scene square, |x|, |y| <= {radius:g} m")
    ground = _terrain_scene(scene_path(scene))
    if ground is None:
        return np.zeros(shape)
    inside = radius - EDGE_INSET_M  # a ray exactly on the mesh's outer edge may miss it
    east, north = (np.clip(a, -inside, inside).ravel() for a in np.broadcast_arrays(east, north))
    top = float(ground.bbox().max.z) + 10.0

    def cast(x, y):
        origin = mi.Point3f(x.astype(np.float32), y.astype(np.float32), np.full(x.size, top, np.float32))
        hit = ground.ray_intersect(mi.Ray3f(origin, mi.Vector3f(0, 0, -1)))
        return top - np.asarray(hit.t, dtype=float), np.asarray(hit.is_valid())

    z, valid = cast(east, north)
    missed = np.nonzero(~valid)[0]
    if len(missed):  # float32 rays exactly along a shared edge can slip through: average four offset rays
        found = [cast(east[missed] + dx, north[missed] + dy) for dx, dy in EDGE_OFFSETS_M]
        hits = np.array([v for _, v in found])
        z[missed] = np.sum([np.where(v, h, 0.0) for h, v in found], axis=0) / np.maximum(hits.sum(axis=0), 1)
        valid[missed] = hits.any(axis=0)
    if not valid.all():
        raise GeometryError(f"{int((~valid).sum())} vertical rays found no ground: the terrain mesh has a hole")
    return z.reshape(shape)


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


MEASUREMENT_PREFIX = "owrt-measurement-"
_radio_map_runs: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def measurement_surface(scene, *, cell_size: float, height: float = 1.5):
    """A ``mi.Mesh`` draped ``height`` metres above the modelled ground, for RadioMapSolver.

    The layout is that of :mod:`owrt.measurement` (rows south to north, cell k owns triangles
    2k and 2k + 1); the mesh and a JSON sidecar stating the layout and the cells inside
    building footprints are stored in the scene's ``measurement/`` folder.
    """
    from owrt import measurement

    directory = scene_path(scene)
    frame = scene_frame(scene)
    cell_size, height = measurement.validate(frame.radius_m, cell_size, height)
    grid = measurement.SurfaceLayout(frame.radius_m, cell_size, height, np.zeros(0, bool)).grid()
    east, north = grid.vertex_coordinates()
    limit = frame.radius_m
    ground = terrain_elevation(scene, np.clip(east, -limit, limit), np.clip(north, -limit, limit))
    grid.heights_m = (ground + height).reshape(grid.heights_m.shape)
    layout = measurement.SurfaceLayout(
        frame.radius_m, cell_size, height,
        measurement.in_building_cells(grid, measurement.building_footprints(directory, frame)),
    )
    mesh = grid.mesh()
    measurement.store(directory, layout, mesh)
    return _mitsuba_mesh(MEASUREMENT_PREFIX + layout.name, mesh)


def _mitsuba_mesh(name: str, mesh):
    import mitsuba as mi

    result = mi.Mesh(name, len(mesh.vertices), len(mesh.faces))
    params = mi.traverse(result)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(mesh.vertices, dtype=np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(mesh.faces, dtype=np.uint32).ravel())
    params.update()
    result.set_id(name)
    return result


def check_frequency(scene, frequency_hz: float) -> None:
    """Raise :class:`InvalidSpecError` when a material of the scene has no ITU model at ``frequency_hz``."""
    from sionna.rt.radio_materials.itu import ITU_MATERIALS_PROPERTIES

    try:
        frequency_hz = float(frequency_hz)
    except (TypeError, ValueError):
        raise InvalidSpecError("frequency_hz", f"must be a number, got {frequency_hz!r}") from None
    if not np.isfinite(frequency_hz) or frequency_hz <= 0:
        raise InvalidSpecError("frequency_hz", f"must be a positive number of hertz, got {frequency_hz!r}")
    ghz = frequency_hz / 1e9
    for material in sorted({o.radio_material for o in scene.objects.values()}, key=lambda m: m.name):
        ranges = ITU_MATERIALS_PROPERTIES.get(getattr(material, "itu_type", None) or "", {})
        if ranges and not any(low <= ghz <= high for low, high in ranges):
            allowed = ", ".join(f"{low:g}-{high:g} GHz" for low, high in sorted(ranges))
            raise InvalidSpecError(
                "frequency_hz", f"{ghz:g} GHz is outside the ITU-R P.2040 range of {material.name} ({allowed})"
            )


def compute_radio_map(
    scene, *, frequency_hz: float, cell_size: float, height: float = 1.5,
    samples_per_tx: int = 10**6, max_depth: int = 3, seed: int = 42, deterministic: bool = True,
    **solver_options,
):
    """Sionna's ``RadioMapSolver`` on a terrain-following :func:`measurement_surface`.

    Checks the frequency against every material first, sets ``scene.frequency``, and records
    the solver settings so that exports can state them. Returns Sionna's ``MeshRadioMap``.

    With ``deterministic`` (the default) the LLVM variant solves on one thread: the same seed
    then gives bit-identical values. Several threads add ray contributions to a cell in a varying
    order, which changes the last bits (about 1e-6 relative) and costs reproducibility for
    about half the solve time on two cores. CUDA atomics are never ordered.

    ``diffraction=True`` is refused: Sionna RT 2.2 evaluates diffraction only for planar radio
    maps (tests/integration/test_diffraction.py watches for that to change).
    """
    import drjit as dr
    import sionna.rt

    check_frequency(scene, frequency_hz)
    if solver_options.get("diffraction"):
        raise InvalidSpecError(
            "diffraction", "Sionna RT 2.2's RadioMapSolver adds no diffracted field on a terrain-following "
            "(mesh) measurement surface, so a map with diffraction=True would silently lack it; "
            "use sionna.rt.PathSolver(diffraction=True) for points"
        )
    if not scene.transmitters:
        raise InvalidSpecError("transmitters", "the scene has no transmitter")
    for field, value, low in (("samples_per_tx", samples_per_tx, 1), ("max_depth", max_depth, 0), ("seed", seed, 0)):
        if not isinstance(value, (int, np.integer)) or value < low:
            raise InvalidSpecError(field, f"must be an integer >= {low}, got {value!r}")
    scene.frequency = float(frequency_hz)
    surface = measurement_surface(scene, cell_size=cell_size, height=height)
    threads = dr.thread_count()
    try:
        if deterministic:
            dr.set_thread_count(1)
        radio_map = sionna.rt.RadioMapSolver()(
            scene, measurement_surface=surface, samples_per_tx=int(samples_per_tx), max_depth=int(max_depth),
            seed=int(seed), **solver_options,
        )
        path_gain = np.array(radio_map.path_gain.numpy(), dtype=np.float64, copy=True)
    finally:
        dr.set_thread_count(threads)
    _radio_map_runs[radio_map] = {
        "settings": {
            "frequency_hz": float(frequency_hz), "samples_per_tx": int(samples_per_tx), "max_depth": int(max_depth),
            "seed": int(seed), "cell_size_m": float(cell_size), "height_agl_m": float(height),
            "deterministic": bool(deterministic),
            **{k: v for k, v in solver_options.items() if isinstance(v, (bool, int, float, str))},
        },
        # Snapshots taken now: Sionna's own scene.render(rm_metric="rss") scales the stored path
        # gain in place when a transmitter has 30 dBm (RSS = path gain x 1 W aliases the buffer).
        "path_gain": path_gain,
        "tx_power_w": np.array([10 ** ((float(np.asarray(tx.power_dbm).ravel()[0]) - 30) / 10)
                                for tx in scene.transmitters.values()]),
        "noise_w": float(np.asarray(scene.thermal_noise_power).ravel()[0]),
    }
    return radio_map


def radio_map_run(radio_map) -> dict:
    """The settings :func:`compute_radio_map` used (empty for a map solved elsewhere)."""
    return dict(_radio_map_runs.get(radio_map, {}).get("settings", {}))


def radio_map_values(radio_map, metric: str) -> np.ndarray:
    """``path_gain`` (linear), ``rss`` (W) or ``sinr`` (linear) per [transmitter, triangle], as a copy.

    For maps from :func:`compute_radio_map` the values come from the snapshot taken at solve
    time, so nothing done to the Sionna object afterwards (rendering included) changes them.
    """
    if metric not in ("path_gain", "rss", "sinr"):
        raise InvalidSpecError("metric", f"must be one of 'path_gain', 'rss', 'sinr', got {metric!r}")
    run = _radio_map_runs.get(radio_map)
    if run is None:
        return np.array(getattr(radio_map, metric).numpy(), dtype=np.float64, copy=True)
    gain = run["path_gain"].copy()
    if metric == "path_gain":
        return gain
    rss = gain * run["tx_power_w"][:, None]
    if metric == "rss":
        return rss
    return rss / (rss.sum(axis=0, keepdims=True) - rss + run["noise_w"])


def surface_name(radio_map) -> str:
    """The stored measurement surface a radio map was solved on."""
    name = radio_map.measurement_surface.id()
    if not name.startswith(MEASUREMENT_PREFIX):
        raise InvalidSpecError("radio_map", "was not solved on an owrt.rt.measurement_surface")
    return name.removeprefix(MEASUREMENT_PREFIX)


def transmitters(scene) -> list[dict]:
    """Name, frame position, geographic position, height above ground and power of each transmitter."""
    frame = scene_frame(scene)
    result = []
    for name, tx in scene.transmitters.items():
        x, y, z = (float(np.asarray(c).ravel()[0]) for c in (tx.position.x, tx.position.y, tx.position.z))
        lon, lat, h = frame.to_geographic(x, y, z)
        ground = float(terrain_elevation(scene, np.clip(x, -frame.radius_m, frame.radius_m),
                                         np.clip(y, -frame.radius_m, frame.radius_m))[0])
        result.append({
            "name": name, "position_m": [x, y, z], "longitude": float(lon), "latitude": float(lat),
            "height_m": float(h), "height_agl_m": z - ground, "power_dbm": float(np.asarray(tx.power_dbm).ravel()[0]),
        })
    return result


def add_transmitter(
    scene, name: str, *, latitude: float, longitude: float, height_agl: float, power_dbm: float = 30.0,
    polarization: str = "V",
):
    """Place a ``sionna.rt.Transmitter`` ``height_agl`` metres above the ground at a geographic point.

    When the scene has no arrays yet, both become one isotropic element of ``polarization``.
    """
    import sionna.rt

    frame = scene_frame(scene)
    east, north, _ = frame.to_local(longitude, latitude)
    if max(abs(float(east)), abs(float(north))) > frame.radius_m:
        raise InvalidSpecError("latitude/longitude", f"the transmitter lies outside the scene square (±{frame.radius_m:g} m)")
    if not float(height_agl) >= 0:
        raise InvalidSpecError("height_agl", f"must be >= 0 m above the ground, got {height_agl!r}")
    _refuse_inside_building(scene, frame, float(east), float(north), float(height_agl))
    if scene.tx_array is None or scene.rx_array is None:
        if polarization not in ("V", "H", "VH", "cross"):
            raise InvalidSpecError("polarization", f"must be 'V', 'H', 'VH' or 'cross', got {polarization!r}")
        array = sionna.rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization=polarization)
        scene.tx_array = scene.tx_array or array
        scene.rx_array = scene.rx_array or array
    transmitter = sionna.rt.Transmitter(
        name, position=position(scene, latitude=latitude, longitude=longitude, height_agl=height_agl),
        power_dbm=float(power_dbm),
    )
    scene.add(transmitter)
    return transmitter


def _refuse_inside_building(scene, frame: SceneFrame, east: float, north: float, height_agl: float) -> None:
    """An error naming the building when (east, north, height above ground) lies inside one."""
    import shapely

    from owrt.geometry.footprints import to_local

    ground = float(terrain_elevation(scene, east, north)[0])
    point = shapely.Point(east, north)
    features = json.loads((scene_path(scene) / "buildings.geojson").read_text())["features"]
    for feature in features:
        props = feature["properties"]
        if props["base_z_m"] < ground + height_agl < props["top_z_m"]:
            if to_local(shapely.geometry.shape(feature["geometry"]), frame).contains(point):
                raise InvalidSpecError(
                    "height_agl", f"{height_agl:g} m above the ground is inside building {props['id']} "
                    f"(roof {props['top_z_m'] - ground:.1f} m above the ground here); place it above the roof"
                )
