"""One radio request: scene -> transmitters -> solve -> export.

The CLI (``owrt radiomap``), the service's radio-map job, a plan's site job and the tutorial all
make a map through this module, so how a map is made changes in one place. A
:class:`RadioRequest` is validated once by :func:`make_request` (every error names its field and
the allowed range) before any scene is loaded; :func:`solve` runs it on a compiled scene,
:func:`run` also writes the files, and :func:`publish` writes them into a directory at once.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

from owrt import antennas
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.rt import LATTICES, LINE_OF_SIGHT
from owrt.spec import POLARIZATIONS, content_key, number_in, one_of

METRICS = ("path_gain", "rss", "sinr")
MAP_FILE, PNG_FILE, STATS_FILE, IN_BUILDING_FILE = "map.tif", "map.png", "stats.json", "in_building.tif"
SOLVER_FIELDS = (  # the keyword arguments of owrt.rt.compute_radio_map a request sets
    "frequency_hz", "cell_size_m", "rx_height_m", "samples_per_tx", "max_depth", "seed", "diffraction", "lattices",
    "line_of_sight",
)  # fmt: skip
PLACEMENT_FIELDS = ("name", "latitude", "longitude", "height_agl", "power_dbm", "azimuth_deg", "downtilt_deg")
TRANSMITTER_FIELDS = (*PLACEMENT_FIELDS, "pattern", "polarization", "frequency_hz")


@dataclasses.dataclass(frozen=True)
class Transmitter:
    """A transmitter ``height_agl`` metres above the modelled ground, its boresight at ``azimuth_deg``
    (from north, clockwise) and ``downtilt_deg`` below the horizon; its own ``pattern``,
    ``polarization`` and ``frequency_hz`` where they differ from the request's (None: the request's)."""

    name: str
    latitude: float
    longitude: float
    height_agl: float
    power_dbm: float = 30.0
    azimuth_deg: float = 0.0
    downtilt_deg: float = 0.0
    pattern: str | None = None
    polarization: str | None = None
    frequency_hz: float | None = None


@dataclasses.dataclass(frozen=True)
class RadioRequest:
    """A validated radio request (:func:`make_request`): the transmitters, their default antenna
    (``pattern``, ``polarization``) and carrier (``frequency_hz``), the solver settings of
    :func:`owrt.rt.compute_radio_map` and the exported ``metric``."""

    transmitters: tuple[Transmitter, ...]
    frequency_hz: float
    pattern: str = "iso"
    polarization: str = "V"
    cell_size_m: float = 5.0
    rx_height_m: float = 1.5
    samples_per_tx: int | str = 10**6
    max_depth: int = 3
    seed: int = 42
    diffraction: bool = True
    lattices: int = LATTICES
    line_of_sight: str = "exact"
    metric: str = "path_gain"

    def arguments(self) -> dict:
        """The keyword arguments of :func:`make_request` that give this request again (JSON types); a
        transmitter's fields left to the request are left out (so a request's id is what it was before
        transmitters had their own antenna and carrier)."""
        arguments = dataclasses.asdict(self)
        arguments["transmitters"] = [{k: v for k, v in t.items() if v is not None} for t in arguments["transmitters"]]
        return arguments

    def groups(self) -> list[tuple[str, str, float, list[Transmitter]]]:
        """(pattern, polarization, frequency_hz, transmitters) per antenna and carrier, in the order they
        first appear: Sionna holds one transmit array and one frequency per scene, so each is one solve."""
        found: dict[tuple, list[Transmitter]] = {}
        for tx in self.transmitters:
            key = (tx.pattern or self.pattern, tx.polarization or self.polarization)
            key += (tx.frequency_hz or self.frequency_hz,)
            found.setdefault(key, []).append(tx)
        return [(*key, members) for key, members in found.items()]

    def key(self, scene_directory: str) -> str:
        """The map's id: this request, its scene's directory name (whose key covers the scene's data
        and compiler) and every software version that changes a map."""
        from owrt.radiomap import software_versions

        files = antennas.digests([self.pattern, *(tx.pattern for tx in self.transmitters)])
        files = {"pattern_files": files} if files else {}  # a file's content, not only its path
        return content_key(
            {"request": self.arguments(), "scene": scene_directory, "software": software_versions(), **files}
        )

    def check_scene(self, frame: SceneFrame) -> float:
        """Check the request against a scene's frame without loading it: the cell size divides its
        square, every transmitter stands inside it. Returns the cell size as stored (side / cells)."""
        from owrt import measurement

        cell_size_m, _ = measurement.validate(frame.radius_m, self.cell_size_m, self.rx_height_m)
        for i, tx in enumerate(self.transmitters):
            east, north, _ = frame.to_local(tx.longitude, tx.latitude)
            if not frame.covers(east, north):
                raise InvalidSpecError(
                    f"transmitters.{i}",
                    f"lies outside the scene square (+-{frame.radius_m:g} m around its centre): "
                    f"{float(east):.0f} m east, {float(north):.0f} m north",
                )
        return cell_size_m


def _whole(field: str, value, low: int, high: int, other: str = "") -> int:
    whole = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not whole or value != int(value) or not low <= value <= high:
        also = f" or {other}" if other else ""
        raise InvalidSpecError(field, f"must be a whole number in [{low:,}, {high:,}]{also}, got {value!r}")
    return int(value)


def _rays(samples_per_tx: int | str) -> str:
    return "auto" if samples_per_tx == "auto" else f"{samples_per_tx:,}"


def _transmitter(field: str, given, defaults: dict) -> Transmitter:
    """A :class:`Transmitter` from a dict (or one); its ``pattern``, ``polarization`` and
    ``frequency_hz`` are kept where they differ from the request's (``defaults``)."""
    given = dataclasses.asdict(given) if isinstance(given, Transmitter) else given
    if not isinstance(given, dict):
        raise InvalidSpecError(
            field, f"must be a transmitter (latitude, longitude, height_agl, ...), got {given!r:.60}"
        )
    given = dict(given)
    own = {}
    for name, check in (
        ("pattern", antennas.check),
        ("polarization", lambda f, v: one_of(f, v, POLARIZATIONS)),
        ("frequency_hz", lambda f, v: number_in(f, v, 1e6, 1e12)),
    ):
        value = given.pop(name, None)
        own[name] = None if value is None or value == defaults[name] else check(f"{field}.{name}", value)
    unknown = set(given) - set(TRANSMITTER_FIELDS)
    if unknown:
        raise InvalidSpecError(
            f"{field}.{sorted(unknown)[0]}", f"is not a transmitter field ({', '.join(TRANSMITTER_FIELDS)})"
        )
    name = given.get("name")
    name = field.replace("transmitters.", "tx") if name is None else name
    if not isinstance(name, str) or not 1 <= len(name) <= 64:
        raise InvalidSpecError(f"{field}.name", f"must be a name of 1 to 64 characters, got {name!r:.60}")
    azimuth = number_in(f"{field}.azimuth_deg", given.get("azimuth_deg", 0.0), 0.0, 360.0)
    if azimuth == 360.0:
        raise InvalidSpecError(f"{field}.azimuth_deg", "must be within [0, 360) degrees from north, got 360")
    return Transmitter(
        name,
        number_in(f"{field}.latitude", given.get("latitude"), -90.0, 90.0),
        number_in(f"{field}.longitude", given.get("longitude"), -180.0, 180.0),
        number_in(f"{field}.height_agl", given.get("height_agl"), 0.0, 1000.0),
        number_in(f"{field}.power_dbm", given.get("power_dbm", 30.0), -50.0, 90.0),
        azimuth,
        number_in(f"{field}.downtilt_deg", given.get("downtilt_deg", 0.0), -90.0, 90.0),
        **own,
    )


