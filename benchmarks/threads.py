"""Solver threads: what one thread (bit-identical maps) costs against every core, and how far maps on
every core vary from run to run.

Monaco (250 m, SRTM3, OSM buildings) and San Francisco Parnassus (250 m), 1e6 rays, depth 3, 5 m
cells, the default four lattices, with and without first-order diffraction. Per case: the solve's
median wall time over 3 runs on one thread and on every core (warm kernels: a first, untimed solve
each), and the per-cell |difference| in dB between runs on every core (each against the first), and
between one-thread runs (zero: the check). Cells covered (>= -150 dB) in both runs count; a cell
covered in one run only is counted apart.

Writes docs/threads.md and prints it. Run: .venv/bin/python benchmarks/threads.py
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
sys.path.insert(0, str(ROOT / "benchmarks"))
from speed_vs_error import SCENES  # noqa: E402

CACHE = Path(os.environ.get("OWRT_BENCH_CACHE", tempfile.mkdtemp()))
RUNS = 3
SOLVE = {"frequency_hz": 3.5e9, "cell_size_m": 5.0, "samples_per_tx": 10**6, "max_depth": 3, "seed": 1}


def solve_db(scene_dir: Path, tx: dict, diffraction: bool) -> tuple[np.ndarray, float]:
    from owrt import radio, radiomap

    request = radio.make_request([tx], diffraction=diffraction, **SOLVE)
    started = time.perf_counter()
    scene, radio_map = radio.solve(request, scene_dir)
    seconds = time.perf_counter() - started
    return radiomap.raster(scene, radio_map).values_db[0].ravel(), seconds


def spread(reference: np.ndarray, other: np.ndarray) -> tuple[float, float, float, int]:
    """|dB| over the cells covered (>= the default threshold) in both runs; cells covered in one run only."""
    from owrt.radiomap import COVERAGE_THRESHOLDS

    covered_a, covered_b = (
        np.nan_to_num(m, nan=-np.inf) >= COVERAGE_THRESHOLDS["path_gain"] for m in (reference, other)
    )
    both = covered_a & covered_b
    difference = np.abs(other[both] - reference[both])
    return (
        float(np.median(difference)),
        float(np.percentile(difference, 95)),
        float(difference.max()),
        int((covered_a != covered_b).sum()),
    )


def main() -> None:
    from owrt import rt
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    rt.select_device("cpu")
    cores = len(os.sched_getaffinity(0))
    rows = []
    for name in ("Monaco", "San Francisco"):
        scene_dir = compile_scene(make_spec(**SCENES[name]["spec"]), cache_dir=CACHE).path
        for diffraction in (False, True):
            timings, maps = {}, {}
            for threads in (1, None):
                rt.set_threads(threads)
                solve_db(scene_dir, SCENES[name]["tx"], diffraction)  # warm the kernels
                runs = [solve_db(scene_dir, SCENES[name]["tx"], diffraction) for _ in range(RUNS)]
                timings[threads], maps[threads] = float(np.median([s for _, s in runs])), [m for m, _ in runs]
            one = [spread(maps[1][0], m) for m in maps[1][1:]]
            every = [spread(maps[None][0], m) for m in maps[None][1:]]
            worst = max(every, key=lambda r: r[1])
            rows.append(
                f"| {name} | {'on' if diffraction else 'off'} | {timings[1]:.2f} | {timings[None]:.2f} | "
                f"{timings[1] / timings[None]:.2f}x | {max(r[2] for r in one):.2g} | {worst[0]:.2g} | {worst[1]:.2g} | "
                f"{worst[2]:.2g} | {worst[3]} |"
            )
            print(rows[-1], flush=True)
    rt.set_threads(None)
    lines = [
        "# Solver threads: the cost of bit-identical maps, and the spread on every core",
        "",
        f"`benchmarks/threads.py` on {platform.machine()}, {cores} cores, CPU only (Mitsuba LLVM), Python "
        f"{platform.python_version()}: 250 m squares, 1e6 rays, depth 3, 5 m cells, 4 lattices, seed 1. Times: "
        f"median of {RUNS} solves after a warm-up. Spread: per-cell |dB| between two runs with the same seed, the "
        "worst pair of the runs against the first (median / p95 / max over the cells covered in both, at or above "
        "-150 dB, the statistics' default threshold; the last column counts the cells covered in one run only).",
        "",
        "| scene | diffraction | 1 thread s | every core s | ratio | 1 thread: max dB | every core: median dB | "
        "p95 dB | max dB | cells covered in one run |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "Every core is the default (library, CLI, worker, plans). `owrt radiomap --reproducible`, `owrt plan "
        "--reproducible`, `OWRT_SERVICE_SOLVER_THREADS=1` for the worker, or `owrt.rt.set_threads(1)` once in a "
        "process give bit-identical maps for a seed, at the cost in the ratio column (on this machine's two "
        "cores; it grows with the cores). Without diffraction the runs on every core differ only in the order "
        "float32 contributions are added; with it, Sionna keeps the first ray to reach a wedge, so some cells "
        "differ by whole dB.",
        "",
    ]
    target = ROOT / "docs" / "threads.md"
    target.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
