"""Material profiles: which ITU-R P.2040 radio material each scene surface gets."""

from __future__ import annotations

import math

from owrt.errors import InvalidSpecError

# surface -> Sionna ITU material name (the BSDF id; Sionna reads the type after "itu_")
PROFILES: dict[str, dict[str, str]] = {
    "itu": {
        "ground": "itu_medium_dry_ground",
        "vegetation": "itu_wood",
        "pavement": "itu_concrete",
        "water": "itu_wet_ground",
        "wall": "itu_concrete",
        "roof": "itu_metal",
    },
    "uniform": dict.fromkeys(("ground", "vegetation", "pavement", "water", "wall", "roof"), "itu_concrete"),
}
THICKNESS_M = 0.2
DATA_PROFILES = ("itu",)  # profiles that take walls and roofs from the data's materials
# A source's material value (OSM building:material / roof:material, Overture facade_material / roof_material)
# -> the closest ITU-R P.2040 material; a value not listed keeps the class default. Renders and claddings
# (plaster, stucco, tar_paper) take the mass behind them; every natural stone (and slate) is marble, the
# one stone P.2040 models; fired clay (tiles) is brick; solar panels are metal-backed.
DATA_MATERIALS: dict[str, str] = {
    **dict.fromkeys(
        (
            "concrete",
            "reinforced_concrete",
            "cement_block",
            "concrete_block",
            "plaster",
            "stucco",
            "eternit",
            "asbestos",
            "tar_paper",
        ),
        "itu_concrete",
    ),
    **dict.fromkeys(("brick", "clay", "roof_tiles", "tile", "tiles", "clay_tiles"), "itu_brick"),
    **dict.fromkeys(("stone", "sandstone", "limestone", "granite", "marble", "slate"), "itu_marble"),
    **dict.fromkeys(("glass", "mirror", "acrylic_glass"), "itu_glass"),
    **dict.fromkeys(("wood", "timber", "timber_framing"), "itu_wood"),
    **dict.fromkeys(
        (
            "metal",
            "metal_sheet",
            "metal_plates",
            "steel",
            "aluminium",
            "aluminum",
            "copper",
            "zinc",
            "tin",
            "lead",
            "solar_panels",
        ),
        "itu_metal",
    ),
}


def material_for(profile: str, surface: str) -> str:
    """The ITU material name for ``surface`` under ``profile``."""
    if profile not in PROFILES:
        raise InvalidSpecError("material_profile", f"must be one of {', '.join(map(repr, PROFILES))}, got {profile!r}")
    if surface not in PROFILES[profile]:
        raise InvalidSpecError("surface", f"must be one of {', '.join(map(repr, PROFILES[profile]))}, got {surface!r}")
    return PROFILES[profile][surface]


def building_material(profile: str, surface: str, value: str | None) -> tuple[str, str | None]:
    """The ITU material of a building's ``surface`` (wall, roof), and the one ``value`` names (None if unknown)."""
    named = DATA_MATERIALS.get(value or "")
    return (named if named and profile in DATA_PROFILES else material_for(profile, surface)), named


def check_frequency_ranges(frequency_hz, ranges_ghz: dict[str, list[list[float]]]) -> None:
    """Raise :class:`InvalidSpecError` unless ``frequency_hz`` is a positive frequency inside the
    ITU-R P.2040 range of every material in ``ranges_ghz`` (name -> [[low, high] GHz, ...])."""
    try:
        frequency_hz = float(frequency_hz)
    except (TypeError, ValueError):
        raise InvalidSpecError("frequency_hz", f"must be a number, got {frequency_hz!r}") from None
    if not math.isfinite(frequency_hz) or frequency_hz <= 0:
        raise InvalidSpecError("frequency_hz", f"must be a positive number of hertz, got {frequency_hz!r}")
    ghz = frequency_hz / 1e9
    for name, ranges in sorted(ranges_ghz.items()):
        if not any(low <= ghz <= high for low, high in ranges):
            allowed = ", ".join(f"{low:g}-{high:g} GHz" for low, high in ranges)
            raise InvalidSpecError(
                "frequency_hz", f"{ghz:g} GHz is outside the ITU-R P.2040 range of {name} ({allowed})"
            )
