"""What 1,000 points cost: owrt.points (Sionna's PathSolver) on Monaco, one tr38901 sector.

La Condamine at a radius of 250 m (OSM buildings, SRTM terrain at 1 m), the sector 25 m above the
ground, 1,000 points at random 1.5 m above the ground, 3.5 GHz, every core; per setting the wall
time of :func:`owrt.points.solve` (the scene loaded warm, the median of 2 runs) and the share of
points with a path. Writes docs/benchmarks/points.md and prints it.
Run: .venv/bin/python benchmarks/points.py
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from statistics import median

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from owrt import points  # noqa: E402
from owrt.compile import compile_scene  # noqa: E402
from owrt.frame import SceneFrame  # noqa: E402
from owrt.radio import make_request  # noqa: E402
from owrt.spec import make_spec  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
CACHE = Path(os.environ.get("OWRT_BENCH_CACHE", tempfile.mkdtemp()))
CENTRE, RADIUS_M, POINTS = (43.7360, 7.4190), 250.0, 1000
TX = {"name": "sector", "latitude": 43.7365, "longitude": 7.4200, "height_agl": 25.0, "power_dbm": 40.0,
      "azimuth_deg": 200.0, "downtilt_deg": 6.0}  # fmt: skip
SETTINGS = (  # (max_depth, samples per source, diffraction)
    (1, 10**5, False), (2, 10**5, False), (2, 3 * 10**5, False), (2, 10**6, False), (2, 3 * 10**5, True),
)  # fmt: skip


def main() -> None:
    spec = make_spec(*CENTRE, RADIUS_M, buildings=(str(DATA / "monaco/monaco-latest.osm.pbf"),),
                     terrain_source=(str(DATA / "monaco/N43E007.hgt.zip"),), terrain_resolution_m=1.0)  # fmt: skip
    scene = compile_scene(spec, cache_dir=CACHE / "scenes").path
    frame = SceneFrame(*CENTRE, 0.0, RADIUS_M)
    east, north = np.random.default_rng(3).uniform(-240.0, 240.0, (2, POINTS))
    lon, lat, _ = frame.to_geographic(east, north)
    made = points.make_points(
        [{"name": str(k), "latitude": b, "longitude": a} for k, (a, b) in enumerate(zip(lon, lat))]
    )
    rows = []
    for depth, samples, diffraction in SETTINGS:
        request = make_request([TX], frequency_hz=3.5e9, pattern="tr38901", max_depth=depth, samples_per_tx=samples,
                               diffraction=diffraction)  # fmt: skip
        times, answered = [], []
        for _ in range(2):
            start = time.perf_counter()
            result, arrays = points.solve(request, scene, made)
            times.append(time.perf_counter() - start)
            answered.append(sum(r["paths"] > 0 for r in result) / POINTS)
        rows.append((depth, samples, diffraction, median(times), answered[-1], int(arrays["gain"].shape[2])))
        print(rows[-1], flush=True)
    lines = [
        "# What 1,000 points cost",
        "",
        f"`benchmarks/points.py` on {platform.machine()}, 2 cores, CPU only (Mitsuba LLVM), Python "
        f"{platform.python_version()}: `owrt.points.solve` (Sionna's PathSolver) on Monaco (La Condamine, radius "
        f"{RADIUS_M:g} m, OSM buildings, SRTM terrain), one tr38901 sector 25 m above the ground, {POINTS:,} points "
        "at random 1.5 m above the ground, 3.5 GHz, every core. Wall time of one call (the median of 2; scene loading, "
        "placing the points and the figures included).",
        "",
        "| depth | rays per source | diffraction | wall s | ms per point | points with a path | most paths |",
        "|---|---|---|---|---|---|---|",
        *(
            f"| {d} | {s:,} | {'on' if f else 'off'} | {t:.1f} | {1e3 * t / POINTS:.1f} | {a:.1%} | {p} |"
            for d, s, f, t, a, p in rows
        ),
        "",
        "A point without a path is one no ray reaches at that depth (in a street shadow, or inside a building); a "
        "radio map's profile model answers such cells, the PathSolver does not. The first row also pays Dr.Jit's "
        "kernel compilation.",
        "",
    ]
    (ROOT / "docs" / "benchmarks" / "points.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
