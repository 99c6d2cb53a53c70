"""Service latency and throughput: submit (idempotent), status and cached-artifact requests.

Starts `owrt serve` with one worker on 127.0.0.1, compiles the Monaco scene and one radio map,
then drives the three request kinds with 1, 10 and 50 concurrent clients. Prints a table and
writes docs/benchmarks/service.md. Run: .venv/bin/python benchmarks/service.py
"""

from __future__ import annotations

import json
import platform
import re
import shutil
import subprocess
import sys
import tempfile

from engine import ROOT, serve

SCENE = {
    "latitude": 43.7360,
    "longitude": 7.4190,
    "radius_m": 250.0,
    "buildings": "monaco/monaco-latest.osm.pbf",
    "terrain_source": "monaco/N43E007.hgt.zip",
    "terrain_resolution_m": 2.0,
}
DURATION_S = 5
RUNS = 3
# clients as (label, pace): as fast as each answer allows, and 50 clients offering about 1,000 requests/s in all
LEVELS = (("1", None), ("10", None), ("50", None), ("50, ~1,000 req/s offered", 45.0))
# (requests/s at least, p99 ms at most): the rate as fast as the server goes, the latency at the rate asked for
TARGETS = {
    ("status", "50"): (1_000, None),
    ("status", "50, ~1,000 req/s offered"): (None, 100),
    ("cached GeoTIFF", "50, ~1,000 req/s offered"): (None, 150),
}
UNITS_MS = {"us": 1e-3, "ms": 1.0, "s": 1000.0}


def measure(method: str, url: str, concurrency: int, body: dict | None = None, pace_ms: float | None = None) -> dict:
    """p50, p99 and throughput of ``concurrency`` keep-alive connections for DURATION_S, driven by
    wrk (C, two threads): a Python load generator would measure its own GIL, not the server. With
    ``pace_ms`` each connection waits that long between requests (an offered rate, not saturation)."""
    wrk = shutil.which("wrk")
    if wrk is None:
        sys.exit("benchmarks/service.py needs wrk: apt-get install wrk")
    with tempfile.NamedTemporaryFile("w", suffix=".lua") as script:
        script.write(f"wrk.method = {json.dumps(method)}\n")
        if body is not None:
            script.write(
                f"wrk.body = {json.dumps(json.dumps(body))}\nwrk.headers['Content-Type'] = 'application/json'\n"
            )
        script.write(
            "function response(status) if status >= 300 then io.stderr:write('status ' .. status .. '\\n') end end\n"
        )
        if pace_ms is not None:
            script.write(f"function delay() return {pace_ms:g} end\n")
        script.flush()
        done = subprocess.run(
            [
                wrk,
                "-t",
                str(min(2, concurrency)),
                "-c",
                str(concurrency),
                "-d",
                f"{DURATION_S}s",
                "--latency",
                "-s",
                script.name,
                url,
            ],
            capture_output=True,
            text=True,
            check=True,
        )
    if "status" in done.stderr:
        raise SystemExit(f"{method} {url}: answers other than 2xx: {done.stderr[:200]}")
    latency = dict(re.findall(r"^\s+(50|99)%\s+([\d.]+(?:us|ms|s))$", done.stdout, re.M))

    def ms(text: str) -> float:
        number, unit = re.fullmatch(r"([\d.]+)(us|ms|s)", text).groups()
        return float(number) * UNITS_MS[unit]

    throughput = float(re.search(r"Requests/sec:\s+([\d.]+)", done.stdout).group(1))
    return {"p50_ms": ms(latency["50"]), "p99_ms": ms(latency["99"]), "throughput": throughput}


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from owrt.client import Client

    with serve(1) as (url, _):
        client = Client(url)
        scene = client.scene(**SCENE)
        radio = client.radiomap(
            scene_id=scene["id"],
            frequency_hz=3.5e9,
            cell_size_m=10.0,
            samples_per_tx=100_000,
            transmitters=[{"latitude": 43.7365, "longitude": 7.42, "height_agl": 20.0}],
        )
        kinds = {
            "submit (known scene)": ("POST", f"{url}/scenes", SCENE),
            "status": ("GET", f"{url}/scenes/{scene['id']}", None),
            "cached GeoTIFF": ("GET", f"{url}{radio['links']['geotiff']}", None),
        }
        rows = []
        for name, (method, target, body) in kinds.items():
            for clients, pace_ms in LEVELS:
                runs = sorted(
                    (measure(method, target, int(clients.split(",")[0]), body, pace_ms) for _ in range(RUNS)),
                    key=lambda r: r["p99_ms"],
                )
                result = runs[RUNS // 2]  # the run with the median p99
                p99_range = f"{runs[0]['p99_ms']:.1f}-{runs[-1]['p99_ms']:.1f}"
                rows.append((name, clients, result, p99_range))
                print(
                    f"{name:22s} {clients:>22s}: p50 {result['p50_ms']:7.1f} ms, p99 {result['p99_ms']:7.1f} ms "
                    f"({p99_range}), {result['throughput']:7.1f} req/s",
                    flush=True,
                )
    verdicts = []
    for (name, clients), (min_rate, max_p99_ms) in TARGETS.items():
        [result] = [r for n, c, r, _ in rows if (n, c) == (name, clients)]
        met = (min_rate is None or result["throughput"] >= min_rate) and (
            max_p99_ms is None or result["p99_ms"] <= max_p99_ms
        )
        wanted = f">= {min_rate:,} req/s" if min_rate else f"p99 <= {max_p99_ms} ms"
        verdicts.append(
            f"- {name}, clients {clients}: {wanted}: {'met' if met else 'NOT met'} "
            f"({result['throughput']:,.0f} req/s, p99 {result['p99_ms']:.1f} ms)"
        )
    print("\n".join(verdicts))
    lines = [
        "# Service benchmark",
        "",
        f"`benchmarks/service.py` on {platform.machine()}, 2 cores, Python {platform.python_version()}: `owrt serve` "
        f"(one uvicorn process, one worker, SQLite job store) on 127.0.0.1; each row is wrk with that many keep-alive "
        f"connections for {DURATION_S} s, on the same machine as the server, {RUNS} times: the run with the median p99 "
        "is shown, with the range of p99 over the runs.",
        "",
        "| request | clients | p50 ms | p99 ms | p99 range ms | requests/s |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {n} | {c} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {span} | {r['throughput']:.0f} |"
        for n, c, r, span in rows
    ]
    lines += ["", "Targets:", "", *verdicts]
    out = ROOT / "docs" / "benchmarks" / "service.md"
    out.write_text("\n".join(lines) + "\n")
    print(out)


if __name__ == "__main__":
    main()
