"""A real network plan through the service: 12 three-sector sites over 2 x 2 km of Piedmont (CA).

Starts `owrt serve` on 127.0.0.1 with 1, then 2 workers (a fresh data directory each time, so every
site's scene is compiled and every map solved), submits the plan with ``Client.plan`` and times it
to the end; the per-site cost is split into compile and solve from the site jobs' own progress, the
memory is each service process's peak resident set, and the combining step (the far field
included) is timed in-process on the published site maps. Then the plan with each far-field
variant against a reference in which every sector is ray-traced over the whole area, and the ray
tracer against itself with another seed (the floor). Writes docs/benchmarks/plan.md and the plan's
pictures. ``OWRT_BENCH_CACHE`` keeps the reference and its scene between runs.
Run: .venv/bin/python benchmarks/plan.py
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

import numpy as np
import rasterio
from engine import DATA, ROOT, serve

sys.path.insert(0, str(ROOT))
from owrt import plan as plans  # noqa: E402
from owrt.client import Client  # noqa: E402
from owrt.frame import SceneFrame  # noqa: E402

CENTRE = (37.8226, -122.2300)  # Piedmont: hilly (about 60-200 m), 4,701 OSM buildings in the data
SITE_RADIUS_M, HEIGHT_AGL_M = 500.0, 30.0
REFERENCE_RADIUS_M = 1750.0  # every site's square holds the whole area (sites up to 750 m off its centre)
PLAN = {
    "frequency_hz": 3.5e9,
    "bandwidth_hz": 20e6,
    "noise_figure_db": 7.0,
    "site_radius_m": SITE_RADIUS_M,
    "cell_size_m": 10.0,
    "samples_per_tx": 10**6,
    "max_depth": 2,
    "diffraction": True,
    "lattices": 1,
    "min_rss_dbm": -100.0,
    "min_sinr_db": 0.0,
    "area": {"latitude": CENTRE[0], "longitude": CENTRE[1], "radius_m": 1000.0},
    "scene": {
        "buildings": "sf/overpass_piedmont_buildings.json.gz",
        "surfaces": "none",
        "terrain_source": "sf/N37W123_sfbay_srtm1_crop.tif",
    },
}


def sites() -> list[dict]:
    """A 4 x 3 grid, 500 m east and 667 m north apart, sectors at 0/120/240 degrees (the middle row turned 60)."""
    frame = SceneFrame(*CENTRE, 0.0, 1000.0)
    out = []
    for row, north in enumerate((-667.0, 0.0, 667.0)):
        for column, east in enumerate((-750.0, -250.0, 250.0, 750.0)):
            lon, lat, _ = frame.to_geographic(east, north)
            turn = 60.0 * (row % 2)
            out.append(
                {
                    "name": f"P{row}{column}",
                    "latitude": round(float(lat), 6),
                    "longitude": round(float(lon), 6),
                    "height_agl": HEIGHT_AGL_M,
                    "sectors": [
                        {"azimuth_deg": (a + turn) % 360, "downtilt_deg": 6.0, "power_dbm": 43.0}
                        for a in (0.0, 120.0, 240.0)
                    ],
                }
            )
    return out


def reference_plan(directory: Path, cache_dir: Path) -> Path:
    """The reference: every sector ray-traced over the whole area, in one scene of the area (the same
    rays per cell as the plan's sites), combined with no far field (the area is every site's square).
    Kept in ``directory`` (a rerun reuses it). Returns its plan.tif."""
    from owrt.compile import compile_scene
    from owrt.radio import publish
    from owrt.spec import make_spec

    target = directory / "plan.tif"
    if target.exists():
        return target
    area = PLAN["area"]
    request = {k: v for k, v in PLAN.items() if k != "scene"}
    made = plans.make_plan(sites(), **request)
    scene_options = {k: str(DATA / v) if v != "none" else v for k, v in PLAN["scene"].items()}
    spec = make_spec(area["latitude"], area["longitude"], area["radius_m"], **scene_options)
    scene = compile_scene(spec, cache_dir=cache_dir)
    radio = plans.site_request(made.sites[0], made.radio)
    radio = dataclasses.replace(
        radio,
        transmitters=tuple(t for site in made.sites for t in plans.site_request(site, made.radio).transmitters),
        samples_per_tx=round(PLAN["samples_per_tx"] * (area["radius_m"] / SITE_RADIUS_M) ** 2),
    )
    maps = directory / "maps"
    if not maps.is_dir():
        publish(radio, scene.path, maps, png=False, in_building=True, progress=lambda s, m: print(s, m, flush=True))
    alone = dataclasses.replace(made, site_radius_m=area["radius_m"], far_field="none")
    plans.combine(alone, {site.name: maps for site in made.sites}, directory, elevation_m=None)
    return target


def tree_rss_mib(marker: str) -> dict[int, float]:
    """Resident memory (MiB) of the process whose command line holds ``marker`` and of its descendants."""
    children, root = {}, None
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            pid, parent = int(stat.parent.name), int(stat.read_text().rsplit(")", 1)[1].split()[1])
            if root is None and marker in (stat.parent / "cmdline").read_text():
                root = pid
        except (OSError, ValueError):
            continue
        children.setdefault(parent, []).append(pid)
    found, todo = {}, [root] if root else []
    while todo:
        pid = todo.pop()
        try:
            status = (Path("/proc") / str(pid) / "status").read_text()
        except OSError:
            continue
        found[pid] = next(
            (int(line.split()[1]) / 1024 for line in status.splitlines() if line.startswith("VmRSS")), 0.0
        )
        todo += children.get(pid, [])
    return found


def run(workers: int, keep: Path) -> dict:
    """The plan through the service with ``workers`` workers: wall time, each site's compile and solve
    seconds, the peak memory of each process of the service, the combining step's seconds (in-process, on
    the published site maps, the far field included) and the plan's rasters."""
    with serve(workers) as (url, data_dir):
        client = Client(url)
        started = time.perf_counter()
        stages: dict[str, dict[str, float]] = {}
        peak_mib: dict[int, float] = {}
        plan = client.submit_plan(sites=sites(), **PLAN)
        while plan["status"] not in ("succeeded", "failed"):
            time.sleep(0.25)
            for pid, mib in tree_rss_mib(str(data_dir)).items():
                peak_mib[pid] = max(peak_mib.get(pid, 0.0), mib)
            now = time.perf_counter() - started
            plan = client.job("plan", plan["id"])
            for site in plan["sites"]:  # the first time each site is seen running, solving and done
                seen = stages.setdefault(site["name"], {})
                key = "solve" if site["status"] == "running" and site["stage"] == "solve" else site["status"]
                seen.setdefault(key, now)
        wall_s = time.perf_counter() - started
        assert plan["status"] == "succeeded", plan["error"]
        summary = client.http.get(plan["links"]["summary"]).json()
        tif = keep / f"plan-{workers}.tif"
        client.download(plan["links"]["geotiff"], tif)
        for link, name in (("png", "best-server"), ("sinr_png", "sinr")):
            client.download(plan["links"][link], keep / f"plan-{name}.png")
        made = plans.make_plan(sites(), **{k: v for k, v in PLAN.items() if k != "scene"})
        site_dirs = {s["name"]: data_dir / "artifacts" / "sites" / s["id"] for s in plan["sites"]}
        elevation_m = plans.area_elevation(made, scene_files())
        with tempfile.TemporaryDirectory() as scratch:
            begin = time.perf_counter()
            plans.combine(made, site_dirs, Path(scratch), elevation_m=elevation_m)
            combine_s = time.perf_counter() - begin
            no_far = dataclasses.replace(made, far_field="none")
            begin = time.perf_counter()
            plans.combine(no_far, site_dirs, Path(scratch), elevation_m=None)
            combine_without_s = time.perf_counter() - begin
        kept = keep / f"sites-{workers}"
        shutil.copytree(data_dir / "artifacts" / "sites", kept)
        client.close()
    per_site = {
        name: {"compile_s": seen["solve"] - seen["running"], "solve_s": seen["succeeded"] - seen["solve"]}
        for name, seen in stages.items()
    }
    return {
        "workers": workers,
        "wall_s": wall_s,
        "combine_s": combine_s,
        "combine_without_far_field_s": combine_without_s,
        "per_site": per_site,
        "peak_rss_mib": sorted(peak_mib.values(), reverse=True),
        "summary": summary,
        "bands": read_bands(tif),
        "site_dirs": {name: kept / Path(path).name for name, path in site_dirs.items()},
    }


