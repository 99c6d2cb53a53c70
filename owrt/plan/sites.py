"""A plan's sites and their sectors, and the files planners keep them in (CSV, GeoJSON)."""

from __future__ import annotations

import csv
import dataclasses
import json
import re
from pathlib import Path

from owrt import antennas
from owrt.errors import InvalidSpecError
from owrt.spec import number_in

SITE_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")  # whole names (fullmatch)
MAX_SECTORS = 16


@dataclasses.dataclass(frozen=True)
class Sector:
    azimuth_deg: float = 0.0  # boresight, degrees from north, clockwise
    downtilt_deg: float = 0.0  # below the horizon
    power_dbm: float = 43.0  # at the transmitter, before the feeder
    pattern: str | None = None  # its own antenna (a built-in name or a pattern file); None: the plan's
    feeder_loss_db: float = 0.0  # cables and connectors between the transmitter and the antenna
    frequency_hz: float | None = None  # its carrier; None: the plan's (SINR counts the sectors on its carrier)


SECTOR_FIELDS = tuple(f.name for f in dataclasses.fields(Sector))
NUMBER_COLUMNS = ("azimuth_deg", "downtilt_deg", "power_dbm", "feeder_loss_db", "frequency_hz")  # of a sites CSV


@dataclasses.dataclass(frozen=True)
class Site:
    name: str
    latitude: float
    longitude: float
    height_agl: float  # the antennas' height above the modelled ground, metres
    sectors: tuple[Sector, ...]

    def sector_names(self) -> list[str]:
        return [f"{self.name}-{k + 1}" for k in range(len(self.sectors))]


def site_arguments(site: Site) -> dict:
    """A site as the JSON arguments of :func:`make_site`; a sector's pattern and carrier left to the plan
    are left out."""
    given = dataclasses.asdict(site)
    given["sectors"] = [{k: v for k, v in sector.items() if v is not None} for sector in given["sectors"]]
    return given


def make_site(field: str, site: dict | Site) -> Site:
    """A :class:`Site` from its fields; errors name ``field`` (e.g. ``sites.3``) and the bad entry."""
    if isinstance(site, Site):
        site = dataclasses.asdict(site)
    if not isinstance(site, dict):
        raise InvalidSpecError(
            field, f"must be a site (name, latitude, longitude, height_agl, sectors), got {site!r:.60}"
        )
    unknown = set(site) - {f.name for f in dataclasses.fields(Site)}
    if unknown:
        raise InvalidSpecError(
            f"{field}.{sorted(unknown)[0]}", "is not a site field (name, latitude, longitude, height_agl, sectors)"
        )
    name = site.get("name")
    if not isinstance(name, str) or not SITE_NAME.fullmatch(name):
        raise InvalidSpecError(f"{field}.name", f"must be 1-64 letters, digits, '_', '.' or '-', got {name!r}")
    sectors = site.get("sectors") or [{}]
    if not isinstance(sectors, (list, tuple)) or len(sectors) > MAX_SECTORS:
        raise InvalidSpecError(f"{field}.sectors", f"must be a list of 1 to {MAX_SECTORS} sectors")
    made = []
    for k, sector in enumerate(sectors):
        where = f"{field}.sectors.{k}"
        if not isinstance(sector, (Sector, dict)):
            raise InvalidSpecError(
                where, f"must be a sector (azimuth_deg, downtilt_deg, power_dbm), got {sector!r:.60}"
            )
        given = dataclasses.asdict(sector) if isinstance(sector, Sector) else dict(sector)
        if set(given) - set(SECTOR_FIELDS):
            raise InvalidSpecError(where, f"takes {', '.join(SECTOR_FIELDS)} only")
        azimuth = number_in(f"{where}.azimuth_deg", given.get("azimuth_deg", 0.0), 0.0, 360.0) % 360.0
        pattern, frequency_hz = given.get("pattern"), given.get("frequency_hz")
        made.append(
            Sector(
                azimuth,
                number_in(f"{where}.downtilt_deg", given.get("downtilt_deg", 0.0), -90.0, 90.0),
                number_in(f"{where}.power_dbm", given.get("power_dbm", Sector.power_dbm), -50.0, 90.0),
                None if pattern is None else antennas.check(f"{where}.pattern", pattern),
                number_in(f"{where}.feeder_loss_db", given.get("feeder_loss_db", 0.0), 0.0, 50.0),
                None if frequency_hz is None else number_in(f"{where}.frequency_hz", frequency_hz, 1e6, 1e12),
            )
        )
    return Site(
        name,
        number_in(f"{field}.latitude", site.get("latitude"), -90.0, 90.0),
        number_in(f"{field}.longitude", site.get("longitude"), -180.0, 180.0),
        number_in(f"{field}.height_agl", site.get("height_agl"), 0.0, 1000.0),
        tuple(made),
    )


