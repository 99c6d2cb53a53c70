"""Receivers at given places: the exact paths of Sionna's PathSolver to each point, per transmitter.

A point is a name, a latitude and longitude and a height above the modelled ground (the scene's own
terrain mesh, as for transmitters and the measurement surface). Points come as a list, a CSV
(``name,latitude,longitude,height_agl``; name and height optional: the row number and 1.5 m) or a
GeoJSON of Points (``name`` and ``height_agl`` in their properties); errors name the row. A route
(a GPX track or a GeoJSON LineString) is sampled every N metres (:func:`read_route`) and gets a
picture of RSS along its length (:func:`route_picture`).

The receiver is isotropic and dual-polarized (V and H): like a radio map's cell, it takes the
power of the field whatever its polarization. Per point and transmitter (:func:`solve`): the path
gain and RSS as the incoherent sum of the paths' powers (as Sionna's radio map sums) and as the
coherent one (each polarization's phasors added, then their powers: the field at the point
itself), whether a line-of-sight path exists, the number of paths, the RMS delay spread
(power-weighted), the K-factor (the strongest path's power over all the others'), and the
strongest path's angles of departure and arrival as azimuth (degrees from north, clockwise) and
elevation (above the horizon). :func:`write` gives them as GeoJSON, CSV and Parquet, and every path
(delays, complex gains, angles) as one ``paths.npz`` (documented in :data:`PATHS_ARRAYS`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from owrt.errors import InvalidSpecError, SourceDataError
from owrt.spec import number_in

MAX_POINTS = 100_000
DEFAULT_HEIGHT_M = 1.5
ANGLES = ("aod_azimuth_deg", "aod_elevation_deg", "aoa_azimuth_deg", "aoa_elevation_deg")  # in _arrays' order
FIELDS = (  # per point and transmitter, in the CSV's order
    "point", "transmitter", "latitude", "longitude", "height_agl", "path_gain_db", "rss_dbm",
    "path_gain_coherent_db", "rss_coherent_dbm", "los", "paths", "delay_spread_ns", "k_factor_db", *ANGLES,
)  # fmt: skip
PATHS_ARRAYS = {  # paths.npz: [point, transmitter, path], paths beyond a pair's own are NaN (delay) or 0 (gain)
    "points": "point names [point]",
    "transmitters": "transmitter names [transmitter]",
    "delay_s": "each path's delay, s",
    "gain": "each path's complex amplitude a at the V and H receive ports [point, transmitter, path, 2] (its path "
    "gain the sum of |a|^2 over both; the transmitter's antenna included)",
    "aod_azimuth_deg": "departure azimuth, degrees from north clockwise",
    "aod_elevation_deg": "departure elevation, degrees above the horizon",
    "aoa_azimuth_deg": "arrival azimuth (the direction the path comes from), degrees from north clockwise",
    "aoa_elevation_deg": "arrival elevation, degrees above the horizon",
    "los": "1 for the line-of-sight path",
}


@dataclasses.dataclass(frozen=True)
class Point:
    name: str
    latitude: float
    longitude: float
    height_agl: float = DEFAULT_HEIGHT_M


def make_points(points, field: str = "points") -> tuple[Point, ...]:
    """Points from dicts (or Points); errors name ``field.<index>.<key>`` and the allowed range."""
    if not isinstance(points, (list, tuple)) or not points:
        raise InvalidSpecError(field, "give at least one point")
    if len(points) > MAX_POINTS:
        raise InvalidSpecError(field, f"{len(points):,} points exceed the limit of {MAX_POINTS:,}")
    made, names = [], set()
    for i, point in enumerate(points):
        given = dataclasses.asdict(point) if isinstance(point, Point) else point
        where = f"{field}.{i}"
        if not isinstance(given, dict):
            raise InvalidSpecError(where, f"must be a point (name, latitude, longitude, height_agl), got {given!r:.60}")
        unknown = set(given) - {f.name for f in dataclasses.fields(Point)}
        if unknown:
            raise InvalidSpecError(
                f"{where}.{sorted(unknown)[0]}", "is not a point field (name, latitude, longitude, height_agl)"
            )
        name = str(given.get("name") if given.get("name") not in (None, "") else i + 1)
        if name in names:
            raise InvalidSpecError(f"{where}.name", f"{name!r} is the name of an earlier point")
        names.add(name)
        made.append(
            Point(
                name,
                number_in(f"{where}.latitude", given.get("latitude"), -90.0, 90.0),
                number_in(f"{where}.longitude", given.get("longitude"), -180.0, 180.0),
                number_in(f"{where}.height_agl", given.get("height_agl", DEFAULT_HEIGHT_M), 0.0, 10_000.0),
            )
        )
    return tuple(made)


def read_points(path) -> list[dict]:
    """Points as arguments of :func:`make_points` from a CSV or a GeoJSON file; errors name the file and row."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SourceDataError(str(path), f"cannot be read: {exc}") from None
    if path.suffix.lower() in (".geojson", ".json"):
        try:
            features = json.loads(text)["features"]
        except (ValueError, KeyError, TypeError):
            raise SourceDataError(str(path), "is not a GeoJSON FeatureCollection") from None
        out = []
        for k, feature in enumerate(features):
            geometry = feature.get("geometry") or {}
            if geometry.get("type") != "Point":
                raise SourceDataError(str(path), f"feature {k} is not a Point")
            properties = feature.get("properties") or {}
            longitude, latitude = geometry["coordinates"][:2]
            point = {"name": properties.get("name"), "latitude": latitude, "longitude": longitude}
            if "height_agl" in properties:
                point["height_agl"] = properties["height_agl"]
            out.append(point)
        return out
    rows = list(csv.DictReader(text.splitlines()))
    missing = {"latitude", "longitude"} - set(rows[0] if rows else {})
    if missing:
        raise SourceDataError(str(path), f"needs the columns latitude and longitude (and optionally name, height_agl); "
                              f"missing {', '.join(sorted(missing))}")  # fmt: skip
    out = []
    for line, row in enumerate(rows, start=2):
        try:
            point = {k: float(row[k]) for k in ("latitude", "longitude")}
            if row.get("height_agl") not in (None, ""):
                point["height_agl"] = float(row["height_agl"])
        except ValueError:
            raise SourceDataError(
                str(path), f"line {line}: latitude, longitude and height_agl must be numbers"
            ) from None
        out.append({"name": row.get("name") or None, **point})
    return out


