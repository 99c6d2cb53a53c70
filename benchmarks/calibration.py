"""How well owrt calibrate recovers a known error, over noise draws: the synthetic drive test of
tests/integration/test_calibration.py (a tr38901 sector 30 m up on Monaco in a 1 km scene, 43 dBm,
azimuth 200, downtilt 4; a route of 2,000 points 300 m south of it, across its main lobe and its
side; the "measurements" the PathSolver's own RSS where it is at least -120 dBm).

Cases, each over NOISE_SEEDS draws of the noise:
- perturbed: the sector turned 15 degrees, +6 dB, 8 dB lognormal noise (the issue's case);
- noise only: 8 dB of noise, nothing else;
- every core: the perturbed case with the truth and the calibration solved on every core (the
  others on one thread, as the test): the PathSolver's weakest paths then vary between the solves.
Per case: the fitted offset, azimuth and downtilt errors, the terms kept, the held-out RMSE
before and after, and the wall time of a calibration. Writes docs/benchmarks/calibration.md.
Run: .venv/bin/python benchmarks/calibration.py
"""

from __future__ import annotations

import csv
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from owrt import calibration, comparison, points, rt  # noqa: E402
from owrt.compile import compile_scene  # noqa: E402
from owrt.frame import SceneFrame  # noqa: E402
from owrt.radio import make_request  # noqa: E402
from owrt.spec import make_spec  # noqa: E402

DATA = ROOT.parent / "shared" / "data"
CACHE = Path(os.environ.get("OWRT_BENCH_CACHE", tempfile.mkdtemp()))
WORK = Path(tempfile.mkdtemp())
CENTRE = (43.7360, 7.4190)
SECTOR = {"name": "s1", "latitude": CENTRE[0], "longitude": CENTRE[1], "height_agl": 30.0, "power_dbm": 43.0,
          "azimuth_deg": 200.0, "downtilt_deg": 4.0}  # fmt: skip
SOLVER = {"frequency_hz": 3.5e9, "pattern": "tr38901", "max_depth": 2, "samples_per_tx": 10**5}
NOISE_SEEDS = 8
CASES = (  # (name, azimuth error deg, offset dB, noise dB, threads: None every core)
    ("perturbed", 15.0, 6.0, 8.0, 1), ("noise only", 0.0, 0.0, 8.0, 1), ("every core", 15.0, 6.0, 8.0, None),
)  # fmt: skip


def route() -> tuple:
    frame = SceneFrame(*CENTRE, 0.0, 1000.0)
    ends = [[float(v) for v in frame.to_geographic(east, -300.0)[:2]] for east in (-900.0, 900.0)]
    path = WORK / "route.geojson"
    path.write_text(json.dumps({"type": "LineString", "coordinates": ends}))
    given, _ = points.read_route(path, 0.9)
    return points.make_points(given[:2000])


def measurements(rows: list[dict], offset_db: float, noise_db: float, seed: int) -> comparison.Measurements:
    recorded = [r for r in rows if r["rss_dbm"] is not None and r["rss_dbm"] >= -120.0]
    noise = np.random.default_rng(seed).normal(0.0, noise_db, len(recorded))
    path = WORK / f"drive-{seed}.csv"
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["name", "latitude", "longitude", "rss_dbm"])
        for row, error in zip(recorded, noise):
            writer.writerow([row["point"], row["latitude"], row["longitude"], row["rss_dbm"] + offset_db + error])
    return comparison.read_measurements(path)


