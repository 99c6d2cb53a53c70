"""A real network plan through the service: 12 three-sector sites over 2 x 2 km of Piedmont (CA).

Starts `owrt serve` on 127.0.0.1 with 1, then 2 workers (a fresh data directory each time, so every
site's scene is compiled and every map solved), submits the plan with ``Client.plan`` and times it
to the end; the per-site cost is split into compile and solve from the site jobs' own progress, and
the combining step is timed in-process on the published site maps. A third run with twice the site
radius measures what the radius leaves out (interference from beyond it). Writes
docs/benchmarks/plan.md and the plan's pictures. Run: .venv/bin/python benchmarks/plan.py
"""

from __future__ import annotations

import json
import platform
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

import numpy as np
import rasterio
from engine import ROOT, serve

sys.path.insert(0, str(ROOT))
from owrt import plan as plans  # noqa: E402
from owrt.client import Client  # noqa: E402
from owrt.frame import SceneFrame  # noqa: E402

CENTRE = (37.8226, -122.2300)  # Piedmont: hilly (about 60-200 m), 4,701 OSM buildings in the data
SITE_RADIUS_M, HEIGHT_AGL_M = 500.0, 30.0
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


def run(workers: int, site_radius_m: float, keep: Path) -> dict:
    """The plan with ``workers`` workers: wall time, each site's compile and solve seconds, the
    combining step's seconds (in-process, on the published site maps) and the plan's rasters. The
    rays per sector grow with the square's area, so that every radius has the same rays per cell."""
    request = {
        **PLAN,
        "site_radius_m": site_radius_m,
        "samples_per_tx": round(PLAN["samples_per_tx"] * (site_radius_m / SITE_RADIUS_M) ** 2),
    }
    with serve(workers) as (url, data_dir):
        client = Client(url)
        started = time.perf_counter()
        stages: dict[str, dict[str, float]] = {}
        plan = client.submit_plan(sites=sites(), **request)
        while plan["status"] not in ("succeeded", "failed"):
            time.sleep(0.25)
            now = time.perf_counter() - started
            plan = client.job("plan", plan["id"])
            for site in plan["sites"]:  # the first time each site is seen running, solving and done
                seen = stages.setdefault(site["name"], {})
                key = "solve" if site["status"] == "running" and site["stage"] == "solve" else site["status"]
                seen.setdefault(key, now)
        wall_s = time.perf_counter() - started
        assert plan["status"] == "succeeded", plan["error"]
        summary = client.http.get(plan["links"]["summary"]).json()
        tif = keep / f"plan-{workers}-{site_radius_m:g}.tif"
        client.download(plan["links"]["geotiff"], tif)
        for link, name in (("png", "best-server"), ("sinr_png", "sinr")):
            client.download(plan["links"][link], keep / f"plan-{name}-{site_radius_m:g}.png")
        made = plans.make_plan(sites(), **{k: v for k, v in request.items() if k != "scene"})
        site_dirs = {s["name"]: data_dir / "artifacts" / "sites" / s["id"] for s in plan["sites"]}
        with tempfile.TemporaryDirectory() as scratch:
            begin = time.perf_counter()
            plans.combine(made, site_dirs, Path(scratch))
            combine_s = time.perf_counter() - begin
        client.close()
    per_site = {
        name: {"compile_s": seen["solve"] - seen["running"], "solve_s": seen["succeeded"] - seen["solve"]}
        for name, seen in stages.items()
    }
    with rasterio.open(tif) as dataset:
        bands = dataset.read()
    return {
        "workers": workers,
        "site_radius_m": site_radius_m,
        "wall_s": wall_s,
        "combine_s": combine_s,
        "per_site": per_site,
        "summary": summary,
        "bands": bands,
    }


