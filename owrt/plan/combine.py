"""The sites' maps and each sector's far field on the plan grid: best server, SINR and the link budget."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
from pyproj import CRS, Transformer

import owrt
from owrt import farfield, linkbudget, radiomap
from owrt.errors import SourceDataError
from owrt.geometry.grid import Grid
from owrt.plan.make import CUTOFF_BELOW_NOISE_DB, Plan
from owrt.plan.pictures import write_pictures
from owrt.plan.sites import Site
from owrt.radio import IN_BUILDING_FILE, MAP_FILE
from owrt.writer import replace_atomically

SERVER_UNIT, COVERED_UNIT, PROBABILITY_UNIT = "sector index", "1 covered, 0 not", "probability"
BANDS = (
    ("rss", "dBm"), ("server", SERVER_UNIT), ("sinr", "dB"), ("covered", COVERED_UNIT), ("rsrp", "dBm"),
    ("rsrq", "dB"), ("throughput", "Mbit/s"), ("coverage_probability", PROBABILITY_UNIT),
)  # fmt: skip

FAR_FIELD_RESOLUTION_M = 30.0  # the far field's terrain: SRTM 1" and the terrarium tiles' zoom 12
CLUTTER_RADIUS_M = 50.0  # a receiver within this of a building (in a site's map) is in clutter
EDGE_RING_CELLS = 3  # the ring inside each square where both models are compared (the step at its edge)


def _on_plan_grid(path: Path, bands: list[str], plan_crs: CRS, grid: Grid):
    """The bands ``bands`` of a site GeoTIFF at the plan cells whose centres fall in it: (the plan
    window as (rows, columns) slices, the mask of its cells inside the site raster, values [band, row,
    column]), or None where the site raster misses the plan grid."""
    import rasterio

    try:
        with rasterio.open(path) as dataset:
            names = list(dataset.descriptions)
            missing = [b for b in bands if b not in names]
            if missing:
                raise SourceDataError(str(path), f"has no band {missing[0]!r} (bands: {names})")
            data = dataset.read([names.index(b) + 1 for b in bands])
            site_crs = CRS.from_wkt(dataset.crs.to_wkt())
            west, north, size = dataset.transform.c, dataset.transform.f, dataset.transform.a
            rows, columns = dataset.height, dataset.width
    except rasterio.errors.RasterioIOError as exc:
        raise SourceDataError(str(path), f"cannot be read: {exc}") from None
    edge = np.linspace(0, 1, 17)
    xs = west + size * columns * np.concatenate([edge, np.ones_like(edge), edge, np.zeros_like(edge)])
    ys = north - size * rows * np.concatenate([np.zeros_like(edge), edge, np.ones_like(edge), edge])
    x, y = Transformer.from_crs(site_crs, plan_crs, always_xy=True).transform(xs, ys)
    n, cell = grid.cells, grid.spacing_m
    j0, j1 = (int(np.clip(np.floor((v - grid.origin_m) / cell) + d, 0, n)) for v, d in ((x.min(), 0), (x.max(), 1)))
    i0, i1 = (int(np.clip(np.floor((v - grid.origin_m) / cell) + d, 0, n)) for v, d in ((y.min(), 0), (y.max(), 1)))
    if j0 >= j1 or i0 >= i1:
        return None
    east, north_m = np.meshgrid(
        grid.origin_m + (np.arange(j0, j1) + 0.5) * cell, grid.origin_m + (np.arange(i0, i1) + 0.5) * cell
    )
    sx, sy = Transformer.from_crs(plan_crs, site_crs, always_xy=True).transform(east, north_m)
    column, row = np.floor((sx - west) / size), np.floor((north - sy) / size)
    inside = (0 <= row) & (row < rows) & (0 <= column) & (column < columns)
    values = np.full((len(bands), *east.shape), np.nan)
    values[:, inside] = data[:, row[inside].astype(int), column[inside].astype(int)]
    return (slice(i0, i1), slice(j0, j1)), inside, values


def combine(plan: Plan, site_dirs: dict, directory, *, elevation_m, progress=None) -> dict:
    """The plan's rasters from each site's directory (:func:`solve_site`; a site whose square misses the
    area has none) and each sector's far field, written (each file atomically) into ``directory``:
    ``plan.tif`` (the bands of BANDS), ``plan.json`` (the summary, returned), ``best_server.png`` and
    ``sinr.png``. ``elevation_m(lon, lat)`` is the ground above sea level under the area and the
    sites (:func:`area_elevation`; None: no ground, the far field is free space). Rows of the arrays
    run south to north, as in the scene grids."""
    from scipy import ndimage

    grid = plan.grid()
    n, plan_crs = grid.cells, radiomap.scene_crs(plan.frame)
    centres = grid.origin_m + (np.arange(n) + 0.5) * grid.spacing_m
    east, north = np.meshgrid(centres, centres)
    carriers = sorted({s.frequency_hz or plan.radio.frequency_hz for site in plan.sites for s in site.sectors})
    windows, indoor = {}, np.zeros((n, n), bool)  # per site: its map's window of the plan grid (None: no map)
    reached = np.zeros((n, n), bool)
    for number, site in enumerate(plan.sites, start=1):
        if progress:
            progress("combine", f"site {number}/{len(plan.sites)} {site.name}: its map on the plan grid")
        folder = site_dirs.get(site.name)
        sampled = (
            None if folder is None else _on_plan_grid(Path(folder) / MAP_FILE, site.sector_names(), plan_crs, grid)
        )
        if sampled is not None:
            window, inside, _ = sampled
            _, _, [in_building] = _on_plan_grid(Path(folder) / IN_BUILDING_FILE, ["in_building"], plan_crs, grid)
            indoor[window] |= inside & (in_building == 1)
            reached[window] |= inside
        windows[site.name] = sampled
    radius_cells = max(round(CLUTTER_RADIUS_M / grid.spacing_m), 0)
    cluttered = (
        ndimage.maximum_filter(indoor, size=2 * radius_cells + 1) if plan.clutter == "p2108" else np.zeros_like(indoor)
    )
    best, total = np.zeros((n, n)), np.zeros((len(carriers), n, n))  # mW; total per carrier
    server = np.full((n, n), -1)
    from_far, steps, offsets = np.zeros((n, n), bool), [], []
    sectors = [
        {"name": name, "site": site.name, **dataclasses.asdict(sector),
         "frequency_hz": sector.frequency_hz or plan.radio.frequency_hz}
        for site in plan.sites for name, sector in zip(site.sector_names(), site.sectors)
    ]  # fmt: skip
    firsts = np.cumsum([0] + [len(site.sectors) for site in plan.sites])
    for index, sector in enumerate(sectors):
        sector["index"] = index
    order = sorted(range(len(plan.sites)), key=lambda i: not plan.ray_traced(plan.sites[i]))  # anchors first
    for number, i in enumerate(order, start=1):
        site, first = plan.sites[i], int(firsts[i])
        mine = sectors[first : int(firsts[i + 1])]
        inside, rss_dbm = np.zeros((n, n), bool), np.full((len(mine), n, n), np.nan)  # ray-traced cells, RSS
        if windows[site.name] is not None:
            window, inside[window], rss_dbm[(slice(None), *window)] = windows[site.name]
        if plan.far_field != "none":
            if progress:
                progress("combine", f"site {number}/{len(plan.sites)} {site.name}: its far field")
            ring = inside & ~ndimage.binary_erosion(inside, iterations=EDGE_RING_CELLS, border_value=1)
            far = _far_field(plan, site, mine, (~inside | ring) & ~indoor, cluttered, east, north, elevation_m)
            for k, sector in enumerate(mine):
                edge = ring & ~indoor & np.isfinite(rss_dbm[k])
                step = rss_dbm[k][edge] - far[k][edge]
                steps.append(step)
                sector["edge_step_db"] = _percentiles(step)
                if plan.clutter == "ray-traced":
                    if step.size:
                        offset = float(np.median(step))
                        offsets.append(offset)
                    else:  # no ring of its own (a site off the area): the plan's median so far
                        offset = float(np.median(offsets)) if offsets else 0.0
                    sector["clutter_offset_db"] = offset
                    far[k] += offset
                beyond = ~inside & (far[k] >= plan.cutoff_dbm)
                rss_dbm[k][beyond] = far[k][beyond]
                _reach(sector, beyond, plan, site, east, north)
        for k, values in enumerate(rss_dbm):
            index = first + k
            values = values - sectors[index]["feeder_loss_db"] + plan.rx_gain_dbi  # the feeder, then the receiver
            milliwatts = np.where(np.isfinite(values) & ~indoor, 10 ** (values / 10), 0.0)
            total[carriers.index(sectors[index]["frequency_hz"])] += milliwatts
            stronger = (milliwatts > best) | ((milliwatts == best) & (milliwatts > 0) & (index < server))
            best[stronger], server[stronger], from_far[stronger] = milliwatts[stronger], index, ~inside[stronger]
    bands = _link_budget(plan, best, server, total, [carriers.index(s["frequency_hz"]) for s in sectors], indoor)
    summary = _summary(plan, bands, indoor, reached, sectors)
    summary["far_field"] = _far_summary(plan, bands, from_far, steps)
    from rasterio.transform import from_origin

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tags = {
        "sectors": json.dumps(sectors),
        "noise_dbm": plan.noise_dbm,
        "plan": json.dumps(plan.arguments()),
        "owrt_version": owrt.__version__,
    }
    radiomap.write_cog(
        directory / "plan.tif",
        bands[:, ::-1],
        plan_crs.to_wkt(),
        from_origin(grid.origin_m, grid.origin_m + n * grid.spacing_m, grid.spacing_m, grid.spacing_m),
        [b for b, _ in BANDS],
        [u for _, u in BANDS],
        tags,
    )
    replace_atomically(directory / "plan.json", lambda target: target.write_text(json.dumps(summary, indent=2) + "\n"))
    write_pictures(plan, bands, directory, len(sectors))
    return summary


def _far_field(plan: Plan, site: Site, sectors: list[dict], wanted, cluttered, east, north, elevation_m) -> np.ndarray:
    """Each sector's far-field RSS in dBm (before its feeder loss, as its ray-traced map) [sector, row,
    column] at the ``wanted`` cells (NaN elsewhere): the antenna's power and pattern toward the cell,
    less ITM's loss and, with clutter "p2108", P.2108's at ``cluttered`` cells (:mod:`owrt.farfield`)."""
    from owrt.rt import los

    values = np.full((len(sectors), *wanted.shape), np.nan)
    if not wanted.any():
        return values
    site_east, site_north, _ = plan.frame.to_local(site.longitude, site.latitude)
    cells_east, cells_north = east[wanted], north[wanted]
    distance_m = np.hypot(cells_east - site_east, cells_north - site_north)
    losses = {}
    for k, sector in enumerate(sectors):
        frequency_hz = sector["frequency_hz"]
        if frequency_hz not in losses:
            loss_db, directions = farfield.site_loss_db(
                elevation_m, float(site_east), float(site_north), site.height_agl, plan.radio.rx_height_m,
                frequency_hz, cells_east, cells_north, lambda e, n: plan.frame.to_geographic(e, n)[:2],
                plan.radio.polarization,
            )  # fmt: skip
            if plan.clutter == "p2108":
                loss_db = loss_db + np.where(cluttered[wanted], farfield.clutter_loss_db(frequency_hz, distance_m), 0.0)
            losses[frequency_hz] = loss_db, directions
        loss_db, directions = losses[frequency_hz]
        gain = los.pattern_gain(sector["pattern"] or plan.radio.pattern, plan.radio.polarization,
                                sector["azimuth_deg"], sector["downtilt_deg"], directions)  # fmt: skip
        with np.errstate(divide="ignore"):
            values[k][wanted] = sector["power_dbm"] + 10 * np.log10(gain) - loss_db
    return values


def _reach(sector: dict, beyond: np.ndarray, plan: Plan, site: Site, east, north) -> None:
    """A sector's reach in its summary: the farthest plan cell its far field counts in, the cells it
    counts in, and whether it still counts at the area's edge (its reach goes on past the area)."""
    site_east, site_north, _ = plan.frame.to_local(site.longitude, site.latitude)
    border = np.zeros_like(beyond)
    border[[0, -1], :] = border[:, [0, -1]] = True
    distance = np.hypot(east[beyond] - site_east, north[beyond] - site_north)
    sector.update(
        {
            "far_field_cells": int(beyond.sum()),
            "reach_m": float(distance.max()) if distance.size else 0.0,
            "reaches_area_edge": bool((beyond & border).any()),
        }
    )


