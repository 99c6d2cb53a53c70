"""SceneSpec: the validated, canonical arguments of a scene and its cache key."""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import inspect
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

from owrt import COMPILER_VERSION
from owrt.errors import InvalidSpecError

ANTENNA_PATTERNS = ("iso", "dipole", "hw_dipole", "tr38901")  # Sionna's; tr38901 is 3GPP TR 38.901 Table 7.3-1
POLARIZATIONS = ("V", "H", "VH", "cross")
TERRAIN_MODES = ("elevation", "flat", "none")
MATERIAL_PROFILES = ("itu", "uniform")
LAYER_MODES = ("auto", "none")
DEFAULT_TERRAIN_TOLERANCE_M = 0.05  # docs/speed-vs-error.md: 20x fewer triangles, within the ray noise at 1e7
DEFAULT_MAX_RADIUS_M = 5000.0
MIN_RADIUS_M = 10.0  # a smaller square holds no building and no cell worth a map
DEFAULT_MAX_TERRAIN_CELLS = 4_000_000
MIN_TERRAIN_RESOLUTION_M = 0.1
MAX_TERRAIN_RESOLUTION_M = 100.0
STOREY_HEIGHT_RANGE_M = (1.0, 10.0)
TERRAIN_TOLERANCE_RANGE_M = (0.01, 100.0)

PathArg = str | os.PathLike | Sequence[str | os.PathLike]


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """Validated scene arguments.

    Layer fields (``buildings``, ``surfaces``, ``terrain_source``) hold either a mode
    (``"auto"``, ``"none"``) or a tuple of absolute file paths; ``source_ids`` holds the
    sha256 of every file, or for ``"auto"`` the Overture release / terrarium zoom once the
    compiler resolved it: that is what the cache key sees (never a path or a URL).
    """

    latitude: float
    longitude: float
    radius_m: float
    buildings: str | tuple[str, ...]
    surfaces: str | tuple[str, ...]
    terrain: str
    terrain_source: str | tuple[str, ...] | None
    material_profile: str
    terrain_resolution_m: float
    storey_height_m: float
    terrain_tolerance_m: float | None = DEFAULT_TERRAIN_TOLERANCE_M
    source_ids: dict = dataclasses.field(default_factory=dict, compare=False)

    def canonical(self) -> dict:
        """Everything that determines the compiled geometry, as plain JSON data."""

        def layer(name: str):  # files by their sha256, "auto" by its release or zoom once resolved
            value = getattr(self, name)
            return self.source_ids.get(name, value)

        return {
            "compiler_version": COMPILER_VERSION,
            "latitude": self.latitude,
            "longitude": self.longitude,
            "radius_m": self.radius_m,
            "buildings": layer("buildings"),
            "surfaces": layer("surfaces"),
            "terrain": self.terrain,
            "terrain_source": layer("terrain_source"),
            "material_profile": self.material_profile,
            "terrain_resolution_m": self.terrain_resolution_m,
            "storey_height_m": self.storey_height_m,
            "terrain_tolerance_m": self.terrain_tolerance_m,
        }

    @property
    def key(self) -> str:
        """The :func:`content_key` of the canonical JSON."""
        return content_key(self.canonical())

    @property
    def directory_name(self) -> str:
        """``scene_p43.73600_p7.41900_<key>``: p/m for the sign of each coordinate."""

        def coord(value: float) -> str:
            return ("p" if value >= 0 else "m") + f"{abs(value):.5f}"

        return f"scene_{coord(self.latitude)}_{coord(self.longitude)}_{self.key}"


def content_key(data) -> str:
    """owrt's one id scheme: 20 hex digits of the sha256 of ``data`` as sorted, compact JSON.

    Scene keys, radio-map, site and plan ids are all this of what determines them.
    """
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def number_in(field: str, value, low: float, high: float) -> float:
    if isinstance(value, (bool, str, bytes)):  # True is not a radius, "43.7" not a latitude
        raise InvalidSpecError(field, f"must be a number, got {value!r}")
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise InvalidSpecError(field, f"must be a number, got {value!r}") from None
    if not math.isfinite(number) or number < low or number > high:
        raise InvalidSpecError(field, f"must be in [{low:g}, {high:g}], got {value!r}")
    return number


