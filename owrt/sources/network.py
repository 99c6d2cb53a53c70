"""Network sources: Overture Maps (object storage or a mirror), OpenStreetMap via Overpass, terrarium tiles.

Each has a configurable root or URL (:class:`NetworkSources`) and goes through one
:class:`~owrt.sources.http.Fetcher` (except Overture's GeoParquet, which pyarrow reads with
row-group pushdown on the ``bbox`` column from a local directory or ``s3://``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
from typing import TYPE_CHECKING

from owrt.errors import InvalidSpecError, SourceDataError, SourceUnavailableError
from owrt.sources import SourceResult
from owrt.sources.dem import EARTH_RADIUS_M, Dem, decode_terrarium, terrarium_dem, terrarium_tiles
from owrt.sources.osm import parse_overpass, read_osm_input

if TYPE_CHECKING:
    from owrt.sources.http import Fetcher

log = logging.getLogger(__name__)
OVERTURE_TYPES = {
    "buildings": (("buildings", "building"), ("buildings", "building_part")),
    "surfaces": (("base", "water"), ("base", "land_cover"), ("base", "land_use"), ("transportation", "segment")),
}
OVERPASS_FILTERS = (
    'nwr["building"]',
    'nwr["building:part"]',
    'way["highway"]',
    'way["natural"="coastline"]',
    'nwr["natural"~"^(water|bay|wood|scrub|grassland|heath|wetland)$"]',
    'nwr["landuse"]',
    'nwr["leisure"~"^(park|garden|golf_course|nature_reserve|dog_park)$"]',
    'nwr["waterway"~"^(riverbank|dock)$"]',
    'nwr["amenity"~"^(parking|marketplace)$"]',
    'nwr["place"="square"]',
    'nwr["area:highway"]',
    'nwr["man_made"="pier"]',
)


@dataclasses.dataclass(frozen=True)
class NetworkSources:
    """Where the ``"auto"`` sources come from; every root or URL can point at a mirror.

    ``overture_release`` pins a release; when None it is resolved once from the STAC catalogue
    at ``overture_stac_url``. The release, never "latest", goes into the cache key.
    Terrarium zoom: the coarsest level whose pixels are no larger than the terrain resolution,
    but no finer than the ``terrain_source_resolution_m`` of the data behind the tiles and no
    deeper than ``terrain_tiles_max_zoom``.
    """

    overture_root: str = "s3://overturemaps-us-west-2?anonymous=true&region=us-west-2"
    overture_release: str | None = None
    overture_stac_url: str = "https://stac.overturemaps.org/catalog.json"
    overpass_url: str = "https://overpass-api.de/api/interpreter"
    overpass_timeout_s: int = 120
    terrain_tiles_url: str = "https://s3.amazonaws.com/elevation-tiles-prod/terrarium/{z}/{x}/{y}.png"
    terrain_tiles_max_zoom: int = 15
    terrain_source_resolution_m: float = 30.0
    http_cache_dir: str | None = None
    offline: bool = False
    http_retries: int = 4
    http_backoff_s: float = 0.5
    http_max_concurrency: int = 4


def terrain_zoom(latitude: float, resolution_m: float, sources: NetworkSources) -> int:
    """The terrarium zoom for a scene at ``latitude`` meshed at ``resolution_m``."""
    wanted_m = max(resolution_m, sources.terrain_source_resolution_m)
    ground_m = 2 * math.pi * EARTH_RADIUS_M * math.cos(math.radians(latitude)) / 256
    zoom = max(0, math.ceil(math.log2(ground_m / wanted_m)))
    return min(zoom, sources.terrain_tiles_max_zoom)


def resolve_release(sources: NetworkSources, fetcher: Fetcher) -> str:
    """The pinned Overture release, or the newest one the STAC catalogue lists."""
    if sources.overture_release:
        return sources.overture_release

    def validate(body: bytes) -> None:
        try:
            json.loads(body)["links"]
        except (ValueError, KeyError, TypeError) as exc:
            raise SourceDataError("overture_release", f"the STAC catalogue is not a STAC catalog: {exc}") from exc

    catalog = json.loads(fetcher.fetch("overture_release", sources.overture_stac_url, validate=validate))
    if catalog.get("latest"):
        return str(catalog["latest"])
    releases = sorted(link["href"].strip("./").split("/")[0] for link in catalog["links"] if link.get("rel") == "child")
    if not releases:
        raise SourceDataError("overture_release", f"{sources.overture_stac_url} lists no release")
    return releases[-1]


def _overture_location(sources: NetworkSources, release: str, theme: str, kind: str):
    """(filesystem, path) of one Overture type directory under the root."""
    import pyarrow.fs

    root = sources.overture_root
    base = f"release/{release}/theme={theme}/type={kind}"
    if "://" not in root:
        return None, f"{root.rstrip('/')}/{base}"
    if root.startswith(("http://", "https://")):
        raise InvalidSpecError(
            "overture_root", "reading Overture GeoParquet over https is not supported; use s3:// or a local mirror"
        )
    filesystem, path = pyarrow.fs.FileSystem.from_uri(root)
    return filesystem, f"{path.rstrip('/')}/{base}"


def read_overture_layer(field: str, bounds, sources: NetworkSources, release: str) -> SourceResult:
    """Every Overture type of a layer that the root holds for ``release``, clipped to ``bounds``."""
    import pyarrow.fs

    from owrt.sources.overture import read_overture

    if sources.offline and "://" in sources.overture_root:
        raise SourceUnavailableError(
            field,
            f"offline: Overture at {sources.overture_root} is read from object storage, never from the HTTP cache",
        )
    results = []
    for theme, kind in OVERTURE_TYPES[field]:
        filesystem, path = _overture_location(sources, release, theme, kind)
        try:
            info = (filesystem or pyarrow.fs.LocalFileSystem()).get_file_info(path)
        except OSError as exc:
            raise SourceUnavailableError(
                field, f"Overture at {sources.overture_root} is unreachable: {exc}", retryable=True
            ) from exc
        if info.type != pyarrow.fs.FileType.Directory:
            if kind in ("building", "segment"):
                raise SourceUnavailableError(
                    field, f"Overture release {release} has no {theme}/{kind} at {sources.overture_root}"
                )
            continue
        result = read_overture(field, path, bounds, filesystem=filesystem, files=[{"path": path}])
        result.provenance["release"] = release
        results.append(result)
    return SourceResult(
        [b for r in results for b in r.buildings],
        [s for r in results for s in r.surfaces],
        {
            **results[0].provenance,
            "root": sources.overture_root,
            "files": [f for r in results for f in r.provenance["files"]],
        },
    )


def overpass_query(bounds, timeout_s: int) -> str:
    """One bbox query for buildings, parts, roads, water, coastline and land cover, ``out geom``."""
    west, south, east, north = bounds
    box = f"({south:.7f},{west:.7f},{north:.7f},{east:.7f})"
    body = "".join(f"{f}{box};" for f in OVERPASS_FILTERS)
    return f"[out:json][timeout:{timeout_s}];({body});out geom;"


def read_overpass(field: str, bounds, sources: NetworkSources, fetcher: Fetcher) -> tuple[SourceResult, str]:
    """OSM records from Overpass and the sha256 of the answer (its identity)."""
    query = overpass_query(bounds, sources.overpass_timeout_s)
    raw = fetcher.fetch(
        field,
        sources.overpass_url,
        data=("data=" + query).encode(),
        validate=lambda body: parse_overpass(field, body, sources.overpass_url),
    )
    source, timestamp = parse_overpass(field, raw, sources.overpass_url)
    result = read_osm_input(
        field, source, timestamp, bounds, [{"url": sources.overpass_url, "query": query}], label=sources.overpass_url
    )
    return result, hashlib.sha256(raw).hexdigest()


def read_auto_buildings(
    bounds, sources: NetworkSources, fetcher: Fetcher, release: str
) -> tuple[SourceResult, dict | None]:
    """Overture buildings; OpenStreetMap (Overpass) when Overture is unreachable or empty here.

    Returns the records and, after a fallback, the identity of the data actually used.
    """
    try:
        result = read_overture_layer("buildings", bounds, sources, release)
        if result.buildings:
            return result, None
        reason = f"Overture release {release} has no buildings in the square"
    except SourceUnavailableError as exc:
        reason = f"Overture unavailable ({exc})"
    log.warning("buildings: %s; falling back to OpenStreetMap via Overpass", reason)
    result, digest = read_overpass("buildings", bounds, sources, fetcher)
    result.provenance["fallback_reason"] = reason
    return result, {"auto": "osm-overpass", "sha256": digest}


def read_terrain_tiles(bounds, zoom: int, sources: NetworkSources, fetcher: Fetcher) -> Dem:
    """A mosaic of the terrarium tiles at ``zoom`` covering ``bounds``."""
    needed = terrarium_tiles(bounds, zoom)
    urls = [sources.terrain_tiles_url.format(z=zoom, x=x, y=y) for x, y in needed]
    bodies = fetcher.fetch_many("terrain_source", urls, validate=lambda body: decode_terrarium(body, "a tile"))
    tiles = {key: decode_terrarium(body, url) for key, body, url in zip(needed, bodies, urls)}
    return terrarium_dem(zoom, tiles, {"url_template": sources.terrain_tiles_url, "files": [{"url": u} for u in urls]})
