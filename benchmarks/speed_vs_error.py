"""Speed against error on Monaco (250 m): terrain tolerance, rays per transmitter, cell size.

For each setting: compile seconds, ground triangles, solve seconds, covered fraction, and the
median and 95th-percentile absolute path-gain difference (dB, cells covered in both) against a
reference at the highest fidelity (full 1 m grid, 1e8 rays); plus the seed-to-seed spread at each
ray count, so that a difference can be told from noise. Writes docs/speed-vs-error.md and
docs/speed-vs-error.png. Run: .venv/bin/python benchmarks/speed_vs_error.py
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "monaco"
TX = {"latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0, "power_dbm": 30.0}
REFERENCE_SAMPLES = int(float(os.environ.get("OWRT_BENCH_REFERENCE_SAMPLES", "1e8")))


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from owrt import radiomap, rt
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    rt.select_device("cpu")
    cache = tempfile.mkdtemp()

    def scene_for(tolerance):
        spec = make_spec(43.7360, 7.4190, 250.0, buildings=DATA / "monaco-latest.osm.pbf",
                         terrain_source=DATA / "N43E007.hgt.zip", terrain_resolution_m=1.0, terrain_tolerance_m=tolerance)
        started = time.perf_counter()
        compiled = compile_scene(spec, cache_dir=cache)
        seconds = time.perf_counter() - started
        triangles = sum(v for k, v in compiled.triangle_counts.items() if k.startswith("terrain-"))
        return compiled.path, seconds, triangles

    def solve(path, samples, cell, seed):
        scene = rt.load_scene(path)
        rt.add_transmitter(scene, "tx", **TX)
        started = time.perf_counter()
        radio_map = rt.compute_radio_map(scene, frequency_hz=3.5e9, cell_size=cell, samples_per_tx=samples,
                                         max_depth=3, seed=seed, deterministic=False)
        seconds = time.perf_counter() - started
        return radiomap.raster(scene, radio_map).values_db[0], seconds

    def compare(values, reference):
        both = np.isfinite(values) & np.isfinite(reference)
        diff = np.abs(values[both] - reference[both])
        return float(np.median(diff)), float(np.percentile(diff, 95)), float(np.isfinite(values).mean())

    grid_path, grid_compile_s, grid_triangles = scene_for(None)
    references, rows, spread = {}, [], {}
    for cell in (1.0, 2.0, 5.0):
        references[cell], seconds = solve(grid_path, REFERENCE_SAMPLES, cell, seed=1)
        print(f"reference cell {cell} m: {REFERENCE_SAMPLES:.0e} rays in {seconds:.1f} s", flush=True)
    for samples in (10**5, 10**6, 10**7):
        first, seconds = solve(grid_path, samples, 5.0, seed=2)
        second, _ = solve(grid_path, samples, 5.0, seed=3)
        spread[samples] = compare(first, second)[:2]
        median, p95, covered = compare(first, references[5.0])
        rows.append(("rays", f"{samples:.0e}", grid_compile_s, grid_triangles, seconds, covered, median, p95))
        print(rows[-1], "spread", spread[samples], flush=True)
    for cell in (1.0, 2.0):
        values, seconds = solve(grid_path, 10**7, cell, seed=2)
        median, p95, covered = compare(values, references[cell])
        rows.append(("cell size", f"{cell:g} m", grid_compile_s, grid_triangles, seconds, covered, median, p95))
        print(rows[-1], flush=True)
    for tolerance in (0.1, 0.25, 0.5, 1.0, 2.0):
        path, compile_s, triangles = scene_for(tolerance)
        values, seconds = solve(path, 10**7, 5.0, seed=2)
        median, p95, covered = compare(values, references[5.0])
        rows.append(("terrain tolerance", f"{tolerance:g} m", compile_s, triangles, seconds, covered, median, p95))
        print(rows[-1], flush=True)

    header = ["| sweep | setting | compile s | ground triangles | solve s | covered | median abs dB | p95 abs dB |",
              "|---|---|---|---|---|---|---|---|"]
    table = [f"| {s} | {v} | {c:.2f} | {t:,} | {sv:.2f} | {cov:.1%} | {m:.2f} | {p:.2f} |"
             for s, v, c, t, sv, cov, m, p in rows]
    noise = ["| rays | median abs dB | p95 abs dB |", "|---|---|---|"] + [
        f"| {k:.0e} | {m:.2f} | {p:.2f} |" for k, (m, p) in spread.items()]
    text = "\n".join([
        "# Speed against error (Monaco, La Condamine, 250 m)", "",
        f"Produced by `benchmarks/speed_vs_error.py` on {platform.machine()}, 2 CPU cores (Mitsuba LLVM variant, "
        "all threads), Python " + platform.python_version() + ". One transmitter 20 m above the ground at "
        "43.7365 N 7.4200 E, 3.5 GHz, depth 3, receivers 1.5 m above the terrain. Reference: full 1 m grid, "
        f"{REFERENCE_SAMPLES:.0e} rays per transmitter, at the same cell size (5 m unless the row says otherwise). "
        f"The full grid compiles in {grid_compile_s:.2f} s with {grid_triangles:,} ground triangles.", "",
        *header, *table, "",
        "Seed-to-seed spread (two seeds, full grid, 5 m cells): a difference below it is noise.", "",
        *noise, "",
        "![speed against error](speed-vs-error.png)", "",
    ])
    (ROOT / "docs" / "speed-vs-error.md").write_text(text)
    print(text)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for sweep, marker in (("rays", "o"), ("cell size", "s"), ("terrain tolerance", "^")):
        points = [(r[4], r[6], r[1]) for r in rows if r[0] == sweep]
        ax.plot([p[0] for p in points], [p[1] for p in points], marker=marker, label=sweep)
        for x, y, label in points:
            ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
    for samples, (median, _) in spread.items():
        ax.axhline(median, color="grey", linewidth=0.6, linestyle=":")
    ax.set_xscale("log")
    ax.set_xlabel("solve seconds (2 CPU cores)")
    ax.set_ylabel("median |path gain - reference| [dB]")
    ax.set_title("Monaco 250 m: speed against error (dotted: seed-to-seed spread)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "speed-vs-error.png", dpi=110)


if __name__ == "__main__":
    main()