def _far_summary(plan: Plan, bands: np.ndarray, from_far: np.ndarray, steps: list[np.ndarray]) -> dict:
    """What the far field did: its models, the cut-off, the cells served from it, the step at the squares' edges."""
    heard = np.isfinite(bands[0])
    step = np.concatenate(steps) if steps else np.zeros(0)
    return {
        "model": plan.far_field,
        "clutter": plan.clutter,
        "itm": farfield.ITM_SETTINGS,
        "cutoff_dbm": plan.cutoff_dbm,
        "cutoff": f"noise - {CUTOFF_BELOW_NOISE_DB:g} dB - 10 log10(sectors): all sectors cut off add <= 0.41 dB",
        "clutter_radius_m": CLUTTER_RADIUS_M,
        "cells_served_from_far_field": int((from_far & heard).sum()),
        "edge_step_db": {**_percentiles(step), "median_abs": float(np.median(np.abs(step))) if step.size else None,
                         "cells": int(step.size), "ring_cells": EDGE_RING_CELLS,
                         "what": "ray-traced minus far field on the ring of cells just inside each square"},
    }  # fmt: skip


def area_elevation(plan: Plan, scene_options: dict, *, spec_of=None, cache_dir=None, network=None):
    """The ground (lon, lat) -> metres above sea level under the plan's area and sites for the far
    field, from the scene options' terrain at FAR_FIELD_RESOLUTION_M: None for terrain "none" (no
    ground), zeros for "flat". ``spec_of(arguments)`` turns the square's :func:`owrt.spec.make_spec`
    arguments into a SceneSpec (default: make_spec with no radius limit; the service's resolves its
    source files)."""
    from owrt.compile import read_elevation
    from owrt.spec import make_spec

    terrain = scene_options.get("terrain", "elevation")
    if plan.far_field == "none" or terrain == "none":
        return None
    if terrain == "flat":
        return lambda lon, lat: np.zeros(np.shape(lon))
    east, north, _ = plan.frame.to_local([s.longitude for s in plan.sites], [s.latitude for s in plan.sites])
    radius_m = max(plan.radius_m, float(np.max(np.maximum(np.abs(east), np.abs(north))))) + FAR_FIELD_RESOLUTION_M
    square = {
        "latitude": plan.latitude,
        "longitude": plan.longitude,
        "radius_m": radius_m,
        "buildings": "none",
        "surfaces": "none",
        "terrain": "elevation",
        "terrain_source": scene_options.get("terrain_source", "auto"),
        "terrain_resolution_m": FAR_FIELD_RESOLUTION_M,
        "max_terrain_cells": 2**62,  # the DEM is only sampled along profiles: no grid is made
    }
    spec = spec_of(square) if spec_of else make_spec(**square, max_radius_m=math.inf)
    return read_elevation(spec, cache_dir=cache_dir, network=network).sample


