"""The far field: a plan sector's signal beyond its ray-traced square (:mod:`owrt.plan`).

The loss is the ITS Irregular Terrain Model (Longley-Rice) in point-to-point mode on the terrain
profile read from the plan's terrain source, through ``itmlogic`` (a Python port of ITM 1.2.2; it
gives NTIA's ITM v1.4 point-to-point test vectors within 0.03 dB, tests/unit/test_farfield.py), the
median in time, location and situation (ITM_SETTINGS: average ground, a continental temperate
climate), plus at receivers among buildings the median clutter loss of ITU-R P.2108 section 3.2
(the statistical model for terrestrial paths in urban and suburban clutter, applied at the
receiver's end: the sites stand above the clutter). Without a ground (terrain "none") the loss is
free space and there is no clutter.

ITM is evaluated on a polar grid around each site (AZIMUTH_STEP_DEG, radii growing by
RADIUS_RATIO), only at the nodes that the requested points need, each node on its own profile
from the site (DEM samples every PROFILE_SPACING_M); a point takes the bilinear interpolation of
the loss in azimuth and log radius. The antenna pattern is applied afterwards, toward each point.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from owrt.errors import InvalidSpecError

AZIMUTH_STEP_DEG = 1.0  # between radials: 17 m apart at 1 km, 52 m at 3 km
RADIUS_RATIO = 1.04  # between nodes along a radial: 4 % of the distance
PROFILE_SPACING_M = 25.0  # DEM samples along a profile (at least MIN_PROFILE_POINTS)
MIN_PROFILE_POINTS = 10
ITM_SETTINGS = {  # ITM's inputs besides the path: NTIA's defaults for average ground, median variability
    "epsilon": 15.0,  # relative permittivity of the ground
    "sigma_s_per_m": 0.005,  # its conductivity
    "climate": 5,  # continental temperate
    "n0_n_units": 301.0,  # surface refractivity at sea level
    "mdvar": 12,  # mobile mode, location variability folded into the situation (point to point)
    "time_percent": 50.0,
    "location_percent": 50.0,
    "situation_percent": 50.0,
}
ITM_FREQUENCY_HZ = (20e6, 20e9)
ITM_HEIGHT_M = (0.5, 3000.0)
P2108_FREQUENCY_HZ = (0.5e9, 67e9)
P2108_MIN_DISTANCE_M = 250.0


def check_frequency(field: str, frequency_hz: float, clutter: bool) -> None:
    """An error naming ``field`` where ITM (and P.2108, with ``clutter``) does not cover the frequency."""
    models = [("ITM", ITM_FREQUENCY_HZ)] + [("P.2108", P2108_FREQUENCY_HZ)] * clutter
    for model, (low, high) in models:
        if not low <= frequency_hz <= high:
            raise InvalidSpecError(
                field,
                f"the far field's {model} covers {low / 1e9:g}-{high / 1e9:g} GHz, got {frequency_hz / 1e9:g} GHz "
                '(far_field="none" leaves each site to its square)',
            )


def free_space_loss_db(distance_m, frequency_hz: float) -> np.ndarray:
    """20 log10(4 pi d / lambda)."""
    return 20 * np.log10(4 * np.pi * np.asarray(distance_m, float) * frequency_hz / 299_792_458.0)


def itm_loss_db(elevation_m: np.ndarray, spacing_m: float, tx_height_m: float, rx_height_m: float,
                frequency_hz: float, polarization: str = "V", **settings) -> float:  # fmt: skip
    """ITM's basic transmission loss (dB) over a profile of ground heights ``elevation_m`` (above sea
    level, ``spacing_m`` apart, from the transmitter to the receiver), the antennas ``tx_height_m``
    and ``rx_height_m`` above the ground, ``polarization`` "V" vertical and any other horizontal (ITM
    knows those two); ``settings`` override ITM_SETTINGS. The path's height
    for the refractivity is the mean of the profile without its first and last 10 %, as in NTIA's
    ITM v1.4."""
    from itmlogic.misc.qerfi import qerfi
    from itmlogic.preparatory_subroutines.qlrpfl import qlrpfl
    from itmlogic.statistics.avar import avar

    given = {**ITM_SETTINGS, **settings}
    points = len(elevation_m) - 1
    tenth = int(0.1 * points)
    path_height_m = float(np.mean(elevation_m[tenth : points - tenth + 1]))
    wave_number = frequency_hz / 1e6 / 47.7
    refractivity = given["n0_n_units"] * math.exp(-path_height_m / 9460.0)
    impedance = complex(given["epsilon"], 376.62 * given["sigma_s_per_m"] / wave_number)
    ground = np.sqrt(impedance - 1) / (impedance if polarization == "V" else 1)
    prop = {
        "hg": [tx_height_m, rx_height_m], "fmhz": frequency_hz / 1e6, "wn": wave_number, "ens": refractivity,
        "gme": 157e-9 * (1 - 0.04665 * math.exp(refractivity / 179.3)), "zgnd": ground, "klim": given["climate"],
        "klimx": 0, "mdvarx": given["mdvar"], "lvar": 5, "kwx": 0,
        "pfl": [points, float(spacing_m), *map(float, elevation_m)],
    }  # fmt: skip
    prop = qlrpfl(prop)
    deviates = qerfi([given[f"{k}_percent"] / 100 for k in ("time", "location", "situation")])
    variability_db, _ = avar(*deviates, prop)
    return float(free_space_loss_db(prop["dist"], frequency_hz) + variability_db)


def clutter_loss_db(frequency_hz: float, distance_m, percent: float = 50.0) -> np.ndarray:
    """ITU-R P.2108 section 3.2: the terrestrial clutter loss (dB) not exceeded at ``percent`` of
    locations, for one end of a path ``distance_m`` long (at least 250 m), capped at its 2 km value
    (eq. 6)."""
    from scipy.stats import norm

    f_ghz = frequency_hz / 1e9
    d_km = np.maximum(np.asarray(distance_m, float), P2108_MIN_DISTANCE_M) / 1e3

    def loss(d):
        l_l = -2 * np.log10(10 ** (-5 * np.log10(f_ghz) - 12.5) + 10**-16.5)  # eq. 4a
        l_s = 32.98 + 23.9 * np.log10(d) + 3 * np.log10(f_ghz)  # eq. 5a
        w_l, w_s = 10 ** (-0.2 * l_l), 10 ** (-0.2 * l_s)
        sigma = np.sqrt((4.0**2 * w_l + 6.0**2 * w_s) / (w_l + w_s))  # eq. 3b: sigma_l 4 dB, sigma_s 6 dB
        return -5 * np.log10(w_l + w_s) - sigma * norm.isf(percent / 100)  # eq. 3a

    return np.minimum(loss(d_km), loss(2.0))


def site_loss_db(
    elevation_m: Callable | None,
    site_east_m: float,
    site_north_m: float,
    tx_height_m: float,
    rx_height_m: float,
    frequency_hz: float,
    east_m: np.ndarray,
    north_m: np.ndarray,
    to_lonlat: Callable,
    polarization: str = "V",
) -> tuple[np.ndarray, np.ndarray]:
    """(loss in dB, unit directions [n, 3] from the antenna toward each receiver) from a site at (``site_east_m``,
    ``site_north_m``) of a plan frame to points (``east_m``, ``north_m``): ITM on the polar grid,
    interpolated. ``elevation_m(lon, lat)`` gives the ground above sea level (None: no ground, free
    space, heights above 0); ``to_lonlat(east, north)`` the plan frame's geographic coordinates."""
    dx, dy = np.asarray(east_m, float) - site_east_m, np.asarray(north_m, float) - site_north_m
    distance = np.hypot(dx, dy)
    if elevation_m is None:
        rise = np.full(distance.shape, rx_height_m - tx_height_m)
        return free_space_loss_db(np.hypot(distance, rise), frequency_hz), _unit(dx, dy, rise)
    step = np.radians(AZIMUTH_STEP_DEG)
    radials = round(2 * np.pi / step)
    azimuth = np.arctan2(dx, dy) % (2 * np.pi) / step  # in radial steps, clockwise from north
    inner_m = max(float(distance.min()) / RADIUS_RATIO, PROFILE_SPACING_M)
    radial_steps = np.log(np.maximum(distance, inner_m) / inner_m) / np.log(RADIUS_RATIO)
    a0, r0 = np.floor(azimuth).astype(int), np.floor(radial_steps).astype(int)
    nodes = np.unique(
        np.concatenate([np.stack([(a0 + i) % radials, r0 + j], 1) for i in (0, 1) for j in (0, 1)]), axis=0
    )
    loss = np.full((radials, int(r0.max()) + 2), np.nan)
    site_ground = float(elevation_m(*to_lonlat(site_east_m, site_north_m)))
    for radial in np.unique(nodes[:, 0]):
        steps = nodes[nodes[:, 0] == radial, 1]
        reach = inner_m * RADIUS_RATIO ** float(steps.max())
        along = np.linspace(0.0, reach, max(int(np.ceil(reach / PROFILE_SPACING_M)), 1) + 1)
        theta = radial * step
        ground = elevation_m(*to_lonlat(site_east_m + along * np.sin(theta), site_north_m + along * np.cos(theta)))
        ground[0] = site_ground
        for j in steps:
            d = inner_m * RADIUS_RATIO ** float(j)
            points = max(int(np.ceil(d / PROFILE_SPACING_M)), MIN_PROFILE_POINTS)
            profile = np.interp(np.linspace(0.0, d, points + 1), along, ground)
            loss[radial, j] = itm_loss_db(profile, d / points, tx_height_m, rx_height_m, frequency_hz, polarization)
    fa, fr = azimuth - a0, radial_steps - r0
    a1 = (a0 + 1) % radials
    value = ((1 - fa) * ((1 - fr) * loss[a0, r0] + fr * loss[a0, r0 + 1])
             + fa * ((1 - fr) * loss[a1, r0] + fr * loss[a1, r0 + 1]))  # fmt: skip
    rise = elevation_m(*to_lonlat(east_m, north_m)) + rx_height_m - site_ground - tx_height_m
    return value, _unit(dx, dy, rise)


def _unit(dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
    vectors = np.stack([dx, dy, dz], axis=-1)
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)
