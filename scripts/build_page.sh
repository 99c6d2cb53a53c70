#!/usr/bin/env bash
# The map page's libraries (MapLibre GL JS), pinned by web/package-lock.json, copied into the package's
# static files: the service serves them itself, so the page loads nothing from the internet.
# Needs npm and the npm registry; skips what is done. Run from the source directory.
set -euo pipefail
vendor=service/static/vendor
lock=$(sha256sum web/package-lock.json | cut -c1-16)
[ "$(cat $vendor/.stamp 2>/dev/null)" = "$lock" ] && exit 0
echo "build_page: installing the map page's libraries (npm ci in web/)" >&2
npm ci --prefix web --no-audit --no-fund --loglevel=error
rm -rf $vendor.tmp && mkdir -p $vendor.tmp
dist=web/node_modules/maplibre-gl/dist
cp $dist/maplibre-gl.mjs $dist/maplibre-gl-worker.mjs $dist/maplibre-gl.css web/node_modules/maplibre-gl/LICENSE.txt $vendor.tmp/
echo "$lock" > $vendor.tmp/.stamp
rm -rf $vendor && mv $vendor.tmp $vendor
