#!/usr/bin/env bash
# Set up owrt on a fresh Debian machine; safe to run again (it skips what is done).
#  - Mitsuba's LLVM backend needs libLLVM 19 (Debian's libllvm15 aborts with "Cannot select: fminimum");
#    the tests also read GeoTIFFs back with Debian's GDAL command-line tools (gdal-bin) and start a
#    real redis-server for the service's shared queue; benchmarks/service.py drives the service with wrk;
#    npm fetches the map page's MapLibre GL JS and the page's tests drive Debian's chromium.
#  - A virtual environment in .venv with owrt[rt,service] (sionna-rt 2.2, FastAPI, redis) and the test group.
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
ls /usr/lib/*/libLLVM.so.19* >/dev/null 2>&1 || missing+=(libllvm19)
command -v gdalinfo >/dev/null 2>&1 || missing+=(gdal-bin)  # an independent GDAL that the tests read GeoTIFFs with
command -v redis-server >/dev/null 2>&1 || missing+=(redis-server)  # the service's shared-queue test starts one
command -v wrk >/dev/null 2>&1 || missing+=(wrk)  # benchmarks/service.py's load generator (C: not the GIL's latency)
command -v npm >/dev/null 2>&1 || missing+=(npm)  # fetches the map page's libraries (MapLibre GL JS) from the npm registry
command -v chromium >/dev/null 2>&1 || missing+=(chromium)  # the map page's tests drive Debian's headless Chromium
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]} (Debian packages)" >&2
  sudo=""; [ "$(id -u)" = 0 ] || sudo="sudo"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${missing[@]}" >/dev/null
fi

bash scripts/build_page.sh  # the map page's libraries (npm), into service/static/vendor

[ -x .venv/bin/python ] || python3 -m venv .venv
stamp=$(sha256sum pyproject.toml | cut -c1-16)
if [ "$(cat .venv/.owrt-setup 2>/dev/null)" != "$stamp" ]; then
  echo "setup: installing owrt[rt,service] and the test group into .venv" >&2
  .venv/bin/python -m pip install -q --upgrade "pip>=25.1"
  .venv/bin/python -m pip install -q -e ".[rt,service]" --group test
  echo "$stamp" > .venv/.owrt-setup
fi