def scene_files() -> dict:
    return {k: str(DATA / v) if v != "none" else v for k, v in PLAN["scene"].items()}


def read_bands(path: Path) -> np.ndarray:
    with rasterio.open(path) as dataset:
        return dataset.read()


def against(bands: np.ndarray, reference: np.ndarray) -> dict:
    """SINR and RSS |error| (median, p95, max) and best-server agreement over the cells both value."""
    both = np.isfinite(bands[2]) & np.isfinite(reference[2])
    sinr, rss = (np.abs(bands[b][both] - reference[b][both]) for b in (2, 0))
    return {
        "cells": int(both.sum()),
        "valued_only_in_reference": int((np.isfinite(reference[2]) & ~np.isfinite(bands[2])).sum()),
        "sinr_db": [float(np.median(sinr)), float(np.percentile(sinr, 95)), float(sinr.max())],
        "rss_db": [float(np.median(rss)), float(np.percentile(rss, 95)), float(rss.max())],
        "same_server": float((bands[1][both] == reference[1][both]).mean()),
    }


VARIANTS = (  # (far_field, clutter, what it is)
    ("itm", "ray-traced", "the default: ITM, each sector's far field met at its square's edge"),
    ("itm", "p2108", "ITM and ITU-R P.2108 3.2 among buildings"),
    ("itm", "none", "ITM alone"),
    ("none", "none", "no far field: each site only in its square"),
)


