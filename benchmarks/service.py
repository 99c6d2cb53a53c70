"""Service latency and throughput: submit (idempotent), status and cached-artifact requests.

Starts `owrt serve` with one worker on 127.0.0.1, compiles the Monaco scene and one radio map,
then drives the three request kinds with 1, 10 and 50 concurrent clients. Prints a table and
writes docs/benchmarks/service.md. Run: .venv/bin/python benchmarks/service.py
"""

from __future__ import annotations

import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
SCENE = {"latitude": 43.7360, "longitude": 7.4190, "radius_m": 250.0, "buildings": "monaco/monaco-latest.osm.pbf",
         "terrain_source": "monaco/N43E007.hgt.zip", "terrain_resolution_m": 2.0}
REQUESTS_PER_LEVEL = 400


def measure(method: str, url: str, concurrency: int, body: dict | None = None) -> dict:
    """Latencies of REQUESTS_PER_LEVEL requests spread over ``concurrency`` clients."""
    latencies: list[float] = []
    lock = threading.Lock()
    per_client = REQUESTS_PER_LEVEL // concurrency

    def client() -> None:
        with httpx.Client(timeout=60) as http:
            for _ in range(per_client):
                started = time.perf_counter()
                response = http.request(method, url, json=body)
                response.read()
                elapsed = time.perf_counter() - started
                assert response.status_code == 200, response.text
                with lock:
                    latencies.append(elapsed)

    threads = [threading.Thread(target=client) for _ in range(concurrency)]
    started = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    wall = time.perf_counter() - started
    latencies.sort()
    return {"p50_ms": 1000 * statistics.median(latencies), "p99_ms": 1000 * latencies[int(0.99 * (len(latencies) - 1))],
            "throughput": len(latencies) / wall}


def main() -> None:
    sys.path.insert(0, str(ROOT))
    from owrt.client import Client

    with tempfile.TemporaryDirectory() as data_dir, socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()
        server = subprocess.Popen([sys.executable, "-m", "owrt.cli", "serve", "--port", str(port), "--data-dir", data_dir,
                                   "--source-dir", str(DATA), "--device", "cpu"], cwd=ROOT)
        url = f"http://127.0.0.1:{port}"
        try:
            for _ in range(300):
                try:
                    if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.2)
            client = Client(url)
            scene = client.scene(**SCENE)
            radio = client.radiomap(scene_id=scene["id"], frequency_hz=3.5e9, cell_size=10.0, samples_per_tx=100_000,
                                    transmitters=[{"latitude": 43.7365, "longitude": 7.42, "height_agl": 20.0}])
            kinds = {
                "submit (known scene)": ("POST", f"{url}/scenes", SCENE),
                "status": ("GET", f"{url}/scenes/{scene['id']}", None),
                "cached GeoTIFF": ("GET", f"{url}{radio['links']['geotiff']}", None),
            }
            rows = []
            for name, (method, target, body) in kinds.items():
                for concurrency in (1, 10, 50):
                    result = measure(method, target, concurrency, body)
                    rows.append((name, concurrency, result))
                    print(f"{name:22s} {concurrency:3d} clients: p50 {result['p50_ms']:7.1f} ms, "
                          f"p99 {result['p99_ms']:7.1f} ms, {result['throughput']:7.1f} req/s", flush=True)
        finally:
            server.terminate()
            server.wait(timeout=30)
    lines = [
        "# Service benchmark", "",
        f"`benchmarks/service.py` on {platform.machine()}, 2 cores, Python {platform.python_version()}: `owrt serve` "
        f"(one uvicorn process, one worker, SQLite queue) on 127.0.0.1; {REQUESTS_PER_LEVEL} requests per row, "
        "clients are threads with their own httpx connection, in the same machine as the server.", "",
        "| request | clients | p50 ms | p99 ms | requests/s |", "|---|---|---|---|---|",
    ]
    lines += [f"| {n} | {c} | {r['p50_ms']:.1f} | {r['p99_ms']:.1f} | {r['throughput']:.0f} |" for n, c, r in rows]
    out = ROOT / "docs" / "benchmarks" / "service.md"
    out.write_text("\n".join(lines) + "\n")
    print(out)


if __name__ == "__main__":
    main()
