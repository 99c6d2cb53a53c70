"""Diffraction and the per-cell uncertainty: what they cover, what they cost, how honest the band is.

1. Monaco (250 m, SRTM3, OSM buildings), depth 3, 5 m cells: outdoor coverage and solve seconds
   with and without first-order diffraction, at 1e6 and 1e7 rays (one lattice, so the cost is the
   solver's alone), and with the default lattices.
2. The uncertainty band against a 1e8-ray reference (diffraction on, one lattice), on Monaco and
   San Francisco: median, p95 and max |dB| over the cells covered in both, and the share of covered
   cells whose error lies within 1 and 2 sigma.
3. Monaco at 1000 m (dense; Sionna has a report of diffraction maps never finishing at 2 km):
   wall seconds and peak memory of one radio map with and without diffraction, each in its own
   process.

Writes its section of docs/speed-vs-error.md (after the marker line) and prints it.
Run: .venv/bin/python benchmarks/diffraction.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from speed_vs_error import MARKER, SCENES  # noqa: E402

REFERENCE_SAMPLES = int(float(os.environ.get("OWRT_BENCH_REFERENCE_SAMPLES", "1e8")))
CACHE = Path(os.environ.get("OWRT_BENCH_CACHE", tempfile.mkdtemp()))
SOLVE = dict(frequency_hz=3.5e9, cell_size_m=5.0, max_depth=3)


def loaded(scene_name: str, radius_m: float = 250.0):
    from owrt import rt
    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    spec = make_spec(**{**SCENES[scene_name]["spec"], "radius_m": radius_m})
    scene = rt.load_scene(compile_scene(spec, cache_dir=CACHE).path)
    rt.add_transmitter(scene, "tx", **SCENES[scene_name]["tx"])
    return scene


def solved(scene, **options):
    from owrt import radiomap, rt

    started = time.perf_counter()
    radio_map = rt.compute_radio_map(scene, **SOLVE, **options, line_of_sight="sampled")
    seconds = time.perf_counter() - started
    data = radiomap.raster(scene, radio_map)
    outdoor = ~data.layout.in_building.reshape(data.values_db.shape[1:])
    return data, seconds, float(np.isfinite(data.values_db[0][outdoor]).mean())


def coverage_rows() -> list[str]:
    from owrt import rt

    scene = loaded("Monaco")
    rows = []
    for samples in (10**6, 10**7):
        for lattices in (1, None):
            cells = {}
            for diffraction in (False, True):
                options = {"samples_per_tx": samples, "diffraction": diffraction}
                if lattices:
                    options["lattices"] = lattices
                _, seconds, covered = solved(scene, **options)
                cells[diffraction] = (seconds, covered)
            label = lattices or rt.LATTICES
            (s0, c0), (s1, c1) = cells[False], cells[True]
            rows.append(f"| {samples:.0e} | {label} | {c0:.1%} | {c1:.1%} | {s0:.1f} | {s1:.1f} | {s1 / s0:.1f} |")
            print(rows[-1], flush=True)
    return rows


def band_rows() -> list[str]:
    rows = []
    for name in SCENES:
        scene = loaded(name)
        reference, seconds, _ = solved(scene, samples_per_tx=REFERENCE_SAMPLES, lattices=1, seed=7)
        print(f"{name}: reference {REFERENCE_SAMPLES:.0e} rays in {seconds:.0f} s", flush=True)
        for samples in (10**6, 10**7):
            data, seconds, covered = solved(scene, samples_per_tx=samples, seed=1)
            value, sigma, truth = data.values_db[0], data.sigma_db[0], reference.values_db[0]
            both = np.isfinite(value) & np.isfinite(truth)
            error = np.abs(value[both] - truth[both])
            linear = np.abs(10 ** (value[both] / 10) - 10 ** (truth[both] / 10))
            sigma_linear = 10 ** (value[both] / 10) * sigma[both] * np.log(10) / 10
            within = [float(np.mean(linear <= k * sigma_linear)) for k in (1, 2)]
            rows.append(
                f"| {name} | {samples:.0e} | {seconds:.1f} | {covered:.1%} | {np.median(error):.2f} | "
                f"{np.percentile(error, 95):.2f} | {error.max():.1f} | {np.median(sigma[both]):.2f} | "
                f"{within[0]:.1%} | {within[1]:.1%} |"
            )
            print(rows[-1], flush=True)
    return rows


CHILD = """
import json, resource, sys, time
sys.path.insert(0, {benchmarks!r})
from diffraction import loaded, solved
from owrt import rt
rt.select_device("cpu")
scene = loaded("Monaco", 1000.0)
data, seconds, covered = solved(scene, samples_per_tx=10**7, diffraction={diffraction})
peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"seconds": seconds, "covered": covered, "peak_mib": peak_mib}}))
"""


def dense_rows() -> list[str]:
    rows = []
    for diffraction in (False, True):
        # compile once first (cached), so the child measures the radio map
        code = CHILD.format(benchmarks=str(ROOT / "benchmarks"), diffraction=diffraction)
        out = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            check=True,
            env={**os.environ, "OWRT_BENCH_CACHE": str(CACHE)},
        )
        result = json.loads(out.stdout.strip().splitlines()[-1])
        rows.append(
            f"| {'on' if diffraction else 'off'} | {result['seconds']:.1f} | {result['covered']:.1%} | "
            f"{result['peak_mib']:,.0f} |"
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    from owrt import rt

    rt.select_device("cpu")
    loaded("Monaco", 1000.0)  # compile the dense scene in this process: the children time the solve only
    lines = [
        MARKER,
        "",
        "## Diffraction and the uncertainty band",
        "",
        "Produced by `benchmarks/diffraction.py` (2 CPU cores, LLVM variant, all threads). Monaco and San "
        "Francisco as above, depth 3, 5 m cells, receivers 1.5 m up; covered = share of the cells outside "
        "buildings with a value.",
        "",
        "### Coverage and cost of first-order diffraction (Monaco, 250 m)",
        "",
        "| rays | lattices | covered, no diffraction | covered, diffraction | solve s, no diffraction | "
        "solve s, diffraction | cost ratio |",
        "|---|---|---|---|---|---|---|",
        *coverage_rows(),
        "",
        f"### The uncertainty band against a {REFERENCE_SAMPLES:.0e}-ray reference (diffraction on)",
        "",
        f"Default settings ({rt.LATTICES} lattices). Errors over the cells covered in both maps; `within` "
        "compares |map - reference| (linear) with the band's sigma.",
        "",
        "| scene | rays | solve s | covered | median abs dB | p95 abs dB | max abs dB | median sigma dB | "
        "within 1 sigma | within 2 sigma |",
        "|---|---|---|---|---|---|---|---|---|---|",
        *band_rows(),
        "",
        "### A dense 1000 m map (Monaco, 160,000 cells, 1e7 rays, default lattices)",
        "",
        "| diffraction | solve s | covered | peak MiB (whole process) |",
        "|---|---|---|---|",
        *dense_rows(),
        "",
    ]
    path = ROOT / "docs" / "speed-vs-error.md"
    text = path.read_text()
    head = text.split(MARKER)[0].rstrip("\n")
    path.write_text(head + "\n\n" + "\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