def read_route(path, spacing_m: float, height_agl: float = DEFAULT_HEIGHT_M) -> tuple[list[dict], np.ndarray]:
    """A route sampled every ``spacing_m`` metres along the ellipsoid (its start, each step, its end):
    (points as arguments of :func:`make_points`, named by their index, and their distances along it in
    metres). A GPX file's track (or route) points, or a GeoJSON LineString (a geometry, a Feature or
    the first Feature of a collection)."""
    from pyproj import Geod

    path = Path(path)
    spacing_m = number_in("spacing_m", spacing_m, 0.1, 100_000.0)
    try:
        text = path.read_text()
    except OSError as exc:
        raise SourceDataError(str(path), f"cannot be read: {exc}") from None
    if path.suffix.lower() == ".gpx":
        import xml.etree.ElementTree as ElementTree

        try:
            root = ElementTree.fromstring(text)
        except ElementTree.ParseError as exc:
            raise SourceDataError(str(path), f"is not GPX: {exc}") from None
        found = [e for e in root.iter() if e.tag.rsplit("}", 1)[-1] in ("trkpt", "rtept")]
        try:
            vertices = [(float(e.attrib["lon"]), float(e.attrib["lat"])) for e in found]
        except (KeyError, ValueError):
            raise SourceDataError(str(path), "a track point needs numeric lat and lon") from None
    else:
        try:
            document = json.loads(text)
            geometry = document.get("features", [document])[0]
            geometry = geometry.get("geometry", geometry)
            vertices = [(float(c[0]), float(c[1])) for c in geometry["coordinates"]]
            if geometry["type"] != "LineString":
                raise ValueError
        except (ValueError, KeyError, TypeError, IndexError):
            raise SourceDataError(
                str(path), "is not a GeoJSON LineString (a geometry, Feature or collection)"
            ) from None
    if len(vertices) < 2:
        raise SourceDataError(str(path), f"a route needs two points or more, got {len(vertices)}")
    geod = Geod(ellps="WGS84")
    lon, lat = np.array(vertices).T
    _, _, legs = geod.inv(lon[:-1], lat[:-1], lon[1:], lat[1:])
    along = np.concatenate([[0.0], np.cumsum(legs)])
    distances = np.unique(np.concatenate([np.arange(0.0, along[-1], spacing_m), [along[-1]]]))
    leg = np.clip(np.searchsorted(along, distances, side="right") - 1, 0, len(legs) - 1)
    out = []
    for k, (d, i) in enumerate(zip(distances, leg)):
        forward, _, _ = geod.inv(lon[i], lat[i], lon[i + 1], lat[i + 1])
        x, y, _ = geod.fwd(lon[i], lat[i], forward, d - along[i])
        out.append({"name": str(k), "latitude": float(y), "longitude": float(x), "height_agl": height_agl})
    return out, distances