def read_sites(path) -> list[dict]:
    """Sites as planners keep them, as arguments of :func:`make_site`.

    GeoJSON: Point features whose properties give ``name``, ``height_agl`` and ``sectors`` (a list of
    ``azimuth_deg``, ``downtilt_deg``, ``power_dbm``, ``pattern``, ``feeder_loss_db``,
    ``frequency_hz``; without it one sector from those properties). CSV: a header and one row per
    sector, columns ``site, latitude, longitude, height_agl`` and optionally those of a sector; a
    site's rows are grouped by name. A sector's ``pattern`` is a built-in name or a pattern file, a
    relative path taken from the sites file's directory.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's CSV may begin with a byte-order mark
    except (OSError, UnicodeDecodeError) as exc:
        raise InvalidSpecError("sites", f"{path}: cannot be read: {exc}") from None
    if path.suffix.lower() in (".geojson", ".json"):
        return _geojson_sites(path, text)
    if path.suffix.lower() == ".csv":
        return _csv_sites(path, text)
    raise InvalidSpecError("sites", f"{path}: must be a .geojson, .json or .csv file")


def _geojson_sites(path: Path, text: str) -> list[dict]:
    try:
        features = json.loads(text)["features"]
    except (ValueError, KeyError, TypeError):
        raise InvalidSpecError("sites", f"{path}: is not a GeoJSON FeatureCollection") from None
    if not isinstance(features, list):
        raise InvalidSpecError("sites", f"{path}: its features must be a list")
    sites = []
    for i, feature in enumerate(features):
        try:
            geometry, properties = feature.get("geometry") or {}, dict(feature.get("properties") or {})
            kind = geometry.get("type")
            longitude, latitude = geometry["coordinates"][:2] if kind == "Point" else (None, None)
        except (AttributeError, KeyError, TypeError, ValueError):
            raise InvalidSpecError("sites", f"{path}: feature {i} is not a GeoJSON Point feature") from None
        if kind != "Point":
            raise InvalidSpecError("sites", f"{path}: feature {i} is a {kind}, not a Point")
        sectors = properties.pop("sectors", None) or [{k: properties.pop(k) for k in SECTOR_FIELDS if k in properties}]
        if isinstance(sectors, list):
            sectors = [_pattern_beside(path, sector) for sector in sectors]
        name = properties.get("name", feature.get("id", f"site{i + 1}"))
        sites.append(
            {
                "name": str(name) if isinstance(name, int) else name,
                "latitude": latitude,
                "longitude": longitude,
                "height_agl": properties.get("height_agl"),
                "sectors": sectors,
            }
        )
    return sites


def _csv_sites(path: Path, text: str) -> list[dict]:
    rows = csv.DictReader(text.splitlines())
    required = {"site", "latitude", "longitude", "height_agl"}
    if not required <= set(rows.fieldnames or ()):
        raise InvalidSpecError(
            "sites", f"{path}: needs the columns {', '.join(sorted(required))}; has {rows.fieldnames}"
        )
    sites: dict[str, dict] = {}
    for line, row in enumerate(rows, start=2):
        try:
            place = {k: float(row[k]) for k in ("latitude", "longitude", "height_agl")}
            sector = {k: float(row[k]) for k in NUMBER_COLUMNS if (row.get(k) or "").strip()}
            pattern = (row.get("pattern") or "").strip()
            sector = _pattern_beside(path, {**sector, "pattern": pattern} if pattern else sector)
        except (TypeError, ValueError):
            raise InvalidSpecError("sites", f"{path}: line {line}: a number is missing or malformed: {row}") from None
        site = sites.setdefault(row["site"], {"name": row["site"], **place, "sectors": []})
        if any(site[k] != v for k, v in place.items()):
            raise InvalidSpecError(
                "sites",
                f"{path}: line {line}: site {row['site']!r} has another position or height than on its first row",
            )
        site["sectors"].append(sector)
    return list(sites.values())


def _pattern_beside(path: Path, sector):
    """``sector`` with a relative pattern file taken from the directory of the sites file ``path``."""
    if isinstance(sector, dict) and antennas.is_file(sector.get("pattern")):
        return {**sector, "pattern": str(path.parent / sector["pattern"])}
    return sector


def site_transmitters(sites: list[dict]) -> list[dict]:
    """The transmitters (arguments of :func:`owrt.radio.make_request`) of sites as :func:`read_sites`
    reads them: one per sector, named as a plan names them (a one-sector site by its own name), the
    power radiated being the sector's less its feeder loss."""
    out = []
    for i, given in enumerate(sites):
        site = make_site(f"sites.{i}", given)
        names = [site.name] if len(site.sectors) == 1 else site.sector_names()
        out += [
            {"name": name, "latitude": site.latitude, "longitude": site.longitude, "height_agl": site.height_agl,
             "power_dbm": s.power_dbm - s.feeder_loss_db, "azimuth_deg": s.azimuth_deg,
             "downtilt_deg": s.downtilt_deg, "pattern": s.pattern, "frequency_hz": s.frequency_hz}
            for name, s in zip(names, site.sectors)
        ]  # fmt: skip
    return out
