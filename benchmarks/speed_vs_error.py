"""Speed against error on two real scenes: terrain tolerance, rays per transmitter, cell size.

Scenes: Monaco, La Condamine (OSM buildings and surfaces, SRTM3) and San Francisco, Parnassus
(OSM buildings with LiDAR heights, SRTM1 hillside), 250 m each. For each setting: compile
seconds, ground triangles, solve seconds, covered fraction, and the median and 95th-percentile
absolute path-gain difference (dB, cells covered in both) against a reference at the highest
fidelity (full 1 m grid, 1e8 rays, same cell size); for the terrain tolerance also against the
full grid at the same rays and seed. The spread between two seeds and between two ray lattices
(N and 1.05 N rays) at each ray count tells a difference from noise. Writes docs/speed-vs-error.md and
docs/speed-vs-error.png.
Run: .venv/bin/python benchmarks/speed_vs_error.py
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
DATA = ROOT.parent / "shared" / "data"
SCENES = {
    "Monaco": {
        "spec": {
            "latitude": 43.7360,
            "longitude": 7.4190,
            "radius_m": 250.0,
            "buildings": DATA / "monaco" / "monaco-latest.osm.pbf",
            "terrain_source": DATA / "monaco" / "N43E007.hgt.zip",
        },
        "tx": {"latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0, "power_dbm": 30.0},
    },
    "San Francisco": {
        "spec": {
            "latitude": 37.76375,
            "longitude": -122.46305,
            "radius_m": 250.0,
            "buildings": DATA / "sf" / "overpass_sf_parnassus_buildings.json.gz",
            "surfaces": "none",
            "terrain_source": DATA / "sf" / "N37W123_sfbay_srtm1_crop.tif",
        },
        "tx": {"latitude": 37.7640, "longitude": -122.4640, "height_agl": 30.0, "power_dbm": 30.0},
    },
}
TOLERANCES_M = (0.05, 0.1, 0.25, 0.5, 1.0, 2.0)
REFERENCE_SAMPLES = int(float(os.environ.get("OWRT_BENCH_REFERENCE_SAMPLES", "1e8")))
SEEDS = (2, 3)
LATTICE_STEP = 1.05  # N and 1.05 N rays: two different ray lattices of the same density
MARKER = "<!-- below: benchmarks/diffraction.py -->"


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from owrt import radiomap, rt
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    rt.select_device("cpu")
    cache = tempfile.mkdtemp()

    def scene_for(scene, tolerance):
        spec = make_spec(**SCENES[scene]["spec"], terrain_resolution_m=1.0, terrain_tolerance_m=tolerance)
        started = time.perf_counter()
        compiled = compile_scene(spec, cache_dir=cache)
        seconds = time.perf_counter() - started
        triangles = sum(v for k, v in compiled.triangle_counts.items() if k.startswith("terrain-"))
        return compiled.path, seconds, triangles

    def solve(scene, path, samples, cell, seed):
        loaded = rt.load_scene(path)
        rt.add_transmitter(loaded, "tx", **SCENES[scene]["tx"])
        started = time.perf_counter()
        radio_map = rt.compute_radio_map(
            loaded,
            frequency_hz=3.5e9,
            cell_size_m=cell,
            samples_per_tx=samples,
            max_depth=3,
            seed=seed,
            diffraction=False,
            lattices=1,
            line_of_sight="sampled",
        )
        seconds = time.perf_counter() - started
        return radiomap.raster(loaded, radio_map).values_db[0], seconds

    def compare(values, reference):
        both = np.isfinite(values) & np.isfinite(reference)
        diff = np.abs(values[both] - reference[both])
        return float(np.median(diff)), float(np.percentile(diff, 95)), float(np.isfinite(values).mean())

    results = {}
    for scene in SCENES:
        grid_path, grid_compile_s, grid_triangles = scene_for(scene, None)
        references, rows, spread = {}, [], {}
        for cell in (1.0, 2.0, 5.0):
            references[cell], seconds = solve(scene, grid_path, REFERENCE_SAMPLES, cell, seed=1)
            print(f"{scene}: reference, cell {cell:g} m, {REFERENCE_SAMPLES:.0e} rays in {seconds:.1f} s", flush=True)
        grid_maps = {}
        for samples in (10**5, 10**6, 10**7):
            first, seconds = solve(scene, grid_path, samples, 5.0, seed=SEEDS[0])
            second, _ = solve(scene, grid_path, samples, 5.0, seed=SEEDS[1])
            other_lattice, _ = solve(scene, grid_path, int(samples * LATTICE_STEP), 5.0, seed=SEEDS[0])
            grid_maps[samples] = first
            spread[samples] = (*compare(first, second)[:2], *compare(first, other_lattice)[:2])
            rows.append(
                (
                    "rays",
                    f"{samples:.0e}",
                    grid_compile_s,
                    grid_triangles,
                    seconds,
                    *_order(compare(first, references[5.0])),
                    None,
                )
            )
            print(scene, rows[-1], "spread", spread[samples], flush=True)
        for cell in (1.0, 2.0):
            values, seconds = solve(scene, grid_path, 10**7, cell, seed=SEEDS[0])
            rows.append(
                (
                    "cell size",
                    f"{cell:g} m",
                    grid_compile_s,
                    grid_triangles,
                    seconds,
                    *_order(compare(values, references[cell])),
                    None,
                )
            )
            print(scene, rows[-1], flush=True)
        for tolerance in TOLERANCES_M:
            path, compile_s, triangles = scene_for(scene, tolerance)
            values, seconds = solve(scene, path, 10**7, 5.0, seed=SEEDS[0])
            rows.append(
                (
                    "terrain tolerance",
                    f"{tolerance:g} m",
                    compile_s,
                    triangles,
                    seconds,
                    *_order(compare(values, references[5.0])),
                    compare(values, grid_maps[10**7])[0],
                )
            )
            print(scene, rows[-1], flush=True)
        results[scene] = (grid_compile_s, grid_triangles, rows, spread)
    _write(results)


def _order(stats):
    median, p95, covered = stats
    return covered, median, p95


def _write(results) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = [
        "# Speed against error",
        "",
        f"Produced by `benchmarks/speed_vs_error.py` on {platform.machine()}, 2 CPU cores, 24 GiB, no GPU "
        "(Mitsuba LLVM variant, all threads), Python " + platform.python_version() + ". One transmitter per "
        "scene, 3.5 GHz, depth 3, receivers 1.5 m above the terrain, 5 m cells unless the row says otherwise. "
        f"Reference: full 1 m grid, {REFERENCE_SAMPLES:.0e} rays per transmitter, same cell size. The terrain "
        "tolerance rows use 1e7 rays; `vs grid` is their median difference to the full grid at 1e7 rays and the "
        "same seed. Differences are over cells covered in both maps.",
        "",
        "These rows measure the ray solver alone (the line of sight sampled, one lattice). With owrt's "
        "defaults (the exact line of sight, every cell answered by the rays or the profile model) the error at "
        "radii of 250 m, 1 km and 2 km, per source and over every outdoor cell, is in `docs/every-cell.md` "
        "(`benchmarks/every_cell.py`).",
        "",
        "Sionna's RadioMapSolver shoots a fixed Fibonacci lattice of directions; the seed only drives its "
        "random choices at interactions, so two seeds give nearly the same map and their spread understates "
        "the sampling noise. A lattice of a few per cent more rays is an independent draw of the same "
        "density: its spread is the noise a difference must beat.",
        "",
    ]
    fig, axes = plt.subplots(1, len(results), figsize=(6 * len(results), 4.5), squeeze=False)
    for ax, (scene, (grid_compile_s, grid_triangles, rows, spread)) in zip(axes[0], results.items()):
        spec = SCENES[scene]
        lines += [
            f"## {scene} ({spec['spec']['latitude']}, {spec['spec']['longitude']}, 250 m)",
            "",
            f"Transmitter {spec['tx']['height_agl']:g} m above the ground at {spec['tx']['latitude']}, "
            f"{spec['tx']['longitude']}. The full grid compiles in {grid_compile_s:.2f} s with "
            f"{grid_triangles:,} ground triangles.",
            "",
            "| sweep | setting | compile s | ground triangles | solve s | covered | median abs dB | p95 abs dB | vs "
            "grid dB |",
            "|---|---|---|---|---|---|---|---|---|",
            *[
                f"| {s} | {v} | {c:.2f} | {t:,} | {sv:.2f} | {cov:.1%} | {m:.2f} | {p:.2f} | "
                f"{'' if g is None else f'{g:.3f}'} |"
                for s, v, c, t, sv, cov, m, p, g in rows
            ],
            "",
            "Sampling noise (full grid, 5 m cells): two seeds (2 and 3) at the same ray count, and two ray "
            f"lattices (N and {LATTICE_STEP:g} N rays, seed 2). A difference below the lattice spread is noise.",
            "",
            "| rays | seed spread median dB | seed spread p95 dB | lattice spread median dB | lattice spread p95 dB |",
            "|---|---|---|---|---|",
            *[f"| {k:.0e} | {m:.3f} | {p:.2f} | {lm:.3f} | {lp:.2f} |" for k, (m, p, lm, lp) in spread.items()],
            "",
        ]
        for sweep, marker in (("rays", "o"), ("cell size", "s"), ("terrain tolerance", "^")):
            points = [(r[4], r[6], r[1]) for r in rows if r[0] == sweep]
            ax.plot([p[0] for p in points], [p[1] for p in points], marker=marker, label=sweep)
            for x, y, label in points:
                ax.annotate(label, (x, y), textcoords="offset points", xytext=(4, 4), fontsize=8)
        ax.axhline(spread[10**7][2], color="grey", linewidth=0.8, linestyle=":", label="lattice spread at 1e7 rays")
        ax.set_xscale("log")
        ax.set_xlabel("solve seconds (2 CPU cores)")
        ax.set_ylabel("median |path gain - reference| [dB]")
        ax.set_title(f"{scene}, 250 m")
        ax.legend()
    lines += ["![speed against error](speed-vs-error.png)", ""]
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "speed-vs-error.png", dpi=110)
    text = "\n".join(lines)
    path = ROOT / "docs" / "speed-vs-error.md"
    kept = path.read_text().partition(MARKER)[1:] if path.exists() else ("", "")
    path.write_text(text + ("\n" + "".join(kept) if kept[0] else ""))  # benchmarks/diffraction.py's section stays
    print(text)


if __name__ == "__main__":
    main()