def main() -> None:
    docs = ROOT / "docs" / "benchmarks"
    cache = Path(os.environ.get("OWRT_BENCH_CACHE", tempfile.mkdtemp()))
    with tempfile.TemporaryDirectory() as scratch:
        keep = Path(scratch)
        one, two = run(1, keep), run(2, keep)
        for name in ("best-server", "sinr"):
            (docs / f"plan-{name}.png").write_bytes((keep / f"plan-{name}.png").read_bytes())
        reference = read_bands(reference_plan(cache / "plan-reference", cache / "scenes"))
        made = plans.make_plan(sites(), **{k: v for k, v in PLAN.items() if k != "scene"})
        elevation_m = plans.area_elevation(made, scene_files())
        rows = []
        for far_field, clutter, what in VARIANTS:
            variant = dataclasses.replace(made, far_field=far_field, clutter=clutter)
            out = keep / f"{far_field}-{clutter}"
            summary = plans.combine(variant, two["site_dirs"], out, elevation_m=elevation_m)
            scores = against(read_bands(out / "plan.tif"), reference)
            step = summary["far_field"]["edge_step_db"]
            rows.append({"far_field": far_field, "clutter": clutter, "what": what, **scores, "edge_step_db": step})
        other_seed = dataclasses.replace(
            made, radio=dataclasses.replace(made.radio, seed=made.radio.seed + 1), far_field="none"
        )
        plans.run(other_seed, scene_files(), keep / "seed", cache_dir=cache / "scenes")
        floor = against(read_bands(keep / "seed" / "plan.tif"), read_bands(keep / "none-none" / "plan.tif"))
    write(docs, one, two, rows, floor)


