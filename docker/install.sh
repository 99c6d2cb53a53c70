#!/usr/bin/env bash
# Install owrt for a runtime image into PREFIX (default /opt/owrt): Debian's libllvm19 (Dr.Jit's CPU
# backend; libllvm15 aborts) and a virtual environment with owrt[rt,service], installed from the
# sources (not editable) with the map page's libraries, without the test tools, sudo, GDAL's programs,
# redis-server or npm.
# Run from the source directory as root.
set -euo pipefail
prefix=${1:-/opt/owrt}
apt-get update -qq
DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends libllvm19 npm >/dev/null
bash scripts/build_page.sh  # the map page's libraries; npm leaves the image again below
DEBIAN_FRONTEND=noninteractive apt-get purge -y -qq --auto-remove npm >/dev/null
rm -rf /var/lib/apt/lists/* web/node_modules
python3 -m venv "$prefix/venv"
"$prefix/venv/bin/python" -m pip install -q --no-cache-dir --upgrade "pip>=25.1"
"$prefix/venv/bin/python" -m pip install -q --no-cache-dir ".[rt,service]"