def _link_budget(plan: Plan, best, server, total, carrier_of, indoor) -> np.ndarray:
    """The plan's bands (BANDS) from the best server's power ``best`` (mW), its index ``server``, the power
    of each carrier ``total`` [carrier, row, column] and each sector's carrier index ``carrier_of``: the
    SINR against the server's carrier only, plus thermal noise; RSRP, RSRQ, throughput and the coverage
    probability by :mod:`owrt.linkbudget`."""
    noise_mw = 10 ** (plan.noise_dbm / 10)
    heard = (best > 0) & ~indoor
    same = np.take_along_axis(total, np.asarray(carrier_of + [0])[server][None], 0)[0]  # the server's carrier
    blocks = linkbudget.resource_blocks(plan.bandwidth_hz, plan.subcarrier_spacing_hz)
    with np.errstate(divide="ignore", invalid="ignore"):
        rss = np.where(heard, 10 * np.log10(best), np.nan)
        sinr = np.where(heard, 10 * np.log10(best / (np.maximum(same - best, 0.0) + noise_mw)), np.nan)
        rssi = 10 * np.log10(same + noise_mw)
    covered = np.where(indoor, np.nan, ((rss >= plan.min_rss_dbm) & (sinr >= plan.min_sinr_db)).astype(float))
    rsrp = linkbudget.rsrp_dbm(rss, blocks)
    throughput = np.where(heard, linkbudget.spectral_efficiency(sinr) * plan.bandwidth_hz / 1e6, np.nan)
    probability = np.where(heard, linkbudget.coverage_probability(rss, plan.min_rss_dbm, plan.shadowing_sigma_db),
                           np.where(indoor, np.nan, 0.0))  # fmt: skip
    return np.stack([rss, np.where(heard, server, np.nan), sinr, covered, rsrp,
                     linkbudget.rsrq_db(rsrp, rssi, blocks), throughput, probability])  # fmt: skip


