"""Whole-process compile time, peak memory and triangles by class on every place in ../shared/data.

Run: .venv/bin/python benchmarks/compile.py [--places monaco andorra] [--radii 250 1000]
Each run is a fresh `owrt scene compile` process into a fresh cache directory, timed from start
to exit (Python start-up and imports included): the median of 5 runs at 250 m and of 3 above.
Peak memory is the process's maximum resident set. Writes docs/benchmarks/compile.md and
docs/benchmarks/compile.png (time against area).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("OWRT_TEST_DATA", ROOT.parent / "shared" / "data"))
OWRT = ROOT / ".venv" / "bin" / "owrt"
PLACES = {  # name -> (latitude, longitude, CLI source arguments)
    "monaco": (
        43.7360,
        7.4190,
        ["--buildings", "monaco/monaco-latest.osm.pbf", "--terrain-source", "monaco/N43E007.hgt.zip"],
    ),
    "piedmont": (
        37.8226,
        -122.2300,
        ["--buildings", "sf/piedmont_buildings.osm.pbf", "--terrain-source", "sf/N37W123_sfbay_srtm1_crop.tif"],
    ),
    "andorra": (
        42.5340,
        1.5800,
        ["--buildings", "andorra/andorra.osm.pbf", "--terrain-source", "andorra/N42E001.hgt.zip"],
    ),
    "sf-parnassus": (
        37.76375,
        -122.46305,
        [
            "--buildings",
            "sf/overpass_sf_parnassus_buildings.json.gz",
            "--terrain-source",
            "sf/N37W123_sfbay_srtm1_crop.tif",
        ],
    ),
    "grand-canyon": (
        36.10,
        -112.24,
        ["--buildings", "none", "--surfaces", "none", "--terrain-source", "grandcanyon/terrarium_11_385_803.png"],
    ),
}
RADII_M = (250.0, 1000.0, 2000.0)
STAGE_LINE = re.compile(r"^\[\s*([\d.]+) s\] (\w+):")


def compile_once(place: str, radius_m: float) -> dict:
    """One `owrt scene compile` process: wall seconds, peak RSS MiB, stage seconds, triangles by object."""
    latitude, longitude, sources = PLACES[place]
    sources = [a if a.startswith("--") or a == "none" else str(DATA / a) for a in sources]
    with tempfile.TemporaryDirectory() as cache:
        command = [
            str(OWRT),
            "scene",
            "compile",
            "--lat",
            str(latitude),
            "--lon",
            str(longitude),
            "--radius",
            str(radius_m),
            *sources,
            "--output",
            cache,
        ]
        with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
            started = time.perf_counter()
            process = subprocess.Popen(command, stdout=out, stderr=err, text=True)
            _, status, usage = os.wait4(process.pid, 0)  # this child's own peak resident set
            wall_s = time.perf_counter() - started
            out.seek(0)
            err.seek(0)
            stdout, stderr = out.read(), err.read()
        if os.waitstatus_to_exitcode(status):
            raise RuntimeError(f"{place} {radius_m:g} m failed: {stderr[-2000:]}")
        info = json.loads((Path(stdout.strip()) / "scene_info.json").read_text())
    marks = [(float(m.group(1)), m.group(2)) for m in map(STAGE_LINE.match, stderr.splitlines()) if m]
    stages: dict[str, float] = {}
    for (t0, name), (t1, _) in zip(marks, marks[1:]):
        if name != "download":
            stages[name] = stages.get(name, 0.0) + t1 - t0
    return {
        "wall_s": wall_s,
        "stages_s": stages,
        "triangles": {k: v["triangles"] for k, v in info["objects"].items()},
        "peak_rss_mib": usage.ru_maxrss / 1024,
    }


def measure(place: str, radius_m: float, repeat: int) -> dict:
    """Median wall time of ``repeat`` runs, the largest peak memory, the stages of the median run."""
    runs = sorted((compile_once(place, radius_m) for _ in range(repeat)), key=lambda r: r["wall_s"])
    middle = runs[len(runs) // 2]
    return {
        "place": place,
        "radius_m": radius_m,
        "runs": repeat,
        "wall_s": [r["wall_s"] for r in runs],
        "median_s": statistics.median(r["wall_s"] for r in runs),
        "peak_rss_mib": max(r["peak_rss_mib"] for r in runs),
        "stages_s": middle["stages_s"],
        "triangles": middle["triangles"],
    }


def report(results: list[dict]) -> str:
    """The Markdown page."""
    lines = [
        "# Compile benchmark: every place in ../shared/data",
        "",
        f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}. Produced by "
        "`benchmarks/compile.py`: each run is a fresh `owrt scene compile` process (start-up and imports included) "
        "into an empty cache; median of 5 runs at 250 m and of 3 above (min-max in brackets); peak memory is the "
        "largest maximum resident set of those processes. Default settings: 1 m terrain grid (coarser where the square "
        "would pass 4 million cells: 2 m at 2000 m, 5 m at 5000 m), error-bounded ground at 0.05 m.",
        "",
        "![compile time against area](compile.png)",
        "",
        "| place | radius m | wall s | peak MiB | sources | terrain | buildings | ground | write | ground triangles "
        "(ground / vegetation / pavement / water) | building triangles |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        s, t = r["stages_s"], r["triangles"]
        classes = " / ".join(f"{t.get(f'terrain-{c}', 0):,}" for c in ("ground", "vegetation", "pavement", "water"))
        building = sum(v for k, v in t.items() if k.startswith("buildings-"))
        lines.append(
            f"| {r['place']} | {r['radius_m']:g} | {r['median_s']:.2f} ({min(r['wall_s']):.2f}-{max(r['wall_s']):.2f}) "
            f"| {r['peak_rss_mib']:.0f} | "
            + " | ".join(f"{s.get(k, 0):.2f}" for k in ("sources", "terrain", "buildings", "ground", "write"))
            + f" | {classes} | {building:,} |"
        )
    return "\n".join(lines) + "\n"


def plot(results: list[dict], path: Path) -> None:
    """Wall time against the square's area, one line per place."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(figsize=(7, 4.5))
    for place in dict.fromkeys(r["place"] for r in results):
        rows = [r for r in results if r["place"] == place]
        area = [(2 * r["radius_m"] / 1000) ** 2 for r in rows]
        axes.plot(area, [r["median_s"] for r in rows], marker="o", label=place)
    axes.set_xscale("log")
    axes.set_yscale("log")
    axes.set_xlabel("square area, km² (radius 250 m ... 5000 m)")
    axes.set_ylabel("whole-process wall time, s (median)")
    axes.set_title("owrt scene compile on this machine")
    axes.grid(True, which="both", alpha=0.3)
    axes.legend()
    figure.tight_layout()
    figure.savefig(path, dpi=120)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--places", nargs="+", default=list(PLACES), choices=list(PLACES))
    parser.add_argument("--radii", nargs="+", type=float, default=list(RADII_M))
    parser.add_argument(
        "--monaco-max",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="also compile Monaco at the 5000 m maximum (one run)",
    )
    args = parser.parse_args()
    results = []
    for place in args.places:
        for radius_m in args.radii:
            results.append(measure(place, radius_m, 5 if radius_m <= 250 else 3))
            r = results[-1]
            print(
                f"{place:14s} {radius_m:6g} m  {r['median_s']:7.2f} s  {r['peak_rss_mib']:6.0f} MiB  {r['stages_s']}",
                flush=True,
            )
    if args.monaco_max and "monaco" in args.places:
        results.append(measure("monaco", 5000.0, 1))
        print(
            f"monaco           5000 m  {results[-1]['median_s']:7.2f} s  {results[-1]['peak_rss_mib']:6.0f} MiB",
            flush=True,
        )
    out = ROOT / "docs" / "benchmarks"
    out.mkdir(parents=True, exist_ok=True)
    (out / "compile.md").write_text(report(results))
    (out / "compile.json").write_text(json.dumps(results, indent=1))
    plot(results, out / "compile.png")
    print(report(results))


if __name__ == "__main__":
    main()
