"""Material profiles: which ITU-R P.2040 radio material each scene surface gets."""

from __future__ import annotations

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


def material_for(profile: str, surface: str) -> str:
    """The ITU material name for ``surface`` under ``profile``."""
    if profile not in PROFILES:
        raise InvalidSpecError("material_profile", f"must be one of {', '.join(map(repr, PROFILES))}, got {profile!r}")
    return PROFILES[profile][surface]