def one_of(field: str, value, allowed: Sequence[str]) -> str:
    if value not in allowed:
        raise InvalidSpecError(field, f"must be one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def _layer(field: str, value, modes: Sequence[str]) -> str | tuple[str, ...]:
    """A mode string, or one or more existing files (a directory of tiles counts as a file)."""
    if isinstance(value, str) and value in modes:
        return value
    if isinstance(value, (str, os.PathLike)):
        paths = [value]
    elif isinstance(value, (list, tuple)) and all(isinstance(v, (str, os.PathLike)) for v in value):
        paths = list(value)
    else:
        raise InvalidSpecError(
            field,
            f"must be one of {', '.join(map(repr, modes))}, a path or a list of paths, got {type(value).__name__}",
        )
    if not paths:
        raise InvalidSpecError(field, f"must be one of {', '.join(map(repr, modes))} or a path")
    resolved = []
    for path in paths:
        p = Path(path).expanduser()
        try:
            exists = p.exists()
        except (ValueError, OSError):  # a NUL byte, a name too long
            exists = False
        if not exists:
            raise InvalidSpecError(field, f"no such file: {str(path)!r} (or use one of {', '.join(map(repr, modes))})")
        if not os.access(p, os.R_OK):
            raise InvalidSpecError(field, f"file not readable: {str(path)!r}")
        resolved.append(str(p.resolve()))
    return tuple(resolved)


def file_identity(path: str) -> str:
    """sha256 of a file, or of the sorted names and hashes of a directory's files."""
    p = Path(path)
    if p.is_dir():
        digest = hashlib.sha256()
        for child in sorted(c for c in p.rglob("*") if c.is_file()):
            digest.update(child.relative_to(p).as_posix().encode() + b"\0")
            digest.update(file_identity(str(child)).encode())
        return digest.hexdigest()
    stat = p.stat()
    return _file_sha256(str(p.resolve()), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=4096)
def _file_sha256(path: str, size: int, mtime_ns: int) -> str:
    """A file's sha256, remembered per (path, size, mtime): a repeated request hashes nothing."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def make_spec(
    latitude,
    longitude,
    radius_m,
    *,
    buildings: PathArg = "auto",
    surfaces: PathArg = "auto",
    terrain: str = "elevation",
    terrain_source: PathArg = "auto",
    material_profile: str = "itu",
    terrain_resolution_m: float | None = None,
    storey_height_m: float = 3.0,
    terrain_tolerance_m: float | None = DEFAULT_TERRAIN_TOLERANCE_M,
    max_radius_m: float = DEFAULT_MAX_RADIUS_M,
    max_terrain_cells: int = DEFAULT_MAX_TERRAIN_CELLS,
) -> SceneSpec:
    """Validate the arguments of a scene; every error names its field and the allowed range.

    ``terrain_resolution_m=None`` picks 1 m, coarser where the square would exceed
    ``max_terrain_cells``. The ground keeps every grid vertex within ``terrain_tolerance_m`` of it,
    with class borders and building outlines as its edges; ``None`` gives the full grid.
    ``surfaces="auto"`` reuses OpenStreetMap building files (they carry roads, water and land cover
    too); with ``terrain="none"`` there is no ground, so surfaces are not read and do not enter the key.
    """
    latitude = number_in("latitude", latitude, -90.0, 90.0)
    longitude = number_in("longitude", longitude, -180.0, 180.0)
    radius_m = number_in("radius_m", radius_m, MIN_RADIUS_M, float(max_radius_m))
    terrain = one_of("terrain", terrain, TERRAIN_MODES)
    if terrain_tolerance_m is not None:
        terrain_tolerance_m = number_in("terrain_tolerance_m", terrain_tolerance_m, *TERRAIN_TOLERANCE_RANGE_M)
    material_profile = one_of("material_profile", material_profile, MATERIAL_PROFILES)
    storey_height_m = number_in("storey_height_m", storey_height_m, *STOREY_HEIGHT_RANGE_M)
    side_m = 2.0 * radius_m
    finest_m = max(MIN_TERRAIN_RESOLUTION_M, side_m / math.sqrt(max_terrain_cells))
    if terrain_resolution_m is None:
        terrain_resolution_m = max(1.0, finest_m)
    terrain_resolution_m = number_in(
        "terrain_resolution_m", terrain_resolution_m, MIN_TERRAIN_RESOLUTION_M, MAX_TERRAIN_RESOLUTION_M
    )
    if (side_m / terrain_resolution_m) ** 2 > max_terrain_cells:
        raise InvalidSpecError(
            "terrain_resolution_m",
            f"{terrain_resolution_m:g} m gives more than {max_terrain_cells} cells for radius_m={radius_m:g}; "
            f"use at least {finest_m:.3g} m",
        )
    buildings = _layer("buildings", buildings, LAYER_MODES)
    surfaces = _layer("surfaces", surfaces, LAYER_MODES) if terrain != "none" else "none"
    if surfaces == "auto" and isinstance(buildings, tuple) and all(_is_osm(p) for p in buildings):
        surfaces = buildings
    terrain_source = _layer("terrain_source", terrain_source, ("auto",)) if terrain == "elevation" else None
    source_ids = {
        name: [file_identity(p) for p in value]
        for name, value in (("buildings", buildings), ("surfaces", surfaces), ("terrain_source", terrain_source))
        if isinstance(value, tuple)
    }
    return SceneSpec(
        latitude=latitude,
        longitude=longitude,
        radius_m=radius_m,
        buildings=buildings,
        surfaces=surfaces,
        terrain=terrain,
        terrain_source=terrain_source,
        material_profile=material_profile,
        terrain_resolution_m=terrain_resolution_m,
        storey_height_m=storey_height_m,
        terrain_tolerance_m=terrain_tolerance_m if terrain != "none" else None,
        source_ids=source_ids,
    )


# the scene options' defaults, the one place the CLI and the service take them from
DEFAULTS = {
    name: parameter.default
    for name, parameter in inspect.signature(make_spec).parameters.items()
    if parameter.kind is inspect.Parameter.KEYWORD_ONLY
}

OSM_SUFFIXES = (".osm", ".osm.pbf", ".pbf", ".osm.gz", ".osm.bz2", ".json", ".json.gz")


def _is_osm(path: str) -> bool:
    return path.lower().endswith(OSM_SUFFIXES)