def write(docs: Path, one: dict, two: dict, rows: list[dict], floor: dict) -> None:
    compile_s = median(s["compile_s"] for s in one["per_site"].values())
    solve_s = median(s["solve_s"] for s in one["per_site"].values())
    summary = two["summary"]
    far = summary["far_field"]
    per_site_combine_s = one["combine_s"] / 12
    reach = [s["reach_m"] for s in summary["sectors"]]

    def figures(values: list[float]) -> str:
        return " / ".join(f"{v:.2f}" for v in values)

    lines = [
        "# A 12-site plan through the service",
        "",
        f"`benchmarks/plan.py` on {platform.machine()}, 2 cores, CPU only (Mitsuba LLVM), Python "
        f"{platform.python_version()}: `owrt serve` on 127.0.0.1 with 1, then 2 workers, on a fresh data directory "
        "each time (every scene compiled, every map solved), one `POST /plans` polled to the end.",
        "",
        f"Plan: 12 three-sector sites (tr38901, 6 degree downtilt, 43 dBm, {HEIGHT_AGL_M:g} m above ground) on a 4 x 3 "
        'grid (500 m east, 667 m north apart) over 2 x 2 km of Piedmont, CA (OSM buildings, SRTM 1" terrain); '
        f"{PLAN['cell_size_m']:g} m cells, {PLAN['samples_per_tx']:,} rays per sector in each site's square of R = "
        f"{SITE_RADIUS_M:g} m, depth {PLAN['max_depth']}, diffraction on, 3.5 GHz, 20 MHz, NF 7 dB; beyond each "
        "square the far field (the defaults: ITM, clutter from the ray tracer).",
        "",
        "| workers | wall s | sites/min | compile s per site | solve s per site (3 sectors) "
        "| peak RSS per worker engine MiB | whole service MiB |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {r['workers']} | {r['wall_s']:.1f} | {60 * 12 / r['wall_s']:.1f} | "
            f"{median(s['compile_s'] for s in r['per_site'].values()):.1f} | "
            f"{median(s['solve_s'] for s in r['per_site'].values()):.1f} | "
            f"{', '.join(f'{m:.0f}' for m in r['peak_rss_mib'][: r['workers']])} | {sum(r['peak_rss_mib']):.0f} |"
            for r in (one, two)
        ),
        "",
        f"Two workers on these two cores: {one['wall_s'] / two['wall_s']:.2f}x the throughput of one (each solve "
        "already uses both cores, and the last job, the combining, runs its far field on one core). Per site: the "
        "median of the 12 sites' compile and solve, timed from their jobs' progress. Memory: the peak resident set "
        "of each process under `owrt serve` while the plan ran (the largest are the worker engines, each solving one "
        "site at a time, so a worker engine's peak is the memory a site needs; the whole service is the sum of each "
        f"process's peak). Combining the 12 sites onto the 200 x 200 plan grid: {one['combine_s']:.1f} s in-process, "
        f"of which the far field {one['combine_s'] - one['combine_without_far_field_s']:.1f} s "
        f"({(one['combine_s'] - one['combine_without_far_field_s']) / 12:.2f} s per site: ITM in Python on one core, "
        "about 0.25 ms per node of the polar grid).",
        "",
        f"Result: {summary['covered_fraction']:.1%} of the cells outside buildings covered (RSS >= -100 dBm and SINR "
        f">= 0 dB); SINR p5 / p50 / p95 {summary['sinr_db']['p5']:.1f} / {summary['sinr_db']['p50']:.1f} / "
        f"{summary['sinr_db']['p95']:.1f} dB, RSS p50 {summary['rss_dbm']['p50']:.1f} dBm. Every sector's far field "
        f"reaches the area's edge ({sum(s['reaches_area_edge'] for s in summary['sectors'])} of 36; reach "
        f"{min(reach):.0f}-{max(reach):.0f} m, the cut-off {far['cutoff_dbm']:.1f} dBm); "
        f"{far['cells_served_from_far_field']:,} cells are served from a far field.",
        "",
        "![best server](plan-best-server.png) ![SINR](plan-sinr.png)",
        "",
        "## Against a reference ray-traced over the whole area",
        "",
        "The reference: all 36 sectors ray-traced over the whole 2 x 2 km area in one scene of it (4,000,000 rays "
        "per sector: the same rays per cell), combined with the same link budget. Over the cells both value, |error| "
        "median / p95 / max in dB, and the share of cells with the same best server; the step is the ray-traced map "
        "less the far field (before any offset) on the ring of 3 cells inside each square, p5 / p50 / p95:",
        "",
        "| far field | clutter | SINR dB | best server's RSS dB | same best server | step at the edge dB |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['far_field']} | {r['clutter']} | {figures(r['sinr_db'])} | {figures(r['rss_db'])} | "
            f"{r['same_server']:.1%} | "
            + (
                f"{r['edge_step_db']['p5']:.1f} / {r['edge_step_db']['p50']:.1f} / {r['edge_step_db']['p95']:.1f}"
                if r["edge_step_db"].get("p50") is not None
                else "-"
            )
            + " |"
            for r in rows
        ),  # fmt: skip
        f"| the ray tracer against itself | (another seed, no far field) | {figures(floor['sinr_db'])} | "
        f"{figures(floor['rss_db'])} | {floor['same_server']:.1%} | - |",
        "",
        f"Cells: {rows[0]['cells']:,} valued in both ({rows[0]['valued_only_in_reference']:,} more only in the "
        "reference: cells that a site's map puts in a building and the reference's does not). The last row is the "
        "floor that no far field can go under: the same plan solved with another seed, against itself.",
        "",
        "## 500 sites on 20 GPU workers: an estimate, not a measurement",
        "",
        f"From the figures above: a site costs {compile_s:.1f} s to compile (CPU work, the same on a GPU machine's "
        f"CPU) and {solve_s:.1f} s to solve on this CPU. No GPU was measured for this: the solve's speed-up on a GPU "
        "over this 2-core LLVM backend is an assumption in the table. Each site job runs on one worker, so 500 sites "
        f"on 20 workers are 25 rounds; combining is one more job on one worker, {per_site_combine_s:.2f} s per site "
        f"here (the far field included), so {500 * per_site_combine_s:.0f} s for 500.",
        "",
        "| solve speed-up (assumed) | per site s | 500 sites on 20 workers |",
        "|---|---|---|",
        *(
            f"| {k}x | {compile_s + solve_s / k:.1f} | "
            f"{(25 * (compile_s + solve_s / k) + 500 * per_site_combine_s) / 60:.1f} min |"
            for k in (1, 10, 50)
        ),
        "",
    ]
    (docs / "plan.md").write_text("\n".join(lines))
    stored = [{k: v for k, v in r.items() if k not in ("bands", "site_dirs")} for r in (one, two)]
    (docs / "plan.json").write_text(json.dumps({"results": stored, "variants": rows, "floor": floor}, indent=2) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
