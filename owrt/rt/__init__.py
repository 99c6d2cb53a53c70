"""The radio side: with :mod:`owrt.mesh_diffraction`, the only module that imports mitsuba and sionna.rt.

``load_scene`` compiles (or finds in the cache) and loads a scene as a plain
``sionna.rt.Scene``; ``scene_frame``, ``position`` and ``terrain_elevation`` put
geographic positions into it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings
from pathlib import Path

import numpy as np

from owrt import antennas
from owrt.compile import Progress, compile_scene
from owrt.errors import GeometryError, InvalidSpecError, OwrtWarning, SolverError
from owrt.frame import SceneFrame
from owrt.materials import check_frequency_ranges
from owrt.rt import los, profile
from owrt.spec import POLARIZATIONS, make_spec, one_of

LATTICES = 4
DENSE_RAYS = 2.0  # a cell expecting fewer direct rays (over all lattices) is too sparse for its rays to say anything
# Where each cell's value comes from (the GeoTIFF's "source" band); with the line of sight sampled, only ray-traced
SOURCES = {1: "line of sight + ray traced", 2: "line of sight only", 3: "ray traced only", 4: "profile model",
           5: "in a building"}  # fmt: skip
PROFILE_MODEL, IN_A_BUILDING = 4, 5
# samples_per_tx="auto": rays enough for the farthest outdoor cell to expect AUTO_RAYS direct rays (the d^3 law),
# between AUTO_SAMPLES_MIN and AUTO_SAMPLES_MAX (time and memory grow with the rays: 1e7 is 10 times the default's)
AUTO_RAYS, AUTO_SAMPLES_MIN, AUTO_SAMPLES_MAX = 2 * DENSE_RAYS, 10**5, 10**7
LINE_OF_SIGHT = ("exact", "sampled")  # the direct path computed per cell (owrt.rt.los), or sampled by Sionna's rays
VARIANTS = {"cpu": "llvm_ad_mono_polarized", "cuda": "cuda_ad_mono_polarized"}
EDGE_INSET_M = 1e-3
EDGE_OFFSETS_M = ((1e-3, 1e-3), (-1e-3, -1e-3), (1e-3, -1e-3), (-1e-3, 1e-3))
CUSTOM_ANTENNA = ("custom", "custom")  # arrays the caller set on the scene itself


@dataclasses.dataclass
class Loaded:
    """What owrt holds of a scene it loaded (the scene's ``_owrt``): the compiled directory and its frame,
    the (pattern, polarization) of the transmit array owrt set (None before the first transmitter),
    and the modelled ground as a Mitsuba scene of its own (loaded at the first height asked for); the
    measurement meshes, the scenes with them and the profile model's height rasters, made once each."""

    directory: Path
    frame: SceneFrame
    antenna: tuple[str, str] | None = None
    ground: object = None
    ground_loaded: bool = False
    surfaces: dict = dataclasses.field(default_factory=dict)  # name -> its Mitsuba mesh, read once
    with_surface: dict = dataclasses.field(default_factory=dict)  # name -> (scene.mi_scene, it with the surface)
    heights: dict = dataclasses.field(default_factory=dict)  # (spacing, ground) -> (scene.mi_scene, profile.Heights)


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


def set_threads(threads: int | None) -> int:
    """Dr.Jit's LLVM worker threads for this process (None: every core, Dr.Jit's default); returns the count.

    A process-level choice, made once at start (the CLI's ``--reproducible``, the worker's
    ``OWRT_SERVICE_SOLVER_THREADS``): one thread makes the LLVM variant's maps bit-identical for one
    seed. Solves never change it, so solves in several threads of one process all see it.
    """
    import drjit as dr

    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise InvalidSpecError("threads", f"must be a whole number >= 1 or None (every core), got {threads!r}")
    dr.set_thread_count(threads if threads is not None else len(os.sched_getaffinity(0)))
    return dr.thread_count()


def solver_threads() -> dict:
    """The variant and thread count solves run with, as the GeoTIFF tags state them."""
    import drjit as dr
    import mitsuba as mi

    variant = mi.variant() or ""
    return {"mitsuba_variant": variant, "solver_threads": "gpu" if variant.startswith("cuda") else dr.thread_count()}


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

    scene = sionna.rt.load_scene(
        str(directory / "scene.xml"), merge_shapes=True, merge_shapes_exclude_regex=r"^mesh-terrain-"
    )
    scene._owrt = Loaded(directory.resolve(), SceneFrame.of_directory(directory))
    return scene


def loaded(scene) -> Loaded:
    """What owrt holds of a scene loaded by :func:`load_scene`."""
    held = getattr(scene, "_owrt", None)
    if not isinstance(held, Loaded):
        raise InvalidSpecError("scene", "this scene was not loaded with owrt.rt.load_scene")
    return held


def scene_path(scene) -> Path:
    """The compiled directory a scene was loaded from by :func:`load_scene`."""
    return loaded(scene).directory


def scene_info(scene) -> dict:
    """The scene's ``scene_info.json``."""
    return json.loads((scene_path(scene) / "scene_info.json").read_text())


def scene_frame(scene) -> SceneFrame:
    """The east-north-up frame of a loaded scene."""
    return loaded(scene).frame


def _ground(scene):
    """The scene's modelled ground as a Mitsuba scene of its own, or None for a scene without ground."""
    import mitsuba as mi

    from owrt import measurement

    held = loaded(scene)
    if not held.ground_loaded:
        shapes = {
            f"s{i}": {"type": "ply", "filename": str(file), "face_normals": True}
            for i, file in enumerate(measurement.ground_files(held.directory))
        }
        held.ground = mi.load_dict({"type": "scene", **shapes}) if shapes else None
        held.ground_loaded = True
    return held.ground


def terrain_elevation(scene, east, north) -> np.ndarray:
    """z of the modelled ground at (east, north) in the scene frame, found by casting rays down.

    Terrain "flat" and "none" give 0; points outside the square are an error.
    """
    import mitsuba as mi

    east = np.atleast_1d(np.asarray(east, dtype=float))
    north = np.atleast_1d(np.asarray(north, dtype=float))
    shape = np.broadcast(east, north).shape
    frame = scene_frame(scene)
    radius = frame.radius_m
    if not frame.covers(east, north):
        raise InvalidSpecError("east/north", f"must lie within the scene square, |x|, |y| <= {radius:g} m")
    ground = _ground(scene)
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


RENAMED = {"cell_size": "cell_size_m", "height": "rx_height_m"}  # owrt 0.1's keywords, deprecated
RX_HEIGHT_M = 1.5  # the receivers' default height above the modelled ground


def _renamed(options: dict, values: dict) -> dict:
    """``values`` with the deprecated keywords in ``options`` (popped) moved to their new names, warning once each."""
    for old, new in RENAMED.items():
        if old in options:
            if values.get(new) is not None:
                raise TypeError(f"give {new}= or the deprecated {old}=, not both")
            warnings.warn(f"{old}= is deprecated: use {new}=", DeprecationWarning, stacklevel=3)
            values[new] = options.pop(old)
    if values["rx_height_m"] is None:
        values["rx_height_m"] = RX_HEIGHT_M
    return values


def measurement_surface(scene, *, cell_size_m: float | None = None, rx_height_m: float | None = None, **renamed):
    """A ``mi.Mesh`` draped ``rx_height_m`` metres (default 1.5) above the modelled ground, for RadioMapSolver.

    The layout is that of :mod:`owrt.measurement` (rows south to north, cell k owns triangles
    2k and 2k + 1); the mesh and a JSON sidecar stating the layout and the cells whose receiver
    point (the centre, ``rx_height_m`` above the ground there) lies inside a building are published
    once per layout in the scene's ``measurement/<name>/`` folder and read back after that. A height
    below :func:`owrt.measurement.lowest_height` for this scene and cell size is refused.
    """
    from owrt import measurement

    values = _renamed(renamed, {"cell_size_m": cell_size_m, "rx_height_m": rx_height_m})
    if renamed:
        raise TypeError(f"measurement_surface() got unexpected keyword arguments {sorted(renamed)}")
    directory = scene_path(scene)
    frame = scene_frame(scene)
    cell_size, height = measurement.validate(frame.radius_m, values["cell_size_m"], values["rx_height_m"])
    name = measurement.SurfaceLayout(frame.radius_m, cell_size, height, np.zeros(0, bool)).name
    held = loaded(scene)
    if name not in held.surfaces:  # one mesh per layout and loaded scene: its solves share their kernels
        if not measurement.surface_directory(directory, name).is_dir():
            measurement.store(directory, *_draped_surface(scene, cell_size, height))
        _, mesh = measurement.load(directory, name)
        held.surfaces[name] = _mitsuba_mesh(MEASUREMENT_PREFIX + name, mesh)
    return held.surfaces[name]


def _with_surface(scene, surface):
    """The scene's Mitsuba scene with ``surface`` added (Sionna's ``modified_scene``), built once per
    surface while the scene's own Mitsuba scene stays the same: the lattices and later solves share it."""
    from sionna.rt.scene_utils import extend_scene_with_mesh

    return _kept(
        scene, loaded(scene).with_surface, surface.id(), lambda: extend_scene_with_mesh(scene.mi_scene, surface)
    )


def _kept(scene, cache: dict, key, make):
    """``make()``, kept in ``cache`` (one of the loaded scene's) under ``key`` while the scene's Mitsuba
    scene stays the one it was made from."""
    cached = cache.get(key)
    if cached is None or cached[0] is not scene.mi_scene:
        cache[key] = (scene.mi_scene, make())
    return cache[key][1]


def _draped_surface(scene, cell_size_m: float, rx_height_m: float):
    """The layout and mesh of a measurement surface ``rx_height_m`` above the ground; refuses too low a height."""
    from owrt import measurement

    directory, frame = scene_path(scene), scene_frame(scene)
    grid = measurement.SurfaceLayout(frame.radius_m, cell_size_m, rx_height_m, np.zeros(0, bool)).grid()
    east, north = grid.vertex_coordinates()
    limit = frame.radius_m
    ground = terrain_elevation(scene, np.clip(east, -limit, limit), np.clip(north, -limit, limit))
    grid.heights_m = ground.reshape(grid.heights_m.shape)
    centres = grid.cell_centres()
    centre_ground = terrain_elevation(scene, *centres)
    in_building = measurement.in_building_cells(
        grid, centre_ground + rx_height_m, measurement.building_volumes(directory, frame)
    )
    extent = max(limit, float(np.abs(ground).max()))
    lowest = measurement.lowest_height(extent, (centre_ground - grid.height_at(*centres))[~in_building])
    if rx_height_m < lowest:
        raise InvalidSpecError(
            "rx_height_m",
            f"must be in [{lowest:g}, 1000] m above the ground for this scene at cell_size_m {cell_size_m:g} m, "
            f"got {rx_height_m:g}: lower, the surface misses the rays reflected off the ground (Mitsuba's ray "
            f"offset) or the ground between the cell vertices rises above more than "
            f"{measurement.UNDERGROUND_CELLS:.0%} of the receivers (a smaller cell_size_m follows it closer)",
        )
    grid.heights_m = grid.heights_m + rx_height_m
    return measurement.SurfaceLayout(frame.radius_m, cell_size_m, rx_height_m, in_building), grid.mesh()


def _mitsuba_mesh(name: str, mesh):
    import mitsuba as mi

    result = mi.Mesh(name, len(mesh.vertices), len(mesh.faces))
    params = mi.traverse(result)
    params["vertex_positions"] = mi.Float(np.ascontiguousarray(mesh.vertices, dtype=np.float32).ravel())
    params["faces"] = mi.UInt32(np.ascontiguousarray(mesh.faces, dtype=np.uint32).ravel())
    params.update()
    result.set_id(name)
    return result


def frequency_ranges_ghz(materials) -> dict[str, list[list[float]]]:
    """The ITU-R P.2040 frequency ranges (GHz) of each ITU material name in ``materials`` that has them."""
    from sionna.rt.radio_materials.itu import ITU_MATERIALS_PROPERTIES

    ranges = {name: ITU_MATERIALS_PROPERTIES.get(name.removeprefix("itu_"), {}) for name in sorted(set(materials))}
    return {name: [list(r) for r in sorted(found)] for name, found in ranges.items() if found}


def check_frequency(scene, frequency_hz: float) -> None:
    """Raise :class:`InvalidSpecError` when a material of the scene has no ITU model at ``frequency_hz``."""
    itu = [m.name for m in {o.radio_material for o in scene.objects.values()} if getattr(m, "itu_type", None)]
    check_frequency_ranges(frequency_hz, frequency_ranges_ghz(itu))


def compute_radio_map(
    scene,
    *,
    frequency_hz: float,
    cell_size_m: float | None = None,
    rx_height_m: float | None = None,
    samples_per_tx: int | str = 10**6,
    max_depth: int = 3,
    seed: int = 42,
    diffraction: bool = True,
    lattices: int = LATTICES,
    line_of_sight: str = "exact",
    progress: Progress | None = None,
    **solver_options,
):
    """Sionna's ``RadioMapSolver`` on a terrain-following :func:`measurement_surface` of
    ``cell_size_m`` cells ``rx_height_m`` (default 1.5 m) above the ground (``cell_size``, ``height``: deprecated).

    Checks the frequency against every material first, sets ``scene.frequency``, and records
    the solver settings so that exports can state them. Returns Sionna's ``MeshRadioMap``,
    holding the mean path gain.

    With ``line_of_sight="exact"`` (the default) the direct path is computed, not sampled:
    :mod:`owrt.rt.los` gives each triangle the mean over its area of the visible direct path's gain
    (Friis times the transmitter's pattern in its own frame), and Sionna's solver runs with
    ``los=False`` for the rest (reflections, refraction, diffraction); the two add, and the
    uncertainty band covers the sampled part only. ``"sampled"`` leaves the direct path to the rays,
    as does a transmit array of several elements.

    ``samples_per_tx="auto"`` chooses the rays from the surface and the transmitters' positions so that
    the farthest outdoor cell expects AUTO_RAYS direct rays, within [AUTO_SAMPLES_MIN, AUTO_SAMPLES_MAX];
    the run settings state the rays used and the fewest a cell expects (below DENSE_RAYS: the profile
    model's cells). The ``samples_per_tx`` rays are split over ``lattices`` ray lattices of different sizes
    (Sionna shoots a fixed Fibonacci lattice, so only another size is another draw); the map is
    their ray-weighted mean and :func:`radio_map_sigma` gives its uncertainty per cell.
    With the line of sight sampled, a warning states the expected direct rays per cell when the
    median outdoor cell gets fewer than one (such cells are missed or over-counted).
    ``progress(stage, message)`` hears of each lattice as it starts.

    ``diffraction`` (first order, on by default) uses :mod:`owrt.mesh_diffraction`'s
    corrected solver; where the installed sionna-rt is not the code it was checked against,
    diffraction is refused.

    The solve uses every thread Dr.Jit has (all cores unless :func:`set_threads` said otherwise for
    the process; nothing here changes it). Several threads add ray contributions to a cell in a
    varying order, which changes the last bits and, with diffraction, which wedges Sionna's
    first-bounce hash table keeps; ``set_threads(1)`` at start makes the LLVM variant's maps
    bit-identical for one seed (docs/threads.md has the spread and the cost). CUDA atomics are never
    ordered. The GeoTIFF tags record the variant and the thread count.
    """
    import sionna.rt

    from owrt import measurement, mesh_diffraction

    values = _renamed(solver_options, {"cell_size_m": cell_size_m, "rx_height_m": rx_height_m})
    if "deterministic" in solver_options:  # owrt 0.1 set one thread per call; now a choice of the process
        solver_options.pop("deterministic")
        warnings.warn("deterministic= is ignored: call owrt.rt.set_threads(1) once at start", DeprecationWarning, 2)
    check_frequency(scene, frequency_hz)
    one_of("line_of_sight", line_of_sight, LINE_OF_SIGHT)
    if not isinstance(diffraction, bool):
        raise InvalidSpecError("diffraction", f"must be true or false, got {diffraction!r}")
    solver = mesh_diffraction.solver() if diffraction else sionna.rt.RadioMapSolver()
    if solver is None:
        raise InvalidSpecError(
            "diffraction",
            f"sionna-rt {_sionna_version()} is not the version whose mesh-surface diffraction owrt "
            "checked and corrects (owrt.mesh_diffraction.CHECKED_SOURCES); pass diffraction=False",
        )
    if not scene.transmitters:
        raise InvalidSpecError("transmitters", "the scene has no transmitter")
    asked = samples_per_tx
    for field, value, low in (
        *([] if samples_per_tx == "auto" else [("samples_per_tx", samples_per_tx, 1)]),
        ("max_depth", max_depth, 0),
        ("seed", seed, 0),
        ("lattices", lattices, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            also = " or 'auto'" if field == "samples_per_tx" else ""
            raise InvalidSpecError(field, f"must be an integer >= {low}{also}, got {value!r}")
    cell_size, height = measurement.validate(scene_frame(scene).radius_m, values["cell_size_m"], values["rx_height_m"])
    scene.frequency = float(frequency_hz)
    surface = measurement_surface(scene, cell_size_m=cell_size, rx_height_m=height)  # cell size as stored: side / cells
    exact = line_of_sight == "exact" and los.supported(scene)
    layout = measurement.load_layout(scene_path(scene), _stored_name(surface))
    per_ray = _expected_direct_rays(scene, surface, 1)  # [tx, cell]: direct rays per cell for one ray per transmitter
    outdoor = per_ray.max(axis=0)[~layout.in_building] if (~layout.in_building).any() else per_ray.max(axis=0)
    if samples_per_tx == "auto":
        samples_per_tx = int(np.clip(np.ceil(AUTO_RAYS / outdoor.min()), AUTO_SAMPLES_MIN, AUTO_SAMPLES_MAX))
    rays = lattice_sizes(int(samples_per_tx), int(lattices))
    expected = per_ray * int(samples_per_tx)
    median_rays, fewest_rays = float(np.median(outdoor)) * samples_per_tx, float(outdoor.min()) * samples_per_tx
    if median_rays < 1 and not exact:
        warnings.warn(
            f"samples_per_tx={samples_per_tx}: the median outdoor cell expects {median_rays:.2g} direct rays "
            f"(the farthest {fewest_rays:.2g}); below one a cell is missed or over-counted by the inverse. "
            f"Use samples_per_tx >= {int(np.ceil(samples_per_tx / max(median_rays, 1e-12)))} or a larger "
            "cell_size_m",
            OwrtWarning,
            stacklevel=2,
        )
    gains = []
    with_surface = _with_surface(scene, surface)
    for k, n in enumerate(rays):
        if progress:
            progress("solve", f"lattice {k + 1} of {len(rays)}: {n:,} rays per transmitter")
        radio_map = solver(
            scene,
            measurement_surface=surface,
            samples_per_tx=n,
            max_depth=int(max_depth),
            seed=int(seed) + k,
            diffraction=diffraction,
            los=not exact,
            modified_scene=with_surface,
            **solver_options,
        )
        gains.append(np.array(radio_map.path_gain.numpy(), dtype=np.float64, copy=True))
    gains, counts = np.array(gains), np.array(rays, float)[:, None, None]
    path_gain = np.sum(counts * gains, axis=0) / counts.sum()
    sigma = None
    if len(rays) > 1:  # each lattice's variance ~ c / n_k: c from the spread, the mean's variance c / N
        from scipy.stats import t

        spread = np.sum(counts * (gains - path_gain) ** 2, axis=0)
        widening = t.ppf(0.975, len(rays) - 1) / t.ppf(0.975, np.inf)  # +-2 sigma: 95 % with K lattices
        sigma = np.sqrt(spread / (len(rays) - 1) / counts.sum()) * widening
    refined, sources = 0, None
    if exact:  # the direct path, computed rather than sampled: the band covers only the sampled rest
        if progress:
            progress("solve", "the direct path to every cell: visibility and the antenna pattern")
        direct, refined = los.triangle_gain(
            scene, *_surface_arrays(surface), layout.cells, coarse_only=layout.in_building.repeat(2)
        )
        path_gain, sigma, sources = _every_cell_answered(
            scene, surface, layout, path_gain, sigma, direct, expected, int(max_depth) >= 1, diffraction, progress
        )
    if len(rays) > 1 or exact:
        import mitsuba as mi

        radio_map._pathgain_map = mi.TensorXf(path_gain.astype(np.float32))  # Sionna's own view holds the total
    radio_map._owrt_run = {  # what the exports read: the solve's settings and its values, held by the map
        "settings": {
            "frequency_hz": float(frequency_hz),
            "samples_per_tx": int(samples_per_tx),
            **({"samples_per_tx_asked": "auto"} if asked == "auto" else {}),
            "max_depth": int(max_depth),
            "seed": int(seed),
            "cell_size_m": float(cell_size),
            "height_agl_m": float(height),
            **solver_threads(),
            "diffraction": diffraction,
            "lattices": len(rays),
            "lattice_rays": json.dumps(rays),
            "line_of_sight": "exact" if exact else "sampled",
            "line_of_sight_fine_triangles": refined,
            "expected_direct_rays_median_cell": round(median_rays, 3),
            "expected_direct_rays_fewest_cell": round(fewest_rays, 4),
            **({"dense_rays": DENSE_RAYS, "profile_cells": int(np.sum(sources == PROFILE_MODEL))} if exact else {}),
            "mesh_diffraction_fix": mesh_diffraction.source_sha256()[:16] if diffraction else "none",
            **{k: v for k, v in solver_options.items() if isinstance(v, (bool, int, float, str))},
        },
        # Snapshots taken now: Sionna's own scene.render(rm_metric="rss") scales the stored path
        # gain in place when a transmitter has 30 dBm (RSS = path gain x 1 W aliases the buffer).
        "path_gain": path_gain,
        "path_gain_sigma": sigma,
        "sources": sources,
        "tx_power_w": np.array(
            [10 ** ((float(np.asarray(tx.power_dbm).ravel()[0]) - 30) / 10) for tx in scene.transmitters.values()]
        ),
        "transmitters": [{**tx, "frequency_hz": float(frequency_hz)} for tx in transmitters(scene)],
        "noise_w": float(np.asarray(scene.thermal_noise_power).ravel()[0]),
    }
    return radio_map


def lattice_sizes(samples_per_tx: int, lattices: int) -> list[int]:
    """Ray counts of ``lattices`` distinct lattices, 5 % apart, summing to ``samples_per_tx``."""
    steps = 1 + 0.05 * (np.arange(lattices) - (lattices - 1) / 2)
    sizes = np.maximum(np.round(samples_per_tx / lattices * steps), 1).astype(int)
    sizes[-1] += samples_per_tx - sizes.sum()
    if len(set(sizes.tolist())) < lattices or sizes.min() < 1:
        raise InvalidSpecError(
            "lattices", f"{lattices} distinct lattices need more than {samples_per_tx} rays (at least {40 * lattices})"
        )
    return sizes.tolist()


def _expected_direct_rays(scene, surface, samples_per_tx: int) -> np.ndarray:
    """Direct rays the lattice puts into each cell from each transmitter (solid angle x rays / 4 pi), [tx, cell]."""
    vertices, faces = _surface_arrays(surface)
    corners = vertices[faces]
    centre = corners.mean(axis=1)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]) / 2  # area x unit normal
    result = np.zeros((len(scene.transmitters), len(faces) // 2))
    for k, tx in enumerate(scene.transmitters.values()):
        offset = centre - los.transmitter_position(tx)
        distance = np.linalg.norm(offset, axis=1)
        solid_angle = np.abs(np.sum(normal * offset, axis=1)) / np.maximum(distance, 1e-9) ** 3
        result[k] = (solid_angle[0::2] + solid_angle[1::2]) * samples_per_tx / (4 * np.pi)
    return result


def _every_cell_answered(scene, surface, layout, sampled, sigma, direct, expected, reflection, diffraction, progress):
    """The map with the direct path added and the profile model where the rays cannot answer:
    (path gain [tx, triangle], its sigma, the source of every cell [tx, cell], :data:`SOURCES`).

    A cell expecting fewer than DENSE_RAYS direct rays is too sparse for its rays to say anything
    (those that came are dropped: one ray there weighs as much as a cell's whole solid angle); a
    dense cell that no ray reached and that does not see the transmitter is a limit of the ray model
    (depth, first-order diffraction), not of physics. Both take :mod:`owrt.rt.profile`'s value on top
    of the direct path, with no sampling noise (sigma 0); the ground reflection only where the rays
    reflect (``reflection``: depth >= 1), the diffraction only where they diffract (``diffraction``).
    """
    rays = (sampled[:, 0::2] + sampled[:, 1::2]) > 0
    sees = (direct[:, 0::2] + direct[:, 1::2]) > 0
    sources = np.where(sees, np.where(rays, 1, 2), np.where(rays, 3, PROFILE_MODEL)).astype(np.uint8)
    sources[expected < DENSE_RAYS] = PROFILE_MODEL
    sources[:, layout.in_building] = IN_A_BUILDING
    total = sampled + direct
    if not (sources == PROFILE_MODEL).any():
        return total, sigma, sources
    if progress:
        count = int((sources == PROFILE_MODEL).sum())
        progress("solve", f"the profile model for {count:,} cells the rays cannot answer")
    raster = _heights(scene, layout.cell_size_m * profile.SPACING_CELLS, reflection and _ground(scene) is not None)
    receivers = cell_centres(surface)
    sigma = None if sigma is None else sigma.copy()
    for k, transmitter in enumerate(scene.transmitters.values()):
        cells = np.nonzero(sources[k] == PROFILE_MODEL)[0]
        if not len(cells):
            continue
        rest = profile.rest_gain(scene, transmitter, raster, receivers[cells], sees[k, cells], reflection, diffraction)
        for half in (0, 1):
            total[k, 2 * cells + half] = direct[k, 2 * cells + half] + rest
            if sigma is not None:
                sigma[k, 2 * cells + half] = 0.0
    return total, sigma, sources


def _heights(scene, spacing_m: float, with_ground: bool) -> profile.Heights:
    """The scene's :func:`profile.heights` raster every ``spacing_m`` (with the terrain's heights where
    ``with_ground``), made once per loaded scene while its Mitsuba scene stays the same."""
    ground = (lambda east, north: terrain_elevation(scene, east, north)) if with_ground else None
    return _kept(scene, loaded(scene).heights, (float(spacing_m), bool(with_ground)),
                 lambda: profile.heights(scene, scene_frame(scene).radius_m, spacing_m, ground))  # fmt: skip


def cell_centres(surface) -> np.ndarray:
    """[cells, 3]: each cell's centre on a measurement surface (the mean of its two triangles' centroids)."""
    vertices, faces = _surface_arrays(surface)
    centroids = vertices[faces].mean(axis=1)
    return (centroids[0::2] + centroids[1::2]) / 2


def _surface_arrays(surface) -> tuple[np.ndarray, np.ndarray]:
    """A measurement surface's vertices [n, 3] and faces [m, 3] as numpy arrays."""
    vertices = np.asarray(surface.vertex_positions_buffer(), dtype=float).reshape(-1, 3)
    return vertices, np.asarray(surface.faces_buffer(), dtype=np.int64).reshape(-1, 3)


def _sionna_version() -> str:
    from importlib.metadata import version

    return version("sionna-rt")


def _run(radio_map) -> dict:
    return getattr(radio_map, "_owrt_run", {})


class JoinedRadioMap:
    """Radio maps of one scene solved per (pattern, polarization, frequency) group (Sionna holds one
    transmit array and one frequency per scene), read by owrt's exports as one map with every
    transmitter, in the order of ``names``. A transmitter interferes only with those on its carrier."""

    def __init__(self, maps: list, names: list[str]):
        runs = [_run(m) for m in maps]
        self.measurement_surface = maps[0].measurement_surface
        settings = dict(runs[0]["settings"])
        frequencies = sorted({r["settings"]["frequency_hz"] for r in runs})
        settings["frequency_hz"] = frequencies[0] if len(frequencies) == 1 else json.dumps(frequencies)
        settings["solves"] = len(maps)  # one per group
        for summed in ("line_of_sight_fine_triangles", "profile_cells"):
            if summed in settings:
                settings[summed] = sum(r["settings"][summed] for r in runs)
        listed = [tx for r in runs for tx in r["transmitters"]]
        order = [[tx["name"] for tx in listed].index(name) for name in names]

        def joined(key):
            parts = [r[key] for r in runs]
            return None if any(p is None for p in parts) else np.concatenate(parts)[order]

        self._owrt_run = {
            "settings": settings,
            **{k: joined(k) for k in ("path_gain", "path_gain_sigma", "sources", "tx_power_w")},
            "transmitters": [listed[i] for i in order],
            "noise_w": runs[0]["noise_w"],
        }


def map_transmitters(scene, radio_map) -> list[dict]:
    """The transmitters of a radio map (:func:`transmitters` of the scene(s) it was solved in, each with
    its ``frequency_hz``); for a map solved elsewhere, the scene's."""
    return [dict(tx) for tx in _run(radio_map).get("transmitters", [])] or transmitters(scene)


def radio_map_run(radio_map) -> dict:
    """The settings :func:`compute_radio_map` used (empty for a map solved elsewhere)."""
    return dict(_run(radio_map).get("settings", {}))


def radio_map_values(radio_map, metric: str) -> np.ndarray:
    """``path_gain`` (linear), ``rss`` (W) or ``sinr`` (linear) per [transmitter, triangle], as a copy.

    For maps from :func:`compute_radio_map` the values come from the snapshot taken at solve
    time, so nothing done to the Sionna object afterwards (rendering included) changes them.
    """
    if metric not in ("path_gain", "rss", "sinr"):
        raise InvalidSpecError("metric", f"must be one of 'path_gain', 'rss', 'sinr', got {metric!r}")
    run = _run(radio_map) or None
    if run is None:
        return np.array(getattr(radio_map, metric).numpy(), dtype=np.float64, copy=True)
    gain = run["path_gain"].copy()
    if metric == "path_gain":
        return gain
    rss = gain * run["tx_power_w"][:, None]
    if metric == "rss":
        return rss
    interference = np.zeros_like(rss)
    carriers = np.array([tx["frequency_hz"] for tx in run["transmitters"]])
    for frequency in np.unique(carriers):  # only a transmitter on the same carrier interferes
        same = carriers == frequency
        interference[same] = rss[same].sum(axis=0, keepdims=True) - rss[same]
    return rss / (interference + run["noise_w"])


def radio_map_sigma(radio_map) -> np.ndarray | None:
    """The path gain's uncertainty per [transmitter, triangle] (linear): the standard error of the
    mean over the ray lattices :func:`compute_radio_map` used, widened by the Student-t factor
    t(0.975, K - 1) / 1.96 so that +-2 sigma is a 95 % interval with K lattices. None for one
    lattice or a map solved elsewhere."""
    sigma = _run(radio_map).get("path_gain_sigma")
    return None if sigma is None else sigma.copy()


def radio_map_sources(radio_map) -> np.ndarray | None:
    """Where each cell's value comes from, per [transmitter, cell] (codes of :data:`SOURCES`); None where
    the line of sight was sampled or the map was solved elsewhere."""
    sources = _run(radio_map).get("sources")
    return None if sources is None else sources.copy()


def surface_name(radio_map) -> str:
    """The stored measurement surface a radio map was solved on."""
    return _stored_name(radio_map.measurement_surface)


def _stored_name(surface) -> str:
    name = surface.id()
    if not name.startswith(MEASUREMENT_PREFIX):
        raise InvalidSpecError("radio_map", "was not solved on an owrt.rt.measurement_surface")
    return name.removeprefix(MEASUREMENT_PREFIX)


def transmitters(scene) -> list[dict]:
    """Name, frame position, geographic position, height above ground, power and antenna of each transmitter."""
    frame = scene_frame(scene)
    result = []
    for name, tx in scene.transmitters.items():
        x, y, z = (float(c) for c in los.transmitter_position(tx))
        lon, lat, h = frame.to_geographic(x, y, z)
        ground = float(
            terrain_elevation(
                scene, np.clip(x, -frame.radius_m, frame.radius_m), np.clip(y, -frame.radius_m, frame.radius_m)
            )[0]
        )
        yaw, pitch = (float(np.degrees(np.asarray(a).ravel()[0])) for a in (tx.orientation.x, tx.orientation.y))
        pattern, polarization = loaded(scene).antenna or ("iso", "V")
        result.append(
            {
                "name": name,
                "position_m": [x, y, z],
                "longitude": float(lon),
                "latitude": float(lat),
                "height_m": float(h),
                "height_agl_m": z - ground,
                "power_dbm": float(np.asarray(tx.power_dbm).ravel()[0]),
                "pattern": pattern,
                "polarization": polarization,  # angles to 1e-4 degrees: Mitsuba keeps them in float32
                "azimuth_deg": round((90.0 - yaw) % 360.0, 4) % 360.0,
                "downtilt_deg": round(pitch, 4) + 0.0,
            }
        )
    return result


def add_transmitter(
    scene,
    name: str,
    *,
    latitude: float,
    longitude: float,
    height_agl: float,
    power_dbm: float = 30.0,
    polarization: str = "V",
    pattern: str = "iso",
    azimuth_deg: float = 0.0,
    downtilt_deg: float = 0.0,
):
    """Place a ``sionna.rt.Transmitter`` ``height_agl`` metres above the ground at a geographic point.

    Its antenna (``pattern``: one of ANTENNA_PATTERNS or a pattern file, :mod:`owrt.antennas`; of
    ``polarization``) points its boresight at
    ``azimuth_deg`` (degrees from north, clockwise) and ``downtilt_deg`` below the horizon. Sionna
    holds one transmit array per scene, so every transmitter of a scene has the first one's pattern
    and polarization; receivers are isotropic of that polarization. A scene whose arrays the caller set
    before its first transmitter keeps them (``pattern`` and ``polarization`` are then not used, and
    reported as "custom").
    """
    import sionna.rt

    frame = scene_frame(scene)
    east, north, _ = frame.to_local(longitude, latitude)
    if not frame.covers(east, north):
        raise InvalidSpecError(
            "latitude/longitude", f"the transmitter lies outside the scene square (±{frame.radius_m:g} m)"
        )
    if not float(height_agl) >= 0:
        raise InvalidSpecError("height_agl", f"must be >= 0 m above the ground, got {height_agl!r}")
    pattern = antennas.check("pattern", pattern)
    one_of("polarization", polarization, POLARIZATIONS)
    if not 0 <= float(azimuth_deg) < 360:
        raise InvalidSpecError("azimuth_deg", f"must be within [0, 360) degrees from north, got {azimuth_deg!r}")
    if not -90 <= float(downtilt_deg) <= 90:
        raise InvalidSpecError(
            "downtilt_deg", f"must be within [-90, 90] degrees below the horizon, got {downtilt_deg!r}"
        )
    _refuse_inside_building(scene, frame, float(east), float(north), float(height_agl))
    antenna = loaded(scene).antenna
    if antenna is None:
        if scene.tx_array is None or scene.rx_array is None:
            scene.tx_array = sionna.rt.PlanarArray(
                num_rows=1, num_cols=1, pattern=antennas.sionna_name(pattern), polarization=polarization
            )
            scene.rx_array = sionna.rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization=polarization)
            antenna = (pattern, polarization)
        else:
            antenna = CUSTOM_ANTENNA  # the caller's own arrays, kept
        loaded(scene).antenna = antenna
    if antenna not in (CUSTOM_ANTENNA, (pattern, polarization)):
        raise InvalidSpecError(
            "pattern",
            f"every transmitter of a scene has one antenna (Sionna's scene-wide array): "
            f"this scene's is {antenna[0]!r} {antenna[1]!r}, got {pattern!r} {polarization!r}",
        )
    transmitter = sionna.rt.Transmitter(
        name,
        position=position(scene, latitude=latitude, longitude=longitude, height_agl=height_agl),
        orientation=los.orientation(azimuth_deg, downtilt_deg),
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
                    "height_agl",
                    f"{height_agl:g} m above the ground is inside building {props['id']} "
                    f"(roof {props['top_z_m'] - ground:.1f} m above the ground here); place it above the roof",
                )
