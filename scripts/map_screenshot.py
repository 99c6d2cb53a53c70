"""A screenshot of the map page on a real run: Monaco, terrain and buildings in 3D, a radio map with its legend.

Starts ``owrt serve`` (one worker) on a temporary data directory, compiles La Condamine from
../shared/data, computes an RSS map of one 3GPP sector with diffraction, opens the page in Debian's headless Chromium
and writes docs/map-monaco.png. Run: ``.venv/bin/python scripts/map_screenshot.py``.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
# headless, software WebGL (SwiftShader), and none of Chromium's own calls home (this machine has no internet)
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
MONACO = {
    "latitude": 43.7360,
    "longitude": 7.4190,
    "radius_m": 250.0,
    "buildings": "monaco/monaco-latest.osm.pbf",
    "terrain_source": "monaco/N43E007.hgt.zip",
}
SITE = {
    "latitude": 43.7365,
    "longitude": 7.4195,
    "height_agl": 25.0,
    "power_dbm": 40.0,
    "pattern": "tr38901",
    "azimuth_deg": 200.0,
    "downtilt_deg": 6.0,
}


def launch_chromium(playwright):
    """Debian's Chromium, headless, through Playwright (which downloads no browser of its own here)."""
    if not Path(CHROMIUM).exists():
        raise SystemExit(f"{CHROMIUM} is missing: scripts/setup.sh installs Debian's chromium")
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def main() -> int:
    from owrt.client import Client

    data = Path(os.environ.get("OWRT_TEST_DATA", ROOT.parent / "shared" / "data"))
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    with tempfile.TemporaryDirectory() as work:
        serve = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "owrt.cli",
                "serve",
                "--port",
                str(port),
                "--data-dir",
                work,
                "--source-dir",
                str(data),
            ],
            cwd=ROOT,
        )
        url = f"http://127.0.0.1:{port}"
        try:
            with Client(url) as client:
                for _ in range(300):
                    try:
                        if client.http.get("/readyz").status_code == 200:
                            break
                    except Exception:
                        pass
                    time.sleep(0.2)
                print("compiling Monaco 250 m ...", file=sys.stderr)
                scene = client.scene(**MONACO)
                print("solving the radio map (2e6 rays, diffraction) ...", file=sys.stderr)
                radio = client.radiomap(
                    scene_id=scene["id"],
                    transmitters=[SITE],
                    frequency_hz=3.5e9,
                    cell_size_m=2.5,
                    samples_per_tx=2 * 10**6,
                    metric="rss",
                    diffraction=True,
                )
                shoot(client, url, radio)
            print(f"wrote {ROOT / 'docs' / 'map-monaco.png'}", file=sys.stderr)
        finally:
            serve.terminate()
            serve.wait(timeout=30)
    return 0


def shoot(client, url: str, radio: dict) -> None:
    """The page on ``radio``, tilted, terrain on, the pointer on a street near the site: docs/map-monaco.png."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        page = browser.new_page(viewport={"width": 1400, "height": 860})
        page.goto(f"{url}/#radiomap={radio['id']}")
        page.wait_for_function(f"window.owrt && window.owrt.ready === '{radio['id']}'", timeout=120_000)
        page.locator("#show-terrain").check()
        page.evaluate(
            "window.owrt.ready = null; window.owrt.map.once('idle', () => { window.owrt.ready = 'shot'; });"
            "window.owrt.map.jumpTo({pitch: 55, bearing: -25, zoom: window.owrt.map.getZoom() + 0.3})"
        )
        page.wait_for_function("window.owrt.ready === 'shot'", timeout=120_000)
        near = ((SITE["longitude"] + k * 1e-4, SITE["latitude"] - k * 1e-4) for k in range(1, 30))
        point = next(
            p
            for p in near
            if client.http.get(f"/radiomaps/{radio['id']}/value", params={"longitude": p[0], "latitude": p[1]}).json()[
                "value"
            ]
            is not None
        )
        box = page.locator("#map").bounding_box()
        pixel = page.evaluate("p => window.owrt.map.project(p)", list(point))
        page.mouse.move(box["x"] + pixel["x"], box["y"] + pixel["y"])
        page.wait_for_function("!document.getElementById('readout').hidden", timeout=30_000)
        page.screenshot(path=str(ROOT / "docs" / "map-monaco.png"))
        browser.close()


if __name__ == "__main__":
    sys.exit(main())