def make_request(
    transmitters=(),
    *,
    frequency_hz: float,
    pattern: str | None = None,
    polarization: str | None = None,
    cell_size_m: float = 5.0,
    rx_height_m: float = 1.5,
    samples_per_tx: int | str = 10**6,
    max_depth: int = 3,
    seed: int = 42,
    diffraction: bool = True,
    lattices: int = LATTICES,
    line_of_sight: str = "exact",
    metric: str = "path_gain",
    **deprecated,
) -> RadioRequest:
    """Validate a radio request; every error names its field (``transmitters.2.height_agl``) and the range.

    ``transmitters`` are dicts (or :class:`Transmitter`) of latitude, longitude, height_agl and
    optionally name (default ``tx<i>``), power_dbm, azimuth_deg, downtilt_deg, pattern, polarization
    and frequency_hz (each transmitter's own: an omni and tr38901 sectors, or two carriers, can share
    a request). ``pattern`` and ``polarization`` default to the first transmitter's, else iso and V.
    An empty ``transmitters`` gives the settings a plan gives each of its sites. ``deterministic``
    (in requests written before the solver threads became the process's choice) is ignored.
    """
    if set(deprecated) - {"deterministic"}:
        raise TypeError(
            f"make_request() got unexpected keyword arguments {sorted(set(deprecated) - {'deterministic'})}"
        )
    if deprecated:
        warnings.warn("deterministic= is ignored: call owrt.rt.set_threads(1) once at start", DeprecationWarning, 2)
    if not isinstance(transmitters, (list, tuple)):
        raise InvalidSpecError("transmitters", f"must be a list of transmitters, got {transmitters!r:.60}")
    first = transmitters[0] if transmitters and isinstance(transmitters[0], dict) else {}

    def named(name: str, given):  # the field a default came from: the request's, or the first transmitter's
        return name if given or not first.get(name) else f"transmitters.0.{name}"

    defaults = {
        "pattern": antennas.check(named("pattern", pattern), pattern or first.get("pattern") or "iso"),
        "polarization": one_of(
            named("polarization", polarization), polarization or first.get("polarization") or "V", POLARIZATIONS
        ),
        "frequency_hz": number_in("frequency_hz", frequency_hz, 1e6, 1e12),
    }
    made = tuple(_transmitter(f"transmitters.{i}", tx, defaults) for i, tx in enumerate(transmitters))
    names = [tx.name for tx in made]
    if len(set(names)) < len(names):
        raise InvalidSpecError("transmitters", f"transmitter names must be unique, got {names[:8]}")
    if not isinstance(diffraction, bool):
        raise InvalidSpecError("diffraction", f"must be true or false, got {diffraction!r}")
    cell_size_m = number_in("cell_size_m", cell_size_m, 1e-3, 1e5)
    rx_height_m = number_in("rx_height_m", rx_height_m, 1e-3, 1000.0)
    return RadioRequest(
        made,
        defaults["frequency_hz"],
        defaults["pattern"],
        defaults["polarization"],
        cell_size_m,
        rx_height_m,
        "auto" if samples_per_tx == "auto" else _whole("samples_per_tx", samples_per_tx, 1, 10**10, "'auto'"),
        _whole("max_depth", max_depth, 0, 10),
        _whole("seed", seed, 0, 2**31 - 1),
        diffraction,
        _whole("lattices", lattices, 1, 64),
        one_of("line_of_sight", line_of_sight, LINE_OF_SIGHT),
        one_of("metric", metric, METRICS),
    )


