"""A worker's memory over many radio maps: the engine's own job code, 200 maps on one process.

Compiles the Monaco 250 m scene, then runs radio-map jobs one after another in this process exactly as
the worker's engine does (load the scene, solve, export GeoTIFF, PNG and statistics), each with its own
seed, and records the resident set size. Prints RSS after 10 and after every 50 maps and writes
docs/benchmarks/worker-memory.md. Run: .venv/bin/python benchmarks/worker_memory.py
"""

from __future__ import annotations

import gc
import platform
import time
from pathlib import Path

from engine import ROOT, jobs

SCENE = {
    "latitude": 43.7360,
    "longitude": 7.4190,
    "radius_m": 250.0,
    "buildings": "monaco/monaco-latest.osm.pbf",
    "terrain_source": "monaco/N43E007.hgt.zip",
    "terrain_resolution_m": 2.0,
}
RADIO = {
    "transmitters": [{"latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0, "power_dbm": 30.0}],
    "frequency_hz": 3.5e9,
    "cell_size_m": 10.0,
    "rx_height_m": 1.5,
    "samples_per_tx": 20_000,
    "max_depth": 2,
    "metric": "path_gain",
    "diffraction": True,
    "lattices": 4,
}
MAPS = 200


def rss_mib() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def main() -> None:
    with jobs() as run:
        scene = run("scene", "s" * 20, SCENE)
        samples, started = [], time.perf_counter()
        for i in range(1, MAPS + 1):
            run("radiomap", f"{i:020d}", {**RADIO, "seed": i, "scene_path": scene["path"]})
            if i == 10 or i % 50 == 0:
                gc.collect()
                samples.append((i, rss_mib(), time.perf_counter() - started))
                print(f"after {i:3d} maps: RSS {samples[-1][1]:7.1f} MiB ({samples[-1][2]:6.1f} s)", flush=True)
    after_10 = samples[0][1]
    lines = [
        "# Worker memory over many radio maps",
        "",
        f"`benchmarks/worker_memory.py` on {platform.machine()}, Python {platform.python_version()}, LLVM variant: the "
        f"engine's job code in one process, Monaco 250 m, {RADIO['samples_per_tx']:,} rays x {RADIO['lattices']} "
        "lattices, "
        "depth 2 with diffraction, 10 m cells, a new seed (and output directory) per map.",
        "",
        "| maps | RSS MiB | vs after 10 | seconds |",
        "|---|---|---|---|",
        *[f"| {i} | {rss:.1f} | {rss - after_10:+.1f} | {seconds:.0f} |" for i, rss, seconds in samples],
    ]
    out = ROOT / "docs" / "benchmarks" / "worker-memory.md"
    out.write_text("\n".join(lines) + "\n")
    print(out)


if __name__ == "__main__":
    main()
