"""Sources: I/O only. Each reader returns plain records plus the provenance of what it read."""

from __future__ import annotations

import dataclasses

from shapely.geometry.base import BaseGeometry

from owrt.spec import file_identity

ODBL = "ODbL-1.0"
OSM_ATTRIBUTION = "© OpenStreetMap contributors"
OVERTURE_ATTRIBUTION = "© OpenStreetMap contributors, Overture Maps Foundation"


@dataclasses.dataclass
class BuildingRecord:
    """One building or building part as the source states it; geometry in lon/lat."""

    id: str
    footprint: BaseGeometry
    height_m: float | None = None
    min_height_m: float | None = None
    levels: float | None = None
    min_level: float | None = None
    building_class: str | None = None
    is_part: bool = False
    has_parts: bool = False
    facade_material: str | None = None
    roof_material: str | None = None
    roof_shape: str | None = None


@dataclasses.dataclass
class SurfaceRecord:
    """A ground-cover feature; geometry in lon/lat.

    ``kind`` is ``water``, ``sea`` (water at 0 m), ``vegetation``, ``pavement`` (areas),
    ``road`` (lines, buffered later by ``width_m`` or a class default) or ``coastline``
    (land on the left).
    """

    id: str
    kind: str
    geometry: BaseGeometry
    road_class: str | None = None
    width_m: float | None = None
    lanes: float | None = None
    road_surface: str | None = None


@dataclasses.dataclass
class SourceResult:
    """What a reader returns: records and one provenance entry."""

    buildings: list[BuildingRecord]
    surfaces: list[SurfaceRecord]
    provenance: dict


def file_provenance(paths) -> list[dict]:
    """``[{"path", "sha256"}]`` for the files read."""
    return [{"path": str(p), "sha256": file_identity(str(p))} for p in paths]


def clean_text(value) -> str | None:
    """A source's free-text value lowercased and stripped; None if absent or blank."""
    text = str(value).strip().lower() if value is not None else ""
    return text or None


def parse_length_m(value) -> float | None:
    """Parse an OSM length ('12', '12.5 m', '40 ft', "40'", '3,5') into metres; None if unusable."""
    if value is None:
        return None
    if isinstance(value, (int, float)):
        number = float(value)
        return number if number == number and number >= 0 else None
    text = str(value).strip().lower().replace(",", ".")
    factor = 1.0
    for suffix, scale in (("ft", 0.3048), ("feet", 0.3048), ("'", 0.3048), ("m", 1.0)):
        if text.endswith(suffix):
            text, factor = text[: -len(suffix)].strip(), scale
            break
    try:
        number = float(text) * factor
    except ValueError:
        return None
    return number if number >= 0 and number < 1e4 else None


def read_layer(field: str, paths: tuple[str, ...], bounds: tuple[float, float, float, float]) -> SourceResult:
    """Read building or surface files (OSM PBF/XML, Overpass JSON, Overture GeoParquet)."""
    results = []
    for path in paths:
        if path.lower().endswith(".parquet"):
            from owrt.sources.overture import read_overture  # pyarrow loads only for GeoParquet

            results.append(read_overture(field, path, bounds))
        else:
            from owrt.sources.osm import read_osm

            results.append(read_osm(field, path, bounds))
    return SourceResult(
        buildings=[b for r in results for b in r.buildings],
        surfaces=[s for r in results for s in r.surfaces],
        provenance=_merge_provenance(results),
    )


def _merge_provenance(results: list[SourceResult]) -> dict:
    if len(results) == 1:
        return results[0].provenance
    first = results[0].provenance
    merged = {
        "provider": first["provider"]
        if all(r.provenance["provider"] == first["provider"] for r in results)
        else "+".join(r.provenance["provider"] for r in results),
        "release": first.get("release"),
        "licence": first.get("licence"),
        "attribution": first.get("attribution"),
        "files": [f for r in results for f in r.provenance["files"]],
        "parts": [r.provenance for r in results],
    }
    skipped = _merge_skipped(results)
    if skipped:
        merged["skipped"] = skipped
    return merged


def _merge_skipped(results: list[SourceResult]) -> dict[str, int]:
    """The ``skipped`` counts of several readings, summed per key."""
    total: dict[str, int] = {}
    for result in results:
        for key, count in result.provenance.get("skipped", {}).items():
            total[key] = total.get(key, 0) + count
    return total
