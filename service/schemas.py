"""Request and response bodies (pydantic); the OpenAPI spec is generated from these."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, StringConstraints

from owrt.plan import MAX_SECTORS, SITE_NAME
from owrt.spec import (
    ANTENNA_PATTERNS,
    DEFAULTS,
    MATERIAL_PROFILES,
    MAX_TERRAIN_RESOLUTION_M,
    MIN_RADIUS_M,
    MIN_TERRAIN_RESOLUTION_M,
    POLARIZATIONS,
    STOREY_HEIGHT_RANGE_M,
    TERRAIN_MODES,
    TERRAIN_TOLERANCE_RANGE_M,
)

# strict JSON types ("43.7" is not a number, true is not a radius), finite numbers, unknown fields refused
REQUEST = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)
Source = Annotated[str, StringConstraints(min_length=1, max_length=512)]
Sources = Source | Annotated[list[Source], Field(min_length=1, max_length=16)]

Azimuth = Annotated[float, Field(ge=0, lt=360, description="boresight, degrees from north, clockwise")]
Downtilt = Annotated[float, Field(ge=-90, le=90, description="boresight below the horizon, degrees")]
PATTERN_HELP = (
    f"one of Sionna's antenna patterns ({', '.join(ANTENNA_PATTERNS)}; tr38901: a 3GPP TR 38.901 sector, 8 dBi, "
    "65 degree beams) or a Planet/MSI pattern file (.msi, .pln) in the service's source directory"
)

JobStatus = Literal["queued", "running", "succeeded", "failed"]


class SceneOptions(BaseModel):
    """The scene options of :func:`owrt.spec.make_spec`.

    Local source files are named relative to the service's source directory.
    """

    model_config = REQUEST
    buildings: Sources = DEFAULTS["buildings"]
    surfaces: Sources = DEFAULTS["surfaces"]
    terrain: Literal[TERRAIN_MODES] = DEFAULTS["terrain"]
    terrain_source: Sources = DEFAULTS["terrain_source"]
    material_profile: Literal[MATERIAL_PROFILES] = DEFAULTS["material_profile"]
    terrain_resolution_m: float | None = Field(
        default=DEFAULTS["terrain_resolution_m"], ge=MIN_TERRAIN_RESOLUTION_M, le=MAX_TERRAIN_RESOLUTION_M
    )
    storey_height_m: float = Field(
        default=DEFAULTS["storey_height_m"], ge=STOREY_HEIGHT_RANGE_M[0], le=STOREY_HEIGHT_RANGE_M[1]
    )
    terrain_tolerance_m: float | None = Field(
        default=DEFAULTS["terrain_tolerance_m"],
        ge=TERRAIN_TOLERANCE_RANGE_M[0],
        le=TERRAIN_TOLERANCE_RANGE_M[1],
        description="largest vertical error of the ground against the terrain grid; null: the full grid",
    )


class SceneRequest(SceneOptions):
    """A place (the square of ``radius_m`` around it) and its scene options."""

    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    radius_m: float = Field(ge=MIN_RADIUS_M)


class Transmitter(BaseModel):
    model_config = REQUEST
    name: str | None = Field(
        default=None, min_length=1, max_length=64, description="the band's name in the GeoTIFF; null: tx<index>"
    )
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    height_agl: float = Field(ge=0, le=1000, description="metres above the modelled ground")
    power_dbm: float = Field(default=30.0, ge=-50, le=90)
    pattern: str = Field(
        default="iso",
        max_length=1024,
        description=f"{PATTERN_HELP}; transmitters of several patterns are solved in one scene each and joined",
    )
    polarization: Literal[POLARIZATIONS] = Field(default="V")
    azimuth_deg: Azimuth = 0.0
    downtilt_deg: Downtilt = 0.0
    frequency_hz: float | None = Field(
        default=None, gt=0, le=1e12, description="this transmitter's carrier; null: the request's frequency_hz"
    )


class RadioMapRequest(BaseModel):
    model_config = REQUEST
    scene_id: str = Field(pattern=r"^[0-9a-f]{20}$")
    transmitters: list[Transmitter] = Field(min_length=1, max_length=256)
    frequency_hz: float = Field(gt=0, le=1e12)
    cell_size_m: float = Field(
        default=5.0,
        gt=0,
        le=10_000,
        validation_alias=AliasChoices("cell_size_m", "cell_size"),
        description="measurement cell size, metres (cell_size: the former name, still accepted)",
    )
    rx_height_m: float = Field(
        default=1.5,
        gt=0,
        le=1000,
        validation_alias=AliasChoices("rx_height_m", "rx_height"),
        description="receiver height above the modelled ground, metres (rx_height: the former name, still accepted)",
    )
    samples_per_tx: Annotated[int, Field(ge=1, le=10**10)] | Literal["auto"] = Field(
        default=10**6,
        description="rays per transmitter, or 'auto': enough for the farthest cell to expect 4 direct rays, "
        "at most 1e7",
    )
    max_depth: int = Field(default=3, ge=0, le=10)
    seed: int = Field(default=42, ge=0, le=2**31 - 1)
    diffraction: bool = Field(
        default=True, description="first-order diffraction: fills the shadows, about 3x the solve"
    )
    lattices: int = Field(
        default=4, ge=1, le=64, description="ray lattices the rays are split over (per-cell uncertainty)"
    )
    line_of_sight: Literal["exact", "sampled"] = Field(
        default="exact", description="exact: the direct path computed for every cell; sampled: left to the rays"
    )
    metric: Literal["path_gain", "rss", "sinr"] = "path_gain"


class Point(BaseModel):
    model_config = REQUEST
    name: str | None = Field(default=None, max_length=64, description="default: its index")
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    height_agl: float = Field(default=1.5, ge=0, le=10_000, description="above the modelled ground, metres")


class PointsRequest(BaseModel):
    """Receivers at given places (:func:`owrt.points.solve`): Sionna's PathSolver from every transmitter."""

    model_config = REQUEST
    scene_id: str = Field(pattern=r"^[0-9a-f]{20}$")
    transmitters: list[Transmitter] = Field(min_length=1, max_length=256)
    points: list[Point] = Field(min_length=1, max_length=100_000)
    frequency_hz: float = Field(gt=0, le=1e12)
    samples_per_tx: int = Field(default=10**6, ge=1, le=10**10, description="rays per transmitter")
    max_depth: int = Field(default=3, ge=0, le=10)
    seed: int = Field(default=42, ge=0, le=2**31 - 1)
    diffraction: bool = Field(default=True, description="edge and wedge diffraction in the PathSolver")