def main() -> None:
    docs = ROOT / "docs" / "benchmarks"
    with tempfile.TemporaryDirectory() as scratch:
        keep = Path(scratch)
        results = [run(1, SITE_RADIUS_M, keep), run(2, SITE_RADIUS_M, keep), run(2, 2 * SITE_RADIUS_M, keep)]
        for name in ("best-server", "sinr"):
            (docs / f"plan-{name}.png").write_bytes((keep / f"plan-{name}-{SITE_RADIUS_M:g}.png").read_bytes())
    one, two, wide = results
    compile_s = median(s["compile_s"] for s in one["per_site"].values())
    solve_s = median(s["solve_s"] for s in one["per_site"].values())
    wide_compile_s = median(s["compile_s"] for s in wide["per_site"].values())
    wide_solve_s = median(s["solve_s"] for s in wide["per_site"].values())
    summary = one["summary"]
    # what the site radius leaves out: the plan at R against the plan at 2R, cell by cell
    rss, server, sinr = two["bands"][:3]
    wide_rss, wide_server, wide_sinr = wide["bands"][:3]
    both = np.isfinite(sinr) & np.isfinite(wide_sinr)
    sinr_error = np.abs(sinr[both] - wide_sinr[both])
    rss_error = np.abs(rss[both] - wide_rss[both])
    same_server = float((server[both] == wide_server[both]).mean())
    per_site_combine_s = one["combine_s"] / 12

    def figures(error: np.ndarray) -> str:
        return f"{np.median(error):.2f} / {np.percentile(error, 95):.2f} / {error.max():.1f}"

    lines = [
        "# A 12-site plan through the service",
        "",
        f"`benchmarks/plan.py` on {platform.machine()}, 2 cores, CPU only (Mitsuba LLVM), Python "
        f"{platform.python_version()}: "
        "`owrt serve` on 127.0.0.1 with 1, then 2 workers, on a fresh data directory each time (every scene compiled, "
        "every map solved), one `POST /plans` polled to the end.",
        "",
        f"Plan: 12 three-sector sites (tr38901, 6 degree downtilt, 43 dBm, {HEIGHT_AGL_M:g} m above ground) on a 4 "
        "x 3 grid "
        '(500 m east, 667 m north apart) over 2 x 2 km of Piedmont, CA (OSM buildings, SRTM 1" terrain); '
        f"{PLAN['cell_size_m']:g} m cells, {PLAN['samples_per_tx']:,} rays per sector at R = {SITE_RADIUS_M:g} m "
        "(4x that at "
        f"{2 * SITE_RADIUS_M:g} m: the same rays per cell), depth {PLAN['max_depth']}, "
        f"diffraction {'on' if PLAN['diffraction'] else 'off'}, 3.5 GHz, 20 MHz, NF 7 dB.",
        "",
        "| workers | site radius R | wall s | sites/min | compile s per site | solve s per site (3 sectors) |",
        "|---|---|---|---|---|---|",
        *(
            f"| {r['workers']} | {r['site_radius_m']:g} m | {r['wall_s']:.1f} | {60 * 12 / r['wall_s']:.1f} | "
            f"{median(s['compile_s'] for s in r['per_site'].values()):.1f} | "
            f"{median(s['solve_s'] for s in r['per_site'].values()):.1f} |"
            for r in results
        ),
        "",
        f"Two workers on these two cores: {one['wall_s'] / two['wall_s']:.2f}x the throughput of one (the API "
        "process and "
        "the plan's polling share the cores). Per site: the median of the 12 sites' compile and solve, timed from "
        "their "
        f"jobs' progress. Combining 12 sites onto the 200 x 200 plan grid: {one['combine_s']:.2f} s in-process.",
        "",
        f"Result at R = {SITE_RADIUS_M:g} m: {summary['covered_fraction']:.1%} of the cells outside buildings covered "
        f"(RSS >= -100 dBm and SINR >= 0 dB); SINR p5 / p50 / p95 {summary['sinr_db']['p5']:.1f} / "
        f"{summary['sinr_db']['p50']:.1f} / {summary['sinr_db']['p95']:.1f} dB, RSS p50 "
        f"{summary['rss_dbm']['p50']:.1f} dBm.",
        "",
        "![best server](plan-best-server.png) ![SINR](plan-sinr.png)",
        "",
        "## What the site radius leaves out",
        "",
        f"Each site contributes only inside its square of +-R. The plan at R = {SITE_RADIUS_M:g} m against the same "
        "plan at "
        f"{2 * SITE_RADIUS_M:g} m, over the {int(both.sum()):,} cells valued in both: SINR differs by median / p95 "
        "/ max "
        f"{figures(sinr_error)} dB, the best server's RSS by {figures(rss_error)} dB, and the best server is the same "
        f"in {same_server:.1%} of them. The smaller R leaves out interferers beyond it, so its SINR is optimistic "
        "near the squares' edges (the straight edges in the SINR picture); choose R so that each site's square holds "
        "the sites that interfere with it. The larger R cost "
        f"{wide_compile_s / compile_s:.1f}x the compile and {wide_solve_s / solve_s:.1f}x the solve per site.",
        "",
        "## 500 sites on 20 GPU workers: an estimate, not a measurement",
        "",
        f"From the figures above (R = {SITE_RADIUS_M:g} m): a site costs {compile_s:.1f} s to compile (CPU work, "
        "the same on "
        f"a GPU machine's CPU) and {solve_s:.1f} s to solve on this CPU. No GPU was measured for this: the solve's "
        "speed-up on a GPU over this 2-core LLVM backend is an assumption in the table. Each site job runs on one "
        "worker, so 500 sites on 20 workers are 25 rounds; combining is one more job on one worker, "
        f"{per_site_combine_s * 1e3:.0f} ms per site here (the same window per site), so "
        f"{500 * per_site_combine_s:.0f} s "
        "for 500.",
        "",
        "| solve speed-up (assumed) | per site s | 500 sites on 20 workers |",
        "|---|---|---|",
        *(
            f"| {k}x | {compile_s + solve_s / k:.1f} | "
            f"{(25 * (compile_s + solve_s / k) + 500 * per_site_combine_s) / 60:.1f} min |"
            for k in (1, 10, 50)
        ),
        "",
        "The 1x row is 20 workers like this machine's. With a fast GPU the compile dominates the site cost.",
        "",
    ]
    (docs / "plan.md").write_text("\n".join(lines))
    stored = [{k: v for k, v in r.items() if k != "bands"} for r in results]
    (docs / "plan.json").write_text(
        json.dumps(
            {
                "results": stored,
                "sinr_error_db": figures(sinr_error),
                "rss_error_db": figures(rss_error),
                "same_server": same_server,
            },
            indent=2,
        )
        + "\n"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    main()
