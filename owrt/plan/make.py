"""A plan validated: its area, sites, channel, receiver, radio settings and far field (:func:`make_plan`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from owrt import farfield, linkbudget, measurement
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.geometry.grid import Grid
from owrt.plan.sites import Site, make_site, site_arguments
from owrt.radio import RadioRequest, make_request
from owrt.spec import DEFAULT_MAX_RADIUS_M, MIN_RADIUS_M, number_in, one_of

THERMAL_NOISE_DBM_PER_HZ = 10 * math.log10(1.380649e-23 * 290.0 * 1e3)  # kT at 290 K: -173.98 dBm/Hz

MAX_PLAN_CELLS = 16_000_000
DEFAULT_MAX_AREA_RADIUS_M = 10_000.0

LINK_FIELDS = ("rx_gain_dbi", "subcarrier_spacing_hz", "shadowing_sigma_db")  # the link budget's own settings
FAR_FIELDS = ("far_field", "clutter")
FAR_FIELD_MODELS, CLUTTER_MODELS = ("itm", "none"), ("ray-traced", "p2108", "none")
CUTOFF_BELOW_NOISE_DB = 10.0  # with 10 log10(sectors): all the sectors cut off together stay 10 dB below the noise
FAR_SITE_MAX_M = 20_000.0  # a site whose square misses the area still counts within this of the area's edge

RADIO_FIELDS = (  # the radio settings make_plan takes: those of owrt.radio.make_request but transmitters and metric
    "frequency_hz", "cell_size_m", "rx_height_m", "pattern", "polarization", "samples_per_tx", "max_depth",
    "diffraction", "lattices", "seed",
)  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Plan:
    """A validated plan (:func:`make_plan`); ``skipped`` names the given sites left out (beyond the far
    field's FAR_SITE_MAX_M, or, with ``far_field`` "none", whose square misses the area)."""

    latitude: float
    longitude: float
    radius_m: float
    sites: tuple[Site, ...]
    radio: RadioRequest  # without transmitters: each site's are its sectors (site_request)
    site_radius_m: float
    bandwidth_hz: float
    noise_figure_db: float
    min_rss_dbm: float
    min_sinr_db: float
    skipped: tuple[str, ...] = ()
    rx_gain_dbi: float = 0.0  # the receiver's antenna (the maps' receivers are isotropic)
    subcarrier_spacing_hz: float = 30e3  # with the bandwidth: the resource blocks of RSRP and RSRQ
    shadowing_sigma_db: float = 8.0  # lognormal shadowing: the coverage probability's spread
    far_field: str = "itm"  # beyond each site's square: "itm" (free space without a ground) or "none"
    clutter: str = "ray-traced"  # what the far field adds for buildings: "ray-traced", "p2108" or "none"

    @property
    def noise_dbm(self) -> float:
        """Thermal noise over the bandwidth plus the receiver's noise figure."""
        return THERMAL_NOISE_DBM_PER_HZ + 10 * math.log10(self.bandwidth_hz) + self.noise_figure_db

    @property
    def cutoff_dbm(self) -> float:
        """Below this a sector's far field is left out: the noise less CUTOFF_BELOW_NOISE_DB and 10 log10 of
        the number of sectors, so that all of them left out together add at most 0.41 dB to the noise."""
        sectors = sum(len(site.sectors) for site in self.sites)
        return self.noise_dbm - CUTOFF_BELOW_NOISE_DB - 10 * math.log10(sectors)

    def site_centre(self, site: Site) -> tuple[float, float]:
        """(latitude, longitude) of ``site``'s scene: the site moved by less than half a cell each way so that
        its map's cells are the plan's cells (the plan takes each site cell whole, never half of two)."""
        east, north, _ = self.frame.to_local(site.longitude, site.latitude)
        cell, shift = self.radio.cell_size_m, self.site_radius_m - self.radius_m  # the two grids' south-west corners
        snapped = [round((float(v) - shift) / cell) * cell + shift for v in (east, north)]
        longitude, latitude, _ = self.frame.to_geographic(*snapped)
        return float(latitude), float(longitude)

    def ray_traced(self, site: Site) -> bool:
        """Whether ``site``'s square reaches the area (else only its far field does)."""
        east, north, _ = self.frame.to_local(site.longitude, site.latitude)
        return bool(max(abs(float(east)), abs(float(north))) - self.site_radius_m < self.radius_m)

    @property
    def frame(self) -> SceneFrame:
        return SceneFrame(self.latitude, self.longitude, 0.0, self.radius_m)

    def grid(self) -> Grid:
        """The plan grid: cells of ``radio.cell_size_m`` from the area's south-west corner, covering it."""
        return Grid.covering(self.radius_m, self.radio.cell_size_m)

    def arguments(self) -> dict:
        """The keyword arguments of :func:`make_plan` that give this plan again (JSON types)."""
        return {
            "sites": [site_arguments(s) for s in self.sites],
            **{k: getattr(self.radio, k) for k in RADIO_FIELDS},
            "area": {"latitude": self.latitude, "longitude": self.longitude, "radius_m": self.radius_m},
            **{
                k: getattr(self, k)
                for k in (
                    "site_radius_m",
                    "bandwidth_hz",
                    "noise_figure_db",
                    "min_rss_dbm",
                    "min_sinr_db",
                    *LINK_FIELDS,
                    *FAR_FIELDS,
                )
            },
        }


def make_plan(
    sites,
    *,
    frequency_hz: float,
    area: dict | None = None,
    bbox=None,
    site_radius_m: float = 500.0,
    bandwidth_hz: float = 20e6,
    noise_figure_db: float = 7.0,
    min_rss_dbm: float = -100.0,
    min_sinr_db: float = 0.0,
    rx_gain_dbi: float = 0.0,
    subcarrier_spacing_hz: float = 30e3,
    shadowing_sigma_db: float = 8.0,
    far_field: str = "itm",
    clutter: str = "ray-traced",
    cell_size_m: float = 10.0,
    rx_height_m: float = 1.5,
    pattern: str = "tr38901",
    polarization: str = "V",
    samples_per_tx: int = 10**6,
    max_depth: int = 3,
    diffraction: bool = True,
    lattices: int = 4,
    seed: int = 42,
    max_area_radius_m: float = DEFAULT_MAX_AREA_RADIUS_M,
    max_site_radius_m: float = DEFAULT_MAX_RADIUS_M,
) -> Plan:
    """Validate a plan; every error names its field and the allowed range.

    The area is ``area`` (latitude, longitude, radius_m), else the square around ``bbox`` (west,
    south, east, north in degrees), else the square around the sites that holds every site's square.
    Beyond its square each site counts through the far field (``far_field`` "itm": ITM on the terrain;
    :mod:`owrt.farfield`), also a site whose square misses the area, within FAR_SITE_MAX_M of it; with
    ``far_field`` "none" a site counts only in its square. The far field's ``clutter``: "ray-traced"
    (each sector's far field offset by the median of its ray-traced map less its far field on the
    ring of EDGE_RING_CELLS inside its square; a sector without one takes the plan's median), "p2108"
    (ITU-R P.2108 section 3.2's median at receivers within CLUTTER_RADIUS_M of a building) or "none".
    Sites left out are named in ``Plan.skipped``. The link budget:
    each sector's feeder loss and carrier, the receiver's ``rx_gain_dbi`` and ``noise_figure_db``, the
    channel's ``bandwidth_hz`` and ``subcarrier_spacing_hz`` (an NR FR1 channel of TS 38.101-1 Table
    5.3.2-1), and the lognormal ``shadowing_sigma_db`` of the coverage probability (:mod:`owrt.linkbudget`).
    """
    if not isinstance(sites, (list, tuple)) or not sites:
        raise InvalidSpecError("sites", "give at least one site")
    made = [make_site(f"sites.{i}", s) for i, s in enumerate(sites)]
    names = [s.name for s in made]
    if len(set(names)) < len(names):
        raise InvalidSpecError(
            "sites", f"site names must be unique: {sorted({n for n in names if names.count(n) > 1})[:5]}"
        )
    site_radius_m = number_in("site_radius_m", site_radius_m, MIN_RADIUS_M, max_site_radius_m)
    cell_size_m, rx_height_m = measurement.validate(site_radius_m, cell_size_m, rx_height_m)
    radio = make_request(
        (),
        frequency_hz=frequency_hz,
        pattern=pattern,
        polarization=polarization,
        cell_size_m=cell_size_m,
        rx_height_m=rx_height_m,
        samples_per_tx=samples_per_tx,
        max_depth=max_depth,
        seed=seed,
        diffraction=diffraction,
        lattices=lattices,
        metric="rss",
    )
    subcarrier_spacing_hz = number_in("subcarrier_spacing_hz", subcarrier_spacing_hz, 15e3, 60e3)
    linkbudget.resource_blocks(number_in("bandwidth_hz", bandwidth_hz, 1e3, 1e10), subcarrier_spacing_hz)
    latitude, longitude, radius_m = _area(made, area, bbox, site_radius_m)
    radius_m = number_in("area.radius_m", radius_m, cell_size_m / 2, max_area_radius_m)
    if Grid.covering(radius_m, cell_size_m).cells ** 2 > MAX_PLAN_CELLS:
        raise InvalidSpecError(
            "cell_size_m", f"{cell_size_m:g} m gives more than {MAX_PLAN_CELLS:,} plan cells over +-{radius_m:g} m"
        )
    frame = SceneFrame(latitude, longitude, 0.0, radius_m)
    east, north, _ = frame.to_local([s.longitude for s in made], [s.latitude for s in made])
    off_area_m = np.maximum(np.abs(east), np.abs(north)) - radius_m  # to the area's edge
    traced = off_area_m < site_radius_m
    if not traced.any():
        raise InvalidSpecError("sites", f"no site's square (+-{site_radius_m:g} m) reaches the area")
    far_field, clutter = one_of("far_field", far_field, FAR_FIELD_MODELS), one_of("clutter", clutter, CLUTTER_MODELS)
    inside = traced | ((far_field != "none") & (off_area_m < FAR_SITE_MAX_M))
    if far_field != "none":
        _check_far_field(made, radio, clutter == "p2108")
    return Plan(
        latitude,
        longitude,
        radius_m,
        tuple(s for s, keep in zip(made, inside) if keep),
        radio,
        site_radius_m,
        number_in("bandwidth_hz", bandwidth_hz, 1e3, 1e10),
        number_in("noise_figure_db", noise_figure_db, 0.0, 30.0),
        number_in("min_rss_dbm", min_rss_dbm, -200.0, 100.0),
        number_in("min_sinr_db", min_sinr_db, -50.0, 60.0),
        tuple(s.name for s, keep in zip(made, inside) if not keep),
        number_in("rx_gain_dbi", rx_gain_dbi, -30.0, 50.0),
        subcarrier_spacing_hz,
        number_in("shadowing_sigma_db", shadowing_sigma_db, 0.1, 30.0),
        far_field,
        clutter,
    )


def _check_far_field(sites: list[Site], radio: RadioRequest, clutter: bool) -> None:
    """The far field's models' limits: each carrier's frequency, the antennas' heights (ITM's 0.5 m and up)."""
    farfield.check_frequency("frequency_hz", radio.frequency_hz, clutter)
    low, high = farfield.ITM_HEIGHT_M
    if not low <= radio.rx_height_m <= high:
        raise InvalidSpecError(
            "rx_height_m", f"the far field's ITM takes {low:g}-{high:g} m, got {radio.rx_height_m:g}"
        )
    for i, site in enumerate(sites):
        if not low <= site.height_agl <= high:
            raise InvalidSpecError(
                f"sites.{i}.height_agl", f"the far field's ITM takes {low:g}-{high:g} m, got {site.height_agl:g}"
            )
        for k, sector in enumerate(site.sectors):
            if sector.frequency_hz is not None:
                farfield.check_frequency(f"sites.{i}.sectors.{k}.frequency_hz", sector.frequency_hz, clutter)


def _area(sites: list[Site], area: dict | None, bbox, site_radius_m: float) -> tuple[float, float, float]:
    """(latitude, longitude, radius_m) of the plan's square."""
    if area is not None and bbox is not None:
        raise InvalidSpecError("area", "give an area or a bbox, not both")
    if area is not None:
        if not isinstance(area, dict) or set(area) != {"latitude", "longitude", "radius_m"}:
            raise InvalidSpecError("area", "must have latitude, longitude and radius_m")
        return (
            number_in("area.latitude", area["latitude"], -90.0, 90.0),
            number_in("area.longitude", area["longitude"], -180.0, 180.0),
            area["radius_m"],
        )
    if bbox is not None:
        if not isinstance(bbox, (list, tuple)) or len(bbox) != 4:
            raise InvalidSpecError("bbox", "must be [west, south, east, north] in degrees")
        west, east = (number_in(f"bbox.{k}", bbox[k], -180.0, 180.0) for k in (0, 2))
        south, north = (number_in(f"bbox.{k}", bbox[k], -90.0, 90.0) for k in (1, 3))
        if not (west < east and south < north):
            raise InvalidSpecError("bbox", f"must have west < east and south < north, got {list(bbox)}")
        corners = ([west, east, west, east], [south, south, north, north])
        edge_m = 0.0
    else:
        corners = ([s.longitude for s in sites], [s.latitude for s in sites])
        edge_m = site_radius_m
    longitude, latitude = (min(corners[0]) + max(corners[0])) / 2, (min(corners[1]) + max(corners[1])) / 2
    east, north, _ = SceneFrame(latitude, longitude, 0.0, 1.0).to_local(*corners)
    return latitude, longitude, float(max(np.abs(east).max(), np.abs(north).max()) + edge_m)
