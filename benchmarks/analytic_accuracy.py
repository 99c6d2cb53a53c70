"""Accuracy against closed forms by square size and ray count: median / p95 / max |error dB|.

Free space against Friis and flat ITU medium dry ground against the incoherent two-ray model
(the slab reflection coefficient), with the oracles of tests/integration/test_analytic.py (each
cell's mean, no cell excluded: the incoherent two-ray sum has no nulls). Squares of radius
100, 250 and 500 m (sides 200, 500, 1000 m), 1e6, 1e7 and 1e8 rays, 5 m cells, transmitter 20 m
and receivers 1.5 m above ground, 3.5 GHz, V polarization, depth 3, seed 7, diffraction off
(nothing here diffracts), compute_radio_map's other defaults, on one solver thread (rt.set_threads(1)). Also
one lattice against the default lattice count at 1e7 rays where compute_radio_map has
``lattices``, and the error per octave of expected direct rays per cell on the 500 m square.
Writes docs/analytic-accuracy.md. Speed figures live here, never in timed tests.
Run: .venv/bin/python benchmarks/analytic_accuracy.py  (OWRT_BENCH_MAX_SAMPLES=1e7 skips 1e8)
"""

from __future__ import annotations

import datetime
import os
import platform
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUTPUT = ROOT / "docs" / "analytic-accuracy.md"
RADII_M = (100.0, 250.0, 500.0)
MAX_SAMPLES = int(float(os.environ.get("OWRT_BENCH_MAX_SAMPLES", "1e8")))
SAMPLES = tuple(n for n in (10**6, 10**7, 10**8) if n <= MAX_SAMPLES)
ORACLES = {"Friis": "none", "two-ray": "flat"}  # oracle -> terrain


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from owrt import radiomap, rt
    from owrt.compile import compile_scene
    from owrt.spec import make_spec
    from tests.integration import test_analytic as oracles

    rt.select_device("cpu")
    rt.set_threads(1)  # the figures in docs were measured on one thread
    cache = Path(tempfile.mkdtemp())
    began = time.perf_counter()

    def solve(radius_m, terrain, samples, **options):
        spec = make_spec(
            43.736,
            7.419,
            radius_m,
            buildings="none",
            surfaces="none",
            terrain=terrain,
            terrain_resolution_m=oracles.CELL_M,
        )
        scene = rt.load_scene(compile_scene(spec, cache_dir=cache).path)
        rt.add_transmitter(
            scene, "tx", latitude=43.736, longitude=7.419, height_agl=oracles.TX_HEIGHT_M, polarization="V"
        )
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            started = time.perf_counter()
            radio_map = rt.compute_radio_map(
                scene,
                frequency_hz=oracles.FREQUENCY_HZ,
                cell_size_m=oracles.CELL_M,
                rx_height_m=oracles.RX_HEIGHT_M,
                samples_per_tx=samples,
                max_depth=3,
                seed=oracles.SEED,
                diffraction=False,
                **options,
                line_of_sight="sampled",
            )
            seconds = time.perf_counter() - started
        data = radiomap.raster(scene, radio_map)
        east, north = (a.ravel() for a in data.layout.grid().cell_centres())
        run = rt.radio_map_run(radio_map)
        return {
            "values": data.values_db[0].ravel().astype(float),
            "east": east,
            "north": north,
            "seconds": seconds,
            "lattices": int(run.get("lattices", 1)),
            "warned": bool(caught),
        }

    def oracle_db(name, east, north):
        if name == "Friis":
            return oracles.cell_mean_db(oracles.friis_gain, east, north)
        return oracles.cell_mean_db(lambda e, n: oracles.two_ray_gain(e, n, "V"), east, north)

    def measure(name, radius_m, samples, **options):
        solved = solve(radius_m, ORACLES[name], samples, **options)
        covered = np.isfinite(solved["values"])
        error = np.abs(solved["values"] - oracle_db(name, solved["east"], solved["north"]))[covered]
        rays = oracles.expected_direct_rays(solved["east"], solved["north"], samples)
        row = {
            "oracle": name,
            "radius_m": radius_m,
            "samples": samples,
            **oracles.error_statistics(error),
            "uncovered": int((~covered).sum()),
            "cells": covered.size,
            "rays_min": float(rays.min()),
            "rays_median": float(np.median(rays)),
            **{k: solved[k] for k in ("seconds", "lattices", "warned")},
        }
        print(
            f"{name:8s} r={radius_m:4.0f} m N={samples:.0e} L={row['lattices']} median {row['median']:.3f} "
            f"p95 {row['p95']:.3f} max {row['max']:.2f} dB, uncovered {row['uncovered']}, "
            f"rays/cell min {row['rays_min']:.1f}, solve {row['seconds']:.1f} s",
            flush=True,
        )
        return row, solved, covered, error, rays

    solve(RADII_M[0], "flat", 10**5)  # warm-up: the first solve in a process also compiles kernels
    rows, octaves = [], None
    for radius_m in RADII_M:
        for samples in SAMPLES:
            for name in ORACLES:
                row, solved, covered, error, rays = measure(name, radius_m, samples)
                rows.append(row)
                if name == "Friis" and radius_m == 500.0 and samples == 10**7:
                    octaves = per_octave(error, rays[covered])
    lattice_rows, single_octaves = [], None
    if any(r["lattices"] != 1 for r in rows):  # the default splits the rays: compare one lattice
        for radius_m in RADII_M:
            for name in ORACLES:
                row, solved, covered, error, rays = measure(name, radius_m, 10**7, lattices=1)
                lattice_rows.append(row)
                if name == "Friis" and radius_m == 500.0:
                    single_octaves = per_octave(error, rays[covered])
    total_s = time.perf_counter() - began
    text = render(rows, lattice_rows, octaves, single_octaves, total_s)
    OUTPUT.write_text(text)
    print(f"\nwrote {OUTPUT.relative_to(ROOT)} in {total_s:.0f} s")


