"""Compile time per stage, peak memory and triangle counts: Monaco, 250 m, 1 m terrain, error-bounded and full grid.

Run: .venv/bin/python benchmarks/compile.py [--repeat 3]. Prints a table and writes
docs/benchmarks/compile.md. Each run compiles into a fresh cache directory.
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "monaco"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    sys.path.insert(0, str(ROOT))
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    from owrt import rt
    from owrt.spec import DEFAULT_TERRAIN_TOLERANCE_M

    rt.select_device("cpu")
    lines = [
        "# Compile benchmark: Monaco, La Condamine, radius 250 m, terrain 1 m",
        "",
        f"Machine: {platform.machine()}, {platform.processor() or 'cpu'}, 2 cores, Python {platform.python_version()}; "
        f"{args.repeat} runs, median (min-max). Produced by `benchmarks/compile.py`.",
    ]
    for title, tolerance in ((f"error-bounded ground, {DEFAULT_TERRAIN_TOLERANCE_M:g} m (default)", DEFAULT_TERRAIN_TOLERANCE_M),
                             ("full grid", None)):
        spec = make_spec(43.7360, 7.4190, 250.0, buildings=DATA / "monaco-latest.osm.pbf",
                         terrain_source=DATA / "N43E007.hgt.zip", terrain_resolution_m=1.0, terrain_tolerance_m=tolerance)
        lines += ["", f"## {title}", ""] + _measure(spec, args.repeat, compile_scene, rt)
    text = "\n".join(lines) + "\n"
    print(text)
    out = ROOT / "docs" / "benchmarks" / "compile.md"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)


def _measure(spec, repeat: int, compile_scene, rt) -> list[str]:
    """Stage timings, peak memory, load time and triangle counts of compiling ``spec`` ``repeat`` times."""
    runs, totals = [], []
    tracemalloc.start()
    for _ in range(repeat):
        with tempfile.TemporaryDirectory() as cache:
            started = time.perf_counter()
            result = compile_scene(spec, cache_dir=cache)
            totals.append(time.perf_counter() - started)
            runs.append(result.timings_s)
            triangles = result.triangle_counts
    peak_traced_mib = tracemalloc.get_traced_memory()[1] / 2**20
    tracemalloc.stop()
    peak_rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    with tempfile.TemporaryDirectory() as cache:
        path = compile_scene(spec, cache_dir=cache).path
        rt.load_scene(path)  # the first load in a process also starts Dr.Jit
        started = time.perf_counter()
        rt.load_scene(path)
        load_s = time.perf_counter() - started
    lines = ["| stage | seconds |", "|---|---|"]
    for stage in runs[0]:
        values = [r[stage] for r in runs]
        lines.append(f"| {stage} | {statistics.median(values):.3f} ({min(values):.3f}-{max(values):.3f}) |")
    lines.append(f"| **total** | {statistics.median(totals):.3f} ({min(totals):.3f}-{max(totals):.3f}) |")
    lines.append(f"| sionna.rt load (LLVM) | {load_s:.3f} |")
    lines += [
        "",
        f"Peak memory: {peak_traced_mib:.0f} MiB traced by tracemalloc (Python and NumPy allocations), "
        f"{peak_rss_mib:.0f} MiB peak resident set of the process so far (includes the Python runtime and libraries).",
        "",
        "| object | triangles |",
        "|---|---|",
    ]
    lines += [f"| {name} | {count:,} |" for name, count in sorted(triangles.items())]
    lines.append(f"| **all** | {sum(triangles.values()):,} |")
    return lines


if __name__ == "__main__":
    main()
