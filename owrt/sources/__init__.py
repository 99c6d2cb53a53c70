"""Sources: I/O only. Each reader returns plain records plus the provenance of what it read."""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

from owrt.records import BuildingRecord, SurfaceRecord
from owrt.spec import file_identity

ODBL = "ODbL-1.0"
OSM_ATTRIBUTION = "© OpenStreetMap contributors"
OVERTURE_ATTRIBUTION = "© OpenStreetMap contributors, Overture Maps Foundation"
log = logging.getLogger(__name__)


@dataclasses.dataclass
class SourceResult:
    """What a reader returns: records, one provenance entry and, where the reader saw the whole
    input, the (west, south, east, north) of all its records, in the square or not."""

    buildings: list[BuildingRecord]
    surfaces: list[SurfaceRecord]
    provenance: dict
    extent: tuple[float, float, float, float] | None = None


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
    """Read building or surface files (OSM PBF/XML, Overpass JSON, Overture GeoParquet).

    A file that gives the layer nothing and does not cover ``bounds`` is a warning (logged, and in
    ``provenance["warnings"]``) naming the file and the extent of its data.
    """
    results = []
    for path in paths:
        if path.lower().endswith(".parquet"):
            from owrt.sources.overture import data_extent, read_overture  # pyarrow loads only for GeoParquet

            result = read_overture(field, path, bounds)
            if not (result.buildings if field == "buildings" else result.surfaces):
                result.extent = data_extent(field, path)
        else:
            from owrt.sources.osm import read_osm

            result = read_osm(field, path, bounds)
        note = _coverage_warning(field, path, result, bounds)
        if note:
            log.warning("%s", note)
            result.provenance["warnings"] = [note]
        results.append(result)
    return SourceResult(
        buildings=[b for r in results for b in r.buildings],
        surfaces=[s for r in results for s in r.surfaces],
        provenance=_merge_provenance(results),
    )


def _coverage_warning(field: str, path: str, result: SourceResult, bounds) -> str | None:
    """The warning for a file whose layer is empty and whose data does not cover ``bounds``; else None."""
    if result.buildings if field == "buildings" else result.surfaces:
        return None
    name = Path(path).name
    if result.extent is None:
        return f"{field}: {name} holds no data the reader uses"
    west, south, east, north = result.extent
    if west <= bounds[0] and south <= bounds[1] and east >= bounds[2] and north >= bounds[3]:
        return None  # the file covers the square, which has none: "no buildings in the scene square" says it
    return (
        f"{field}: {name} has no {field} in the scene's bounds (lon {bounds[0]:.4f}..{bounds[2]:.4f}, "
        f"lat {bounds[1]:.4f}..{bounds[3]:.4f}): its data lies in lon {west:.4f}..{east:.4f}, "
        f"lat {south:.4f}..{north:.4f}"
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
    warnings = [w for r in results for w in r.provenance.get("warnings", [])]
    if warnings:
        merged["warnings"] = warnings
    return merged


def _merge_skipped(results: list[SourceResult]) -> dict[str, int]:
    """The ``skipped`` counts of several readings, summed per key."""
    total: dict[str, int] = {}
    for result in results:
        for key, count in result.provenance.get("skipped", {}).items():
            total[key] = total.get(key, 0) + count
    return total