class Sector(BaseModel):
    model_config = REQUEST
    azimuth_deg: Azimuth = 0.0
    downtilt_deg: Downtilt = 0.0
    power_dbm: float = Field(default=43.0, ge=-50, le=90)
    pattern: str | None = Field(default=None, max_length=1024, description=f"{PATTERN_HELP}; null: the plan's")
    feeder_loss_db: float = Field(default=0.0, ge=0, le=50, description="between the transmitter and the antenna")
    frequency_hz: float | None = Field(
        default=None, gt=0, le=1e12, description="this sector's carrier; null: the plan's (SINR counts its carrier)"
    )


class Site(BaseModel):
    model_config = REQUEST
    name: str = Field(pattern=f"^{SITE_NAME.pattern}$")
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    height_agl: float = Field(ge=0, le=1000, description="the antennas' height above the modelled ground, metres")
    sectors: list[Sector] = Field(min_length=1, max_length=MAX_SECTORS)


class PlanArea(BaseModel):
    model_config = REQUEST
    latitude: float = Field(ge=-90, le=90)
    longitude: float = Field(ge=-180, le=180)
    radius_m: float = Field(gt=0, description="half the side of the plan's square")


class PlanRequest(BaseModel):
    """A network plan (:func:`owrt.plan.make_plan`): each site becomes a job of its own, on any worker."""

    model_config = REQUEST
    sites: list[Site] = Field(min_length=1, max_length=10_000)
    frequency_hz: float = Field(gt=0, le=1e12)
    area: PlanArea | None = Field(default=None, description="default: the square around the sites' squares")
    bbox: list[float] | None = Field(
        default=None,
        min_length=4,
        max_length=4,
        description="[west, south, east, north] degrees: the area is the square around it",
    )
    site_radius_m: float = Field(
        default=500.0,
        ge=MIN_RADIUS_M,
        description="each site's scene (ray-traced) is the square of this around it; beyond, its far field",
    )
    far_field: Literal["itm", "none"] = Field(
        default="itm", description="beyond each site's square: ITM on the terrain (free space without), or none"
    )
    clutter: Literal["ray-traced", "p2108", "none"] = Field(
        default="ray-traced",
        description="what the far field adds for buildings: ray-traced (met at each square's edge), p2108, none",
    )
    bandwidth_hz: float = Field(default=20e6, ge=1e3, le=1e10, description="an NR FR1 channel (TS 38.101-1 5.3.2)")
    subcarrier_spacing_hz: float = Field(default=30e3, ge=15e3, le=60e3, description="15e3, 30e3 or 60e3")
    rx_gain_dbi: float = Field(default=0.0, ge=-30, le=50, description="the receiver's antenna gain")
    shadowing_sigma_db: float = Field(
        default=8.0, ge=0.1, le=30, description="lognormal shadowing of the coverage probability"
    )
    noise_figure_db: float = Field(default=7.0, ge=0, le=30)
    min_rss_dbm: float = Field(
        default=-100.0, ge=-200, le=100, description="coverage: the best server's RSS at least this"
    )
    min_sinr_db: float = Field(default=0.0, ge=-50, le=60, description="coverage: the SINR at least this")
    cell_size_m: float = Field(default=10.0, gt=0, le=10_000)
    rx_height_m: float = Field(default=1.5, gt=0, le=1000)
    pattern: str = Field(default="tr38901", max_length=1024, description=f"every sector's antenna: {PATTERN_HELP}")
    polarization: Literal[POLARIZATIONS] = "V"
    samples_per_tx: Annotated[int, Field(ge=1, le=10**10)] | Literal["auto"] = Field(
        default=10**6, description="rays per sector, or 'auto'"
    )
    max_depth: int = Field(default=3, ge=0, le=10)
    seed: int = Field(default=42, ge=0, le=2**31 - 1)
    diffraction: bool = True
    lattices: int = Field(default=4, ge=1, le=64)
    scene: SceneOptions = Field(default_factory=SceneOptions, description="the options of every site's scene")


class JobError(BaseModel):
    code: str
    detail: str
    stage: str | None = None


class Job(BaseModel):
    """A job's state; ``links`` name the artifacts once it has succeeded."""

    id: str
    kind: Literal["scene", "radiomap", "site", "plan", "point"]
    status: JobStatus
    stage: str | None = None
    progress: str | None = None
    attempt: int = 1
    error: JobError | None = None
    links: dict[str, str] = {}


class SiteJob(Job):
    name: str


class PlanJob(Job):
    """A plan's state, with each of its site jobs'."""

    sites: list[SiteJob] = []
    skipped_sites: list[str] = Field(default=[], description="given sites whose square misses the area")


class ErrorBody(BaseModel):
    code: str
    detail: str | list


class Health(BaseModel):
    status: Literal["ok", "unavailable"]
    queue: bool | None = None
    worker_seen_s_ago: float | None = None
