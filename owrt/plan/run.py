"""Running a plan: each site's scene compiled and map solved, then combined."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from owrt.errors import OwrtError
from owrt.plan.combine import area_elevation, combine
from owrt.plan.make import Plan
from owrt.plan.sites import Site
from owrt.radio import RadioRequest, Transmitter
from owrt.radio import publish as publish_radio_map


def site_request(site: Site, radio: RadioRequest) -> RadioRequest:
    """The radio request of a site: the plan's settings ``radio`` with a transmitter per sector
    (named as :meth:`Site.sector_names`), exported as RSS."""
    transmitters = tuple(
        Transmitter(
            name,
            site.latitude,
            site.longitude,
            site.height_agl,
            s.power_dbm,
            s.azimuth_deg,
            s.downtilt_deg,
            pattern=None if s.pattern == radio.pattern else s.pattern,
            frequency_hz=None if s.frequency_hz == radio.frequency_hz else s.frequency_hz,
        )
        for name, s in zip(site.sector_names(), site.sectors)
    )
    return dataclasses.replace(radio, transmitters=transmitters, metric="rss")


def site_key(scene_directory: str, site: Site, radio: RadioRequest) -> str:
    """A site map's id: the :meth:`owrt.radio.RadioRequest.key` of its :func:`site_request`."""
    return site_request(site, radio).key(scene_directory)


def solve_site(site: Site, radio: RadioRequest, scene_dir, directory, progress=None) -> Path:
    """The RSS map of every sector of ``site`` in its compiled scene, published as ``directory``:
    ``map.tif`` (a band per sector, dBm), ``stats.json`` and ``in_building.tif`` (1 where a cell's
    receiver lies in a building). A directory another process published first is kept."""
    request = site_request(site, radio)
    return publish_radio_map(request, scene_dir, directory, png=False, in_building=True, progress=progress)


def run(plan: Plan, scene_options: dict, directory, *, cache_dir, network=None, progress=None) -> dict:
    """Compile (or find in ``cache_dir``) the scene of each site whose square reaches the area, solve its
    map into ``<directory>/sites/`` (kept by :func:`site_key`, so a rerun solves only what changed or
    failed), read the far field's terrain (:func:`area_elevation`), then combine into ``directory``
    (:func:`combine`). A failed site does not stop the others; the plan then raises, naming them."""
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    directory = Path(directory)
    site_dirs, failed = {}, []
    for number, site in enumerate(plan.sites, start=1):
        label = f"site {number}/{len(plan.sites)} {site.name}"
        if not plan.ray_traced(site):
            continue

        def step(stage: str, message: str, label=label) -> None:
            if progress:
                progress(label, f"{stage}: {message}")

        try:
            spec = make_spec(*plan.site_centre(site), plan.site_radius_m, **scene_options)
            scene = compile_scene(spec, cache_dir=cache_dir, progress=step, network=network)
            target = directory / "sites" / f"{site.name}-{site_key(scene.path.name, site, plan.radio)}"
            if not target.is_dir():
                solve_site(site, plan.radio, scene.path, target, progress=step)
            step("done", str(target))
            site_dirs[site.name] = target
        except Exception as exc:  # noqa: BLE001 - a site's failure, whatever it is, does not stop the others
            step("failed", f"{type(exc).__name__}: {exc}")
            failed.append(f"{site.name} ({type(exc).__name__}: {exc})")
    if failed:
        raise SitesFailed(failed, len(plan.sites))
    if progress and plan.far_field != "none":
        progress("far field", "reading the terrain under the area and the sites")
    elevation_m = area_elevation(plan, scene_options, cache_dir=cache_dir, network=network)
    return combine(plan, site_dirs, directory, elevation_m=elevation_m, progress=progress)


class SitesFailed(OwrtError):
    """Some sites of a plan failed (the others' maps are kept); ``failed`` names each with its error."""

    def __init__(self, failed: list[str], total: int):
        super().__init__(f"{len(failed)} of {total} sites failed: " + "; ".join(failed))
        self.failed = failed
