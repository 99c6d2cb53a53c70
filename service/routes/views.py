"""What the map page draws: a scene's square, buildings, ground and terrain tiles; a radio map's or a
plan's map.json, coloured tiles and the value at a point."""

from __future__ import annotations

from fastapi import APIRouter, Query
from fastapi import Path as PathParam
from fastapi.responses import JSONResponse, Response

from service import maps
from service.routes.common import FILE_ERRORS, ID, JOB, ApiError, StoreDep, find, finished_directory
from service.store import Store

router = APIRouter()
TILE_HEADERS = {"cache-control": "private, max-age=3600"}


@router.get(
    f"/scenes/{JOB}/map.json",
    operation_id="get_scene_map",
    summary="What the map page draws of a scene: its square, centre and buildings",
    responses=FILE_ERRORS,
)
def scene_map(store: StoreDep, job_id: str = ID):
    return maps.scene_view(job_id, finished_directory(find(store, job_id, "scene")))


@router.get(
    f"/scenes/{JOB}/ground.geojson",
    operation_id="get_scene_ground",
    summary="The scene's ground classes (water, vegetation, pavement) as meshed, in longitude and latitude",
    responses={200: {"content": {"application/geo+json": {}}}, **FILE_ERRORS},
)
def scene_ground(store: StoreDep, job_id: str = ID):
    return JSONResponse(
        maps.ground_classes(finished_directory(find(store, job_id, "scene"))), media_type="application/geo+json"
    )


@router.get(
    f"/scenes/{JOB}/terrain/{{z}}/{{x}}/{{y}}.png",
    operation_id="get_scene_terrain_tile",
    summary="A Web Mercator tile of the scene's ground heights, terrarium-encoded (beyond the square: its edge)",
    responses={200: {"content": {"image/png": {}}}, **FILE_ERRORS},
)
def scene_terrain_tile(
    store: StoreDep,
    job_id: str = ID,
    z: int = PathParam(ge=0, le=maps.MAX_ZOOM),
    x: int = PathParam(ge=0),
    y: int = PathParam(ge=0),
):
    png = maps.terrain_png(finished_directory(find(store, job_id, "scene")), z, x, y)
    return Response(png, media_type="image/png", headers=TILE_HEADERS)


def map_raster(store: Store, kind: str, job_id: str) -> tuple[dict, maps.MapRaster]:
    state = find(store, job_id, kind)
    path = finished_directory(state) / {"radiomap": "map.tif", "plan": "plan.tif"}[kind]
    if not path.is_file():
        raise ApiError(404, "not_found", "the job's GeoTIFF is gone from the data directory")
    return state, maps.read(path)


def add_map_routes(kind: str, view, what: str, default_band: str | None) -> None:
    """map.json, tiles and the value at a point of a radio map or a plan, for the map page."""
    band_query = Query(
        default=None,
        min_length=1,
        max_length=100,
        description=f"a value band; default: {default_band or 'the strongest'}",
    )

    def map_json(store: StoreDep, job_id: str = ID):
        state, raster = map_raster(store, kind, job_id)
        return view(job_id, state["request"], raster)

    def tile(
        store: StoreDep,
        job_id: str = ID,
        z: int = PathParam(ge=0, le=maps.MAX_ZOOM),
        x: int = PathParam(ge=0),
        y: int = PathParam(ge=0),
        band: str | None = band_query,
    ):
        _, raster = map_raster(store, kind, job_id)
        png = maps.tile_png(raster, raster.band(band or default_band), z, x, y)
        return Response(png, media_type="image/png", headers=TILE_HEADERS)

    def value(
        store: StoreDep,
        job_id: str = ID,
        longitude: float = Query(ge=-180, le=180),
        latitude: float = Query(ge=-90, le=90),
        band: str | None = band_query,
    ):
        _, raster = map_raster(store, kind, job_id)
        return maps.point_value(raster, raster.band(band or default_band), longitude, latitude)

    base = f"/{kind}s/{JOB}"
    router.get(
        f"{base}/map.json",
        operation_id=f"get_{kind}_map",
        responses=FILE_ERRORS,
        summary=f"What the map page draws of {what}: bands, colours, legends, transmitters",
    )(map_json)
    router.get(
        f"{base}/tiles/{{z}}/{{x}}/{{y}}.png",
        operation_id=f"get_{kind}_tile",
        summary="A Web Mercator tile of a band, coloured as map.json says, transparent where no value",
        responses={200: {"content": {"image/png": {}}}, **FILE_ERRORS},
    )(tile)
    router.get(
        f"{base}/value",
        operation_id=f"get_{kind}_value",
        responses=FILE_ERRORS,
        summary="The value (and sigma) of a band at a point: the GeoTIFF cell the point lies in",
    )(value)


add_map_routes("radiomap", maps.radiomap_view, "a radio map", None)
add_map_routes("plan", maps.plan_view, "a plan", "rss")