def route_picture(rows: list[dict], distances_m: np.ndarray, path) -> Path:
    """A picture of each transmitter's RSS (the incoherent sum; gaps where no path reaches) along the route."""
    from owrt import figures

    fig, ax = figures.map_figure()
    for name in dict.fromkeys(r["transmitter"] for r in rows):
        rss = [np.nan if r["rss_dbm"] is None else r["rss_dbm"] for r in rows if r["transmitter"] == name]
        ax.plot(distances_m, rss, ".-", markersize=3, linewidth=0.8, label=name)
    ax.set_xlabel("distance along the route [m]")
    ax.set_ylabel("RSS [dBm]")
    ax.set_title("RSS along the route")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return figures.save_png(fig, path)


def solve(request, scene, points: tuple[Point, ...], *, device: str = "auto", progress=None) -> tuple[list[dict], dict]:
    """Every point of ``points`` from every transmitter of the radio request ``request`` (its
    transmitters, frequency, antennas, ``max_depth``, ``samples_per_tx``, ``diffraction`` and
    ``seed``) in ``scene`` (a compiled directory): (the rows of FIELDS, the arrays of PATHS_ARRAYS).
    A point outside the scene square is an error naming it."""
    import drjit as dr
    import sionna.rt

    from owrt import radio, rt

    base = rt.load_scene(scene, device=device)
    frame = rt.scene_frame(base)
    east, north, _ = frame.to_local([p.longitude for p in points], [p.latitude for p in points])
    outside = (np.abs(east) > frame.radius_m) | (np.abs(north) > frame.radius_m)
    if outside.any():
        k = int(np.argmax(outside))
        raise InvalidSpecError(
            f"points.{k}", f"{points[k].name!r} lies outside the scene square (+-{frame.radius_m:g} m)"
        )
    ground = rt.terrain_elevation(base, east, north)
    _, _, ground_h = frame.to_geographic(east, north, ground)
    x, y, z = frame.to_local([p.longitude for p in points], [p.latitude for p in points],
                             ground_h + np.array([p.height_agl for p in points]))  # fmt: skip
    names = [t.name for t in request.transmitters]
    n_paths = 0
    per_tx = {}
    for _, group, (_, _, frequency_hz, members) in radio.placed(request, base, device=device):
        rt.check_frequency(group, frequency_hz)
        group.frequency = frequency_hz
        group.rx_array = sionna.rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="VH")
        for i in range(len(points)):
            group.add(sionna.rt.Receiver(f"owrt-point-{i}", position=[float(x[i]), float(y[i]), float(z[i])]))
        if progress:
            progress("paths", f"{len(points)} point(s), {len(members)} transmitter(s), depth {request.max_depth}")
        paths = sionna.rt.PathSolver()(
            group, max_depth=request.max_depth, samples_per_src=_rays(request.samples_per_tx),
            max_num_paths_per_src=_rays(request.samples_per_tx), diffraction=request.diffraction,
            edge_diffraction=request.diffraction, seed=request.seed,
        )  # fmt: skip
        dr.eval()
        gains, delays, valid, angles, los = _arrays(paths, len(points), len(members))
        for j, tx in enumerate(members):
            per_tx[tx.name] = (tx, gains[:, j], delays[:, j], valid[:, j], angles[:, j], los[:, j])
            n_paths = max(n_paths, gains.shape[2])
    rows, arrays = [], _empty(len(points), len(names), n_paths)
    arrays["points"], arrays["transmitters"] = np.array([p.name for p in points]), np.array(names)
    for j, name in enumerate(names):
        tx, gains, delays, valid, angles, los = per_tx[name]
        width = gains.shape[1]
        arrays["gain"][:, j, :width] = np.where(valid[..., None], gains, 0)
        arrays["delay_s"][:, j, :width] = np.where(valid, delays, np.nan)
        for a, key in enumerate(ANGLES):
            arrays[key][:, j, :width] = np.where(valid, angles[..., a], np.nan)
        arrays["los"][:, j, :width] = valid & los
        for i, point in enumerate(points):
            mine = valid[i]
            figures = _figures(
                gains[i][mine], delays[i][mine], angles[i][mine], bool((mine & los[i]).any()), tx.power_dbm
            )
            rows.append({"point": point.name, "transmitter": name, "latitude": point.latitude,
                         "longitude": point.longitude, "height_agl": point.height_agl, **figures})  # fmt: skip
    return rows, arrays


def _rays(samples_per_tx) -> int:
    return 10**6 if samples_per_tx == "auto" else int(samples_per_tx)


