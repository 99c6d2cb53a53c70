"""Network plans: sites with sector antennas, one radio map per site, combined onto one plan grid.

A plan is an area (the square of ``radius_m`` around a centre), sites (a point, a height above the
ground and its sectors, each on the plan's carrier or its own), a channel (bandwidth, subcarrier
spacing), a receiver (gain, noise figure) and the settings every site's radio map is solved with
(an :class:`owrt.radio.RadioRequest` without transmitters).
Each site's scene is the square of ``site_radius_m`` around it, where the ray tracer answers;
beyond it, out to where its signal falls below the plan's cut-off (:attr:`Plan.cutoff_dbm`), the
far field answers (:mod:`owrt.farfield`: ITM along the terrain profile, free space without a
ground), its clutter taken from the ray tracer (each sector's far field offset to meet its own map
on a ring inside its square) or from ITU-R P.2108. :func:`combine` puts the sites' RSS maps onto the plan
grid (each plan cell takes the value of the site cell its centre falls in), adds every sector's far
field, and gives the best server, its RSS (less its feeder loss, plus the receiver's gain), the
SINR against every other sector on its carrier plus thermal noise, coverage where both pass their
thresholds, and RSRP, RSRQ, throughput and the coverage probability under lognormal shadowing
(:mod:`owrt.linkbudget`).

The package, by concern: :mod:`owrt.plan.sites` (sites, sectors, their files), :mod:`owrt.plan.make`
(the validated plan), :mod:`owrt.plan.combine` (the maps and far fields on the plan grid, the link
budget, the summary), :mod:`owrt.plan.pictures`, :mod:`owrt.plan.run` (compile, solve, combine).
"""

from owrt.plan.combine import BANDS, COVERED_UNIT, PROBABILITY_UNIT, SERVER_UNIT, area_elevation, combine
from owrt.plan.make import (
    CUTOFF_BELOW_NOISE_DB,
    DEFAULT_MAX_AREA_RADIUS_M,
    FAR_FIELDS,
    FAR_SITE_MAX_M,
    LINK_FIELDS,
    MAX_PLAN_CELLS,
    RADIO_FIELDS,
    THERMAL_NOISE_DBM_PER_HZ,
    Plan,
    make_plan,
)
from owrt.plan.run import SitesFailed, run, site_key, site_request, solve_site
from owrt.plan.sites import (
    MAX_SECTORS,
    NUMBER_COLUMNS,
    SECTOR_FIELDS,
    SITE_NAME,
    Sector,
    Site,
    make_site,
    read_sites,
    site_arguments,
    site_transmitters,
)

__all__ = [
    "BANDS", "COVERED_UNIT", "CUTOFF_BELOW_NOISE_DB", "DEFAULT_MAX_AREA_RADIUS_M", "FAR_FIELDS", "FAR_SITE_MAX_M",
    "LINK_FIELDS", "MAX_PLAN_CELLS", "MAX_SECTORS", "NUMBER_COLUMNS", "PROBABILITY_UNIT", "RADIO_FIELDS",
    "SECTOR_FIELDS", "SERVER_UNIT", "SITE_NAME", "THERMAL_NOISE_DBM_PER_HZ", "Plan", "Sector", "Site", "SitesFailed",
    "area_elevation", "combine", "make_plan", "make_site", "read_sites", "run", "site_arguments", "site_key",
    "site_request", "site_transmitters", "solve_site",
]  # fmt: skip
