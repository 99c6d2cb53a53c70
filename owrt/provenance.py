"""Provenance: what a scene was made from, what was assumed, and what a user should be warned of."""

from __future__ import annotations

import os
import platform
import sys
from pathlib import Path

import owrt
from owrt.geometry import buildings as bld
from owrt.geometry.sea import sea_warnings
from owrt.geometry.surfaces import GROUND_CLASSES
from owrt.materials import material_for

BUILDING_NOTES = (  # count key -> what a warning says about it
    ("boundary_excluded_building_count", "buildings crossing the square boundary were excluded"),
    ("boundary_excluded_part_count", "building parts crossing the square boundary were excluded"),
    ("repaired_footprint_count", "footprints were repaired (self-intersection, duplicate points, slivers)"),
    ("dropped_invalid_footprint_count", "footprints were unusable after repair and dropped"),
    ("dropped_height_not_above_base_count", "buildings had a height not above their base and were dropped"),
    ("height_from_levels_count", "building heights came from levels x storey height"),
    ("height_from_class_default_count", "building heights came from a class default"),
    ("outline_replaced_by_parts_count", "building outlines were replaced by their parts"),
    (
        "roof_raised_above_uphill_ground_count",
        f"roofs on slopes were raised to stand at least min(height, {bld.ROOF_MIN_EXPOSED_M:g} m) "
        "above their uphill ground",
    ),
    ("wall_material_unknown_count", "facade materials in the data are not modelled and took the wall default"),
    ("roof_material_unknown_count", "roof materials in the data are not modelled and took the roof default"),
)
SKIPPED_NOTES = {  # a reader's provenance["skipped"] key -> what a warning says about it
    "ways_missing_nodes": "ways reference nodes missing from the extract and were skipped",
    "relations_missing_members": "multipolygons miss member ways or nodes in the extract and were skipped",
}
# Readers name their own library in their source's provenance ("reader"); these run on every compile.
VERSIONS = {
    "numpy": ("numpy", "__version__"),
    "shapely": ("shapely", "__version__"),
    "geos": ("shapely", "geos_version_string"),
}


def summary(counts, ground_facts: dict, dem, building_provenance: dict, surface_provenance: dict) -> dict:
    """scene_info.json's provenance block: the building provider and release, every count, the warnings."""
    return {
        "building_provider": building_provenance["provider"],
        "building_release": building_provenance.get("release"),
        "exported_building_count": counts["exported_building_count"],
        "exported_part_count": counts["exported_part_count"],
        "boundary_excluded_building_count": counts["boundary_excluded_building_count"],
        "counts": dict(sorted(counts.items())),
        "warnings": warnings(counts, ground_facts, dem, building_provenance, surface_provenance),
    }


def warnings(counts, ground_facts: dict, dem, building_provenance: dict, surface_provenance: dict) -> list[str]:
    """One sentence per assumption, repair or loss a user should know of."""
    notes = []
    readings = {id(p): p for p in (building_provenance, surface_provenance)}.values()  # one file may give both
    for key, text in SKIPPED_NOTES.items():
        skipped = sum(p.get("skipped", {}).get(key, 0) for p in readings)
        if skipped:
            notes.append(f"{skipped} {text}")
    notes += [note for p in readings for note in p.get("warnings", [])]  # the readers' own: a file off the square
    if not counts["exported_building_count"] and not counts["exported_part_count"]:
        notes.append("no buildings in the scene square")
    notes += [f"{counts[key]} {text}" for key, text in BUILDING_NOTES if counts[key]]
    for key, value in ground_facts.get("surface_counts", {}).items():
        if key.startswith("road_width_from_") and key != "road_width_from_width" and value:
            notes.append(f"{value} road widths assumed from {key.removeprefix('road_width_from_')}")
    notes += sea_warnings(ground_facts.get("surface_counts", {}))
    if dem is not None and dem.void_count:
        notes.append(f"{dem.void_count} elevation voids filled from their neighbours")
    if building_provenance.get("fallback_reason"):
        notes.append(f"buildings from OpenStreetMap (Overpass): {building_provenance['fallback_reason']}")
    return notes


def software_versions(spec) -> dict:
    """Versions of owrt, Python, every compile's libraries, and pydelatin and pythoncdt where they made the ground."""
    versions = {"owrt": owrt.__version__, "compiler": owrt.COMPILER_VERSION, "python": platform.python_version()}
    for name, (module, attribute) in VERSIONS.items():
        versions[name] = str(getattr(sys.modules[module], attribute))
    if spec.terrain != "none" and spec.terrain_tolerance_m is not None:
        import pydelatin
        import pythoncdt

        versions["pydelatin"], versions["pythoncdt"] = pydelatin.__version__, pythoncdt.__version__
    return versions


def record(spec, frame, sources: dict, materials: dict, tolerance_note_m: float | None) -> dict:
    """provenance.json: sources, releases, licences, attribution, frame, materials, assumptions, software."""
    return {
        "sources": sources,
        "releases": {name: s.get("release") for name, s in sources.items()},
        "licences": sorted({s["licence"] for s in sources.values() if s.get("licence")}),
        "attribution": sorted({s["attribution"] for s in sources.values() if s.get("attribution")}),
        "frame": frame.as_dict(),
        "material_profile": spec.material_profile,
        "materials": materials,
        "assumptions": {
            "storey_height_m": spec.storey_height_m,
            "building_class_heights_m": bld.CLASS_HEIGHT_M,
            "default_building_height_m": bld.DEFAULT_HEIGHT_M,
            "wall_embedding_m": bld.EMBED_M,
            "terrain_tolerance_m": spec.terrain_tolerance_m,
            "class_border_simplification_m": tolerance_note_m,
        },
        "software": software_versions(spec),
    }


def surface_materials(profile: str) -> dict:
    """The material of each ground class and of walls and roofs under ``profile``."""
    return {surface: material_for(profile, surface) for surface in (*GROUND_CLASSES, "wall", "roof")}


def relative_paths(document, root: Path):
    """``document`` with every string that names a path below ``root`` made relative to it."""
    if isinstance(document, dict):
        return {key: relative_paths(value, root) for key, value in document.items()}
    if isinstance(document, list):
        return [relative_paths(value, root) for value in document]
    if isinstance(document, str) and document.startswith(f"{root}{os.sep}"):
        return document[len(str(root)) + 1 :]
    return document