def main() -> None:
    options = {"buildings": (str(DATA / "monaco/monaco-latest.osm.pbf"),),
               "terrain_source": (str(DATA / "monaco/N43E007.hgt.zip"),)}  # fmt: skip
    scene = compile_scene(make_spec(*CENTRE, 1000.0, **options), cache_dir=CACHE / "scenes").path
    made = route()
    request = make_request([SECTOR], **SOLVER)
    results = []
    for name, azimuth_error, offset_db, noise_db, threads in CASES:
        rt.set_threads(threads)
        truth, _ = points.solve(make_request([{**SECTOR, "azimuth_deg": 200.0 + azimuth_error}], **SOLVER), scene, made)
        for seed in range(NOISE_SEEDS):
            measured = measurements(truth, offset_db, noise_db, seed)
            start = time.perf_counter()
            result = calibration.calibrate(request, scene, measured)
            seconds = time.perf_counter() - start
            fitted, held_out = result["transmitters"]["s1"], result["held_out"]
            results.append({
                "case": name, "seed": seed, "measurements": len(measured.names), "seconds": seconds,
                "offset_error_db": fitted["offset_db"] - offset_db,
                "azimuth_error_deg": fitted["azimuth_error_deg"] - azimuth_error,
                "downtilt_error_deg": fitted["downtilt_error_deg"], "terms": "+".join(fitted["terms"]),
                "before_db": held_out["before"]["rmse_db"], "after_db": held_out["after"]["rmse_db"],
            })  # fmt: skip
            print(results[-1], flush=True)
    rt.set_threads(None)
    write(results)


def write(results: list[dict]) -> None:
    lines = [
        "# Calibration on a synthetic drive test",
        "",
        f"`benchmarks/calibration.py` on {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"CPU (Mitsuba LLVM); {NOISE_SEEDS} noise draws per case. A tr38901 sector 30 m up on Monaco (1 km scene),",
        "2,000 route points 300 m south of it (those at -120 dBm or more are measured), PathSolver depth 2, 1e5 rays.",
        "The fit sees one colour of a 200 m checkerboard and is scored on the other.",
        "",
        "| case | measured | offset error dB (median / max abs) | azimuth error deg | downtilt fitted deg | "
        "terms kept | held-out RMSE before -> after dB (median; max after) | s per calibration |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, *_ in CASES:
        mine = [r for r in results if r["case"] == name]

        def spread(key: str, mine=mine) -> str:
            values = np.abs([r[key] for r in mine])
            return f"{np.median(values):.2f} / {values.max():.2f}"

        terms = sorted({r["terms"] for r in mine})
        lines.append(
            f"| {name} | {mine[0]['measurements']} | {spread('offset_error_db')} | {spread('azimuth_error_deg')} | "
            f"{spread('downtilt_error_deg')} | {', '.join(terms)} | "
            f"{np.median([r['before_db'] for r in mine]):.2f} -> {np.median([r['after_db'] for r in mine]):.2f}; "
            f"{max(r['after_db'] for r in mine):.2f} | {np.median([r['seconds'] for r in mine]):.1f} |"
        )
    lines += [
        "",
        "Reading it: the offset's error is the mean of the noise over the fitted half (about 550 measurements of",
        "8 dB: a standard error of 0.34 dB), so the noise-only case moves the offset by that much; the azimuth and the",
        "downtilt are kept only where the Bayesian information criterion finds them (the noise-only case keeps",
        "neither). With every core the truth and the calibration's isotropic solve reach some weak points by other",
        "paths, and those points alone lift the held-out RMSE by up to 2 dB in some draws: on every core the",
        "PathSolver's weak paths vary from run to run that much; --reproducible (one thread) makes them repeat.",
    ]
    lines += ["", "Each draw:", "", "| case | seed | offset error dB | azimuth error deg | downtilt deg | terms | "
              "held-out before / after dB |", "|---|---|---|---|---|---|---|"]  # fmt: skip
    lines += [
        f"| {r['case']} | {r['seed']} | {r['offset_error_db']:+.2f} | {r['azimuth_error_deg']:+.1f} | "
        f"{r['downtilt_error_deg']:+.1f} | {r['terms']} | {r['before_db']:.2f} / {r['after_db']:.2f} |"
        for r in results
    ]
    text = "\n".join(lines) + "\n"
    (ROOT / "docs" / "benchmarks" / "calibration.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