def per_octave(error, rays):
    rows = []
    edges = [*2.0 ** np.arange(13), np.inf]
    for low, high in zip(edges[:-1], edges[1:]):
        in_bin = (rays >= low) & (rays < high)
        if in_bin.sum():
            e = error[in_bin]
            rows.append(
                {
                    "low": low,
                    "high": high,
                    "cells": int(in_bin.sum()),
                    **_stats(e),
                    "scaled": float(np.median(e * rays[in_bin] ** 0.75)),
                }
            )
    return rows


def _stats(error):
    return {"median": float(np.median(error)), "p95": float(np.percentile(error, 95)), "max": float(error.max())}


def render(rows, lattice_rows, octaves, single_octaves, total_s) -> str:
    lattices = sorted({r["lattices"] for r in rows})
    lines = [
        "# Accuracy against closed forms",
        "",
        "Written by `benchmarks/analytic_accuracy.py` "
        f"({datetime.date.today().isoformat()}, {platform.machine()}, {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}; the whole run took {total_s:.0f} s). Free space against Friis and flat "
        "`itu_medium_dry_ground` against the incoherent two-ray model with the 0.2 m slab's reflection "
        "coefficient (ITU-R P.2040-4 eqs. (43a), (44)), the oracles of `tests/integration/test_analytic.py`: "
        "each the mean over its 5 m cell, as the solver estimates it. 3.5 GHz, V polarization, transmitter "
        "20 m and receivers 1.5 m above ground, depth 3, seed 7, diffraction off (only the flat square's rim "
        "could diffract; with it on the tests measured the same statistics), "
        f"one solver thread (`rt.set_threads(1)` at start), {', '.join(map(str, lattices))} ray "
        "lattice(s) per solve (`compute_radio_map`'s default). Radius r: the square's side is 2r.",
        "",
        "No cell is excluded: Sionna's RadioMapSolver adds powers, the incoherent two-ray sum has no "
        "nulls, and both oracles hold at every cell. Statistics are of |error dB| over the covered cells; "
        "cells no ray reached (no value) are counted under *uncovered*: their error is unbounded. *Rays/cell* "
        "is the expected direct rays per cell, N A (h_tx - h_rx) / (4 pi d^3), at the farthest cell (min) and "
        "the median cell.",
        "",
        "| r (m) | rays | rays/cell min / median | Friis median / p95 / max dB | two-ray median / p95 / max dB "
        "| uncovered Friis / two-ray | solve s Friis / two-ray |",
        "|---|---|---|---|---|---|---|",
    ]
    for radius_m in RADII_M:
        for samples in sorted({r["samples"] for r in rows}):
            pair = {r["oracle"]: r for r in rows if r["radius_m"] == radius_m and r["samples"] == samples}
            f, t = pair["Friis"], pair["two-ray"]
            lines.append(
                f"| {radius_m:.0f} | {_rays(samples)} | {_count(f['rays_min'])} / {_count(f['rays_median'])} "
                f"| {_triple(f)} | {_triple(t)} | {f['uncovered']} / {t['uncovered']} of {f['cells']} "
                f"| {f['seconds']:.1f} / {t['seconds']:.1f} |"
            )
    warned = sorted({(r["radius_m"], r["samples"]) for r in rows + lattice_rows if r["warned"]})
    if warned:
        lines += [
            "",
            "compute_radio_map warned (too few rays per cell) at: "
            + ", ".join(f"r = {r:.0f} m, {_rays(n)} rays" for r, n in warned)
            + ".",
        ]
    if lattice_rows:
        default = lattices[0] if len(lattices) == 1 else "default"
        lines += [
            "",
            f"## One lattice against {default} at 1e7 rays",
            "",
            "The same N rays as one Fibonacci lattice (`lattices=1`) or split over the default number of "
            "lattices of sizes 5 % apart. Lattices of nearly the same size are not independent where a cell is "
            "a thin sliver of solid angle (far, grazing cells): there all of them miss together, and the mean "
            "of several small lattices has a larger error than one lattice of all the rays.",
            "",
            "| r (m) | oracle | lattices | median / p95 / max dB | uncovered |",
            "|---|---|---|---|---|",
        ]
        for radius_m in RADII_M:
            for name in ORACLES:
                same = [x for x in lattice_rows if x["radius_m"] == radius_m and x["oracle"] == name]
                same += [x for x in rows if x["radius_m"] == radius_m and x["oracle"] == name and x["samples"] == 10**7]
                for r in same:
                    lines.append(f"| {radius_m:.0f} | {name} | {r['lattices']} | {_triple(r)} | {r['uncovered']} |")
    if octaves:
        default = octaves is not single_octaves and single_octaves is not None
        lines += [
            "",
            "## Error against expected rays per cell",
            "",
            "Friis, r = 500 m, 1e7 rays, by octave of expected direct rays per cell n"
            + (f" ({lattices[0]} lattices, the default; the last column also one lattice)" if default else "")
            + ". "
            "The error is the lattice's count discrepancy in the cell: its median is about 1.5 n^-3/4 dB with "
            "one lattice (L lattices: about L^(1/4) times that, and heavier tails) and its 95th percentile about 3 "
            "times the median, "
            "whatever the square. For n rays in a square's farthest cell (d = r sqrt 2, A = 25 m^2) it takes "
            "N = 4 pi d^3 n / (A (h_tx - h_rx)) rays: n = 40, a median of about 0.1 dB there with one lattice, is "
            "5e7 rays at r = 250 m and 4e8 at r = 500 m.",
            "",
            "| n | cells | median / p95 / max dB | median x n^(3/4) |"
            + (" one lattice: median x n^(3/4) |" if default else ""),
            "|---|---|---|---|" + ("---|" if default else ""),
        ]
        single = {o["low"]: o for o in single_octaves or []}
        for o in octaves:
            span = f"{o['low']:.0f}-{o['high']:.0f}" if np.isfinite(o["high"]) else f">= {o['low']:.0f}"
            extra = ""
            if default:
                extra = f" {single[o['low']]['scaled']:.2f} |" if o["low"] in single else " |"
            lines.append(f"| {span} | {o['cells']} | {_triple(o)} | {o['scaled']:.2f} |" + extra)
    lines += [
        "",
        "Re-run: `.venv/bin/python benchmarks/analytic_accuracy.py`; timings vary with the machine's load.",
        "",
    ]
    return "\n".join(lines)


def _count(x: float) -> str:
    return f"{x:.3g}" if x < 1000 else f"{x:,.0f}"


def _rays(samples: int) -> str:
    return f"{samples:.0e}".replace("e+0", "e")


def _triple(r) -> str:
    return f"{r['median']:.3f} / {r['p95']:.2f} / {r['max']:.2f}"


if __name__ == "__main__":
    main()