def solve(request: RadioRequest, scene, *, device: str = "auto", progress=None):
    """Place the request's transmitters in ``scene`` (a compiled directory, or a scene of
    :func:`owrt.rt.load_scene` without transmitters) and solve; returns (scene, radio map).

    Sionna holds one transmit array and one frequency per scene, so each (pattern, polarization,
    frequency) group of :meth:`RadioRequest.groups` is solved in a scene of its own (the first in
    ``scene``, the others loaded again from its directory) and the maps are joined by
    :class:`owrt.rt.JoinedRadioMap`, transmitters in the request's order.
    """
    from owrt import rt

    if not hasattr(scene, "transmitters"):
        scene = rt.load_scene(scene, device=device)
    solver = {name: getattr(request, name) for name in SOLVER_FIELDS}
    groups, maps = request.groups(), []
    for k, group_scene, (pattern, polarization, frequency_hz, members) in placed(request, scene, device=device):
        if progress:
            progress(
                "solve",
                f"{len(members)} transmitter(s)" + (f" (group {k + 1} of {len(groups)}: {pattern} {polarization}, "
                f"{frequency_hz / 1e9:g} GHz)" if len(groups) > 1 else "") + f", {_rays(request.samples_per_tx)} "
                f"rays each over {request.lattices} lattice(s), depth {request.max_depth}, "
                f"diffraction {'on' if request.diffraction else 'off'}",
            )  # fmt: skip
        maps.append(rt.compute_radio_map(group_scene, **{**solver, "frequency_hz": frequency_hz}, progress=progress))
    if len(maps) == 1:
        return scene, maps[0]
    return scene, rt.JoinedRadioMap(maps, [tx.name for tx in request.transmitters])