def _percentiles(values: np.ndarray) -> dict:
    if not values.size:
        return {}
    return {f"p{p}": float(v) for p, v in zip(radiomap.PERCENTILES, np.percentile(values, radiomap.PERCENTILES))}


def _summary(plan: Plan, bands: np.ndarray, indoor: np.ndarray, reached: np.ndarray, sectors: list[dict]) -> dict:
    rss, server, sinr, covered, rsrp, rsrq, throughput, probability = bands
    cell_km2 = plan.radio.cell_size_m**2 / 1e6
    outdoor = int((~indoor).sum())
    heard = np.isfinite(rss)
    for sector in sectors:
        served = server == sector["index"]
        sector.update(
            {
                "served_km2": float(served.sum() * cell_km2),
                "served_fraction": float(served.sum() / max(outdoor, 1)),
                "covered_km2": float((served & (covered == 1)).sum() * cell_km2),
                "median_rss_dbm": float(np.median(rss[served])) if served.any() else None,
                "median_sinr_db": float(np.median(sinr[served])) if served.any() else None,
                "median_throughput_mbit_s": float(np.median(throughput[served])) if served.any() else None,
            }
        )
    return {
        "area": {"latitude": plan.latitude, "longitude": plan.longitude, "radius_m": plan.radius_m},
        "cell_size_m": plan.radio.cell_size_m,
        "cells": int(rss.size),
        "cells_outside_buildings": outdoor,
        "cells_beyond_every_square": int((~reached).sum()),
        "cells_without_signal": int((~indoor & ~heard).sum()),
        "site_radius_m": plan.site_radius_m,
        "site_reach": (
            f"each site is ray-traced in the square of +-{plan.site_radius_m:g} m around it"
            + (
                " and counts nowhere else"
                if plan.far_field == "none"
                else f"; beyond it, each sector counts wherever its far field ({plan.far_field}, clutter "
                f"{plan.clutter}) is at or above {plan.cutoff_dbm:.1f} dBm"
            )
        ),  # fmt: skip
        "noise_dbm": plan.noise_dbm,
        "bandwidth_hz": plan.bandwidth_hz,
        "noise_figure_db": plan.noise_figure_db,
        "thresholds": {"min_rss_dbm": plan.min_rss_dbm, "min_sinr_db": plan.min_sinr_db},
        "covered_fraction": float((covered == 1).sum() / max(outdoor, 1)),
        "covered_km2": float((covered == 1).sum() * cell_km2),
        "rss_dbm": _percentiles(rss[heard]),
        "sinr_db": _percentiles(sinr[heard]),
        "rsrp_dbm": _percentiles(rsrp[heard]),
        "rsrq_db": _percentiles(rsrq[heard]),
        "throughput_mbit_s": _percentiles(throughput[heard]),
        "coverage_probability": float(np.nanmean(probability)) if outdoor else None,
        "link_budget": {
            "rx_gain_dbi": plan.rx_gain_dbi,
            "subcarrier_spacing_hz": plan.subcarrier_spacing_hz,
            "resource_blocks": linkbudget.resource_blocks(plan.bandwidth_hz, plan.subcarrier_spacing_hz),
            "shadowing_sigma_db": plan.shadowing_sigma_db,
            "carriers_hz": sorted({s["frequency_hz"] for s in sectors}),
            "sinr": "against the sectors on the serving sector's carrier, plus thermal noise",
            "rsrp": "RSS / (12 N_RB), N_RB of TS 38.101-1 Table 5.3.2-1",
            "rsrq": "N_RB RSRP / RSSI, RSSI every sector on the carrier plus noise",
            "throughput": "TR 36.942 A.2 downlink: 0.6 log2(1 + SINR) within -10..22 dB, 4.4 bit/s/Hz above",
            "coverage_probability": "mean over outdoor cells of P(RSS >= min_rss_dbm) under lognormal shadowing",
        },
        "sites": [s.name for s in plan.sites],
        "skipped_sites": list(plan.skipped),
        "sectors": sectors,
    }