def _empty(points: int, transmitters: int, paths: int) -> dict:
    shape = (points, transmitters, paths)
    arrays = {k: np.full(shape, np.nan) for k in ("delay_s", *ANGLES)}
    return {**arrays, "gain": np.zeros((*shape, 2), complex), "los": np.zeros(shape, bool)}


def _arrays(paths, points: int, transmitters: int):
    """(complex gain [point, transmitter, path, V and H port], delay s, valid, [azimuth and elevation of
    departure and arrival] degrees, is LOS) [point, transmitter, path] from Sionna's Paths (synthetic
    arrays: one transmit element, the two receive ports)."""
    real, imag = (np.asarray(part, dtype=float) for part in paths.a)
    gain = (real + 1j * imag).reshape(points, 2, transmitters, -1).transpose(0, 2, 3, 1)  # [rx, port, tx, path]
    delay = np.asarray(paths.tau, dtype=float).reshape(points, transmitters, -1)
    valid = np.asarray(paths.valid, dtype=bool).reshape(points, transmitters, -1)
    interactions = np.asarray(paths.interactions).reshape(-1, points, transmitters, gain.shape[2])
    los = (interactions == 0).all(axis=0)
    angles = []
    for theta, phi in ((paths.theta_t, paths.phi_t), (paths.theta_r, paths.phi_r)):
        theta = np.asarray(theta, dtype=float).reshape(points, transmitters, -1)
        phi = np.asarray(phi, dtype=float).reshape(points, transmitters, -1)
        angles += [(90.0 - np.degrees(phi)) % 360.0, 90.0 - np.degrees(theta)]  # from north clockwise; elevation
    return gain, delay, valid, np.stack(angles, axis=-1), los


def _figures(gains: np.ndarray, delays: np.ndarray, angles: np.ndarray, los: bool, power_dbm: float) -> dict:
    """A point's figures from one transmitter's valid paths (``gains`` [path, port])."""
    powers = (np.abs(gains) ** 2).sum(axis=-1)
    total, coherent = float(powers.sum()), float((np.abs(gains.sum(axis=0)) ** 2).sum())
    figures = {"los": bool(los), "paths": int(len(gains))}
    with np.errstate(divide="ignore"):
        for key, value in (("path_gain_db", total), ("path_gain_coherent_db", coherent)):
            figures[key] = float(10 * np.log10(value)) if value > 0 else None
    figures["rss_dbm"] = None if figures["path_gain_db"] is None else power_dbm + figures["path_gain_db"]
    figures["rss_coherent_dbm"] = (
        None if figures["path_gain_coherent_db"] is None else power_dbm + figures["path_gain_coherent_db"]
    )
    if total > 0:
        mean = float((powers * delays).sum() / total)
        figures["delay_spread_ns"] = math.sqrt(max(float((powers * delays**2).sum() / total) - mean**2, 0.0)) * 1e9
        strongest = int(np.argmax(powers))
        rest = total - float(powers[strongest])
        figures["k_factor_db"] = float(10 * np.log10(powers[strongest] / rest)) if rest > 0 else None
        figures.update(zip(ANGLES, (float(a) for a in angles[strongest])))
    else:
        figures.update(dict.fromkeys(("delay_spread_ns", "k_factor_db", *ANGLES)))
    return figures


def write(rows: list[dict], arrays: dict, directory) -> Path:
    """``points.geojson``, ``points.csv``, ``points.parquet`` (the CSV's columns, typed, nulls where none)
    and ``paths.npz`` into ``directory`` (made if need be), each file written atomically (a rerun
    replaces them)."""
    import pyarrow
    import pyarrow.parquet

    from owrt.writer import replace_atomically

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    features = [
        {"type": "Feature", "geometry": {"type": "Point", "coordinates": [row["longitude"], row["latitude"]]},
         "properties": {k: v for k, v in row.items() if k not in ("latitude", "longitude")}}
        for row in rows
    ]  # fmt: skip
    document = json.dumps({"type": "FeatureCollection", "features": features}) + "\n"
    replace_atomically(directory / "points.geojson", lambda target: target.write_text(document))

    def table(target: Path) -> None:
        with target.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, FIELDS)
            writer.writeheader()
            writer.writerows({k: "" if row[k] is None else row[k] for k in FIELDS} for row in rows)

    replace_atomically(directory / "points.csv", table)
    columns = pyarrow.table({k: [row[k] for row in rows] for k in FIELDS})
    replace_atomically(directory / "points.parquet", lambda target: pyarrow.parquet.write_table(columns, target))
    replace_atomically(directory / "paths.npz", lambda target: np.savez_compressed(target, **arrays))
    return directory