def placed(request: RadioRequest, scene, *, device: str = "auto"):
    """Each (pattern, polarization, frequency) group of :meth:`RadioRequest.groups` with its transmitters
    placed in a scene of its own (the first in ``scene``, a loaded scene without transmitters, the
    others loaded again from its directory): yields (index, scene, group)."""
    from owrt import rt

    for k, group in enumerate(request.groups()):
        pattern, polarization, _, members = group
        group_scene = scene if k == 0 else rt.load_scene(rt.scene_path(scene), device=device)
        for tx in members:
            placement = {name: getattr(tx, name) for name in PLACEMENT_FIELDS}
            rt.add_transmitter(group_scene, **placement, pattern=pattern, polarization=polarization)
        yield k, group_scene, group


def run(
    request: RadioRequest,
    scene,
    *,
    geotiff,
    png=None,
    stats=None,
    in_building=None,
    crs: str | None = None,
    coverage_threshold: float | None = None,
    device: str = "auto",
    progress=None,
) -> dict:
    """:func:`solve`, then write the GeoTIFF of ``request.metric`` and, where given, the PNG, the
    statistics JSON (coverage at ``coverage_threshold``: :func:`owrt.radiomap.statistics`) and the
    in-building mask (each file atomically); returns the statistics."""
    from owrt import radiomap

    if crs is not None:
        radiomap.check_crs(crs)
    scene, radio_map = solve(request, scene, device=device, progress=progress)
    if progress:
        progress("export", f"writing {Path(geotiff).name}" + (" and the PNG" if png else ""))
    tags = {"radio_request": json.dumps(request.arguments(), sort_keys=True)}  # make_request(**it) gives it again
    figures = radiomap.export(
        scene,
        radio_map,
        geotiff,
        png=png,
        stats=stats,
        metric=request.metric,
        crs=crs,
        tags=tags,
        coverage_threshold=coverage_threshold,
    )
    if in_building is not None:
        radiomap.write_in_building(scene, radio_map, in_building)
    return figures


def publish(request: RadioRequest, scene, directory, *, png: bool = True, in_building: bool = False, progress=None):
    """:func:`run` into ``directory`` (map.tif, stats.json, and map.png / in_building.tif where asked),
    published at once; a directory already published (by this or another process) is kept."""
    from owrt.writer import publish as rename
    from owrt.writer import staging_directory

    directory = Path(directory)
    if directory.is_dir():
        return directory
    with staging_directory(directory.parent) as staging:
        run(
            request,
            scene,
            geotiff=staging / MAP_FILE,
            png=staging / PNG_FILE if png else None,
            stats=staging / STATS_FILE,
            in_building=staging / IN_BUILDING_FILE if in_building else None,
            progress=progress,
        )
        rename(staging, directory)
    return directory
