"""HTTP routes: submit jobs keyed by their hash, poll them, fetch their artifacts. No Mitsuba here."""

from __future__ import annotations

import hashlib
import hmac
import json
import time
from pathlib import Path

from fastapi import Depends, FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

import owrt
from owrt import measurement, radiomap
from owrt.errors import InvalidSpecError, OwrtError, outcome
from owrt.frame import SceneFrame
from owrt.geometry.grid import Grid
from owrt.materials import check_frequency_ranges
from service import maps
from service.requests import make_plan, scene_spec, site_jobs
from service.schemas import ErrorBody, Health, Job, PlanJob, PlanRequest, RadioMapRequest, SceneRequest
from service.settings import Settings
from service.store import StoreUnavailable, open_store

ID = PathParam(pattern=r"^[0-9a-f]{20}$", description="a job id: 20 hex digits of the request's hash")
STATIC = Path(__file__).parent / "static"  # the map page; scripts/build_page.sh puts its libraries in vendor/
ERRORS = {
    400: {"model": ErrorBody, "description": "the body is not JSON"},
    401: {"model": ErrorBody, "description": "missing or wrong API key"},
    404: {"model": ErrorBody, "description": "no such job"},
    409: {"model": ErrorBody, "description": "the job is not in a state that allows this (yet)"},
    422: {"model": ErrorBody, "description": "invalid request: the detail names the field"},
    503: {
        "model": ErrorBody,
        "description": "the queue is full or its store unreachable; retry after Retry-After seconds",
    },
}


class ApiError(Exception):
    """An error answer: status code, a stable code and a detail."""

    def __init__(self, status: int, code: str, detail: str, headers: dict | None = None):
        super().__init__(detail)
        self.status, self.code, self.detail, self.headers = status, code, detail, headers


MESSAGE_CHARS = 300  # no input is echoed beyond this
IN_MEMORY_BYTES = 4 << 20  # artifacts up to this size are answered from memory, larger ones streamed


def short(text: str) -> str:
    """``text`` cut to MESSAGE_CHARS, so that an error never echoes a large input back."""
    return text if len(text) <= MESSAGE_CHARS else text[:MESSAGE_CHARS] + f"... ({len(text):,} characters)"


def radio_map_id(request: dict, scene_directory: str) -> str:
    """A radio map's id: its request, its scene's directory (whose key covers the scene's data and
    compiler) and every version that changes the map."""
    text = json.dumps(
        {"request": request, "scene": scene_directory, "software": radiomap.software_versions()}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()[:20]


def create_app(settings: Settings) -> FastAPI:
    """The FastAPI app for ``settings``."""
    app = FastAPI(
        title="owrt service",
        version=owrt.__version__,
        description="Scene and radio-map jobs for owrt, keyed by the hash of their request.",
    )
    store = open_store(settings.data_dir, settings.redis_url, settings.record_ttl_s)
    bearer = HTTPBearer(auto_error=False)
    keys = [k.encode() for k in settings.api_keys]

    async def authorize(credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
        offered = (credentials.credentials if credentials else "").encode()
        matches = [hmac.compare_digest(offered, key) for key in keys]  # every key, in constant time each
        if not any(matches):
            raise ApiError(401, "unauthorized", "a valid bearer API key is required", {"WWW-Authenticate": "Bearer"})

    # the security scheme (and 401) exist only where keys are configured
    guarded = [Depends(authorize)] if keys else []

    def errors(*codes: int) -> dict:
        """The documented error answers: these, 401 where keys are set, 503 (the store) always."""
        return {k: ERRORS[k] for k in sorted({*codes, 503, *((401,) if keys else ())})}

    @app.exception_handler(ApiError)
    def api_error(request: Request, exc: ApiError):
        return JSONResponse({"code": exc.code, "detail": exc.detail}, status_code=exc.status, headers=exc.headers)

    @app.exception_handler(StarletteHTTPException)
    def http_error(request: Request, exc: StarletteHTTPException):
        code = {400: "bad_request", 404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        return JSONResponse({"code": code, "detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    def invalid(request: Request, exc: RequestValidationError):
        errors = exc.errors()
        if any(e["type"] == "json_invalid" for e in errors):
            return JSONResponse({"code": "bad_request", "detail": "the body is not valid JSON"}, status_code=400)
        detail = [{"field": ".".join(str(p) for p in e["loc"][1:]), "message": short(e["msg"])} for e in errors[:20]]
        return JSONResponse({"code": "invalid_request", "detail": detail}, status_code=422)

    @app.exception_handler(InvalidSpecError)
    def invalid_spec(request: Request, exc: InvalidSpecError):
        return JSONResponse(
            {"code": "invalid_request", "detail": [{"field": exc.field, "message": short(str(exc))}]},
            status_code=outcome(exc)[1],
        )

    @app.exception_handler(StoreUnavailable)
    def store_unavailable(request: Request, exc: StoreUnavailable):
        return JSONResponse(
            {"code": "store_unavailable", "detail": "the job store is unreachable; retry later"},
            status_code=503,
            headers={"Retry-After": str(settings.retry_after_s)},
        )

    @app.exception_handler(OwrtError)
    def owrt_error(request: Request, exc: OwrtError):
        return JSONResponse({"code": type(exc).__name__, "detail": short(str(exc))}, status_code=outcome(exc)[1])

    def admit() -> None:
        if store.queued() >= settings.max_queue:
            raise ApiError(
                503,
                "queue_full",
                f"{settings.max_queue} jobs are waiting",
                {"Retry-After": str(settings.retry_after_s)},
            )

    links_of = {
        "scene": lambda base: {
            "zip": f"{base}.zip",
            "provenance": f"{base}/provenance.json",
            "map": f"{base}/map.json",
        },
        "radiomap": lambda base: {
            "geotiff": f"{base}.tif",
            "png": f"{base}.png",
            "statistics": f"{base}.json",
            "map": f"{base}/map.json",
        },
        "site": lambda base: {"geotiff": f"{base}.tif", "statistics": f"{base}.json"},
        "plan": lambda base: {
            "geotiff": f"{base}.tif",
            "png": f"{base}.png",
            "sinr_png": f"{base}/sinr.png",
            "summary": f"{base}.json",
            "map": f"{base}/map.json",
        },
    }

    def job_view(state: dict, base: str) -> dict:
        """The Job body of a state (built as a plain dict: the status path is the hot one)."""
        links = links_of[state["kind"]](base) if state["status"] == "succeeded" else {}
        return {
            "id": state["id"],
            "kind": state["kind"],
            "status": state["status"],
            "stage": state.get("stage"),
            "progress": state.get("progress"),
            "attempt": state["attempt"],
            "error": state.get("error"),
            "links": links,
        }

    def submitted(kind: str, job_id: str, request: dict, base: str) -> JSONResponse:
        state = store.get(job_id, time.time())
        if state is None:
            admit()
            state, _ = store.create(job_id, kind, request, time.time())
        status = 200 if state["status"] == "succeeded" else 202
        return JSONResponse(job_view(state, base), status_code=status, headers={"Location": base})

    def find(job_id: str, kind: str) -> dict:
        state = store.get(job_id, time.time())
        if state is None or state["kind"] != kind:
            raise ApiError(404, "not_found", f"no {kind} job {job_id}")
        return state

    def artifact(state: dict, path: Path, media_type: str) -> Response:
        """A finished job's file: small ones straight from memory, large ones streamed."""
        if state["status"] != "succeeded":
            raise ApiError(409, "not_ready", f"the job is {state['status']}")
        if not path.is_file():
            raise ApiError(404, "not_found", "the job's file is gone from the data directory")
        disposition = {"content-disposition": f'attachment; filename="{path.name}"'}
        if path.stat().st_size > IN_MEMORY_BYTES:
            return FileResponse(path, media_type=media_type, filename=path.name)
        return Response(path.read_bytes(), media_type=media_type, headers=disposition)

    def within_limits(*limits: tuple[str, int, int, str]) -> None:
        """(field, value, limit, what) each: a value over this service's limit is refused, naming its field."""
        for field, value, limit, what in limits:
            if value > limit:
                raise InvalidSpecError(field, f"{value:,} {what} exceed this service's limit of {limit:,}")

    def queue_sites(sites: list[dict], now: float) -> None:
        """A plan's site jobs queued: each made where it is absent, and run again where it failed."""
        for site in sites:
            _, created = store.create(site["id"], "site", site["request"], now)
            if not created:
                store.retry(site["id"], now)  # only a failed job is retried

    def status_route(kind: str) -> None:
        async def status(job_id: str = ID):
            return JSONResponse(job_view(find(job_id, kind), f"/{kind}s/{job_id}"))

        app.get(
            f"/{kind}s/{{job_id}}",
            response_model=Job,
            operation_id=f"get_{kind}",
            summary=f"{kind.capitalize()} Status",
            responses=errors(404, 422),
            dependencies=guarded,
        )(status)

    responses = errors(400, 422)

    @app.post(
        "/scenes",
        status_code=202,
        response_model=Job,
        operation_id="submit_scene",
        responses={200: {"model": Job, "description": "the scene is already compiled"}, **responses},
        dependencies=guarded,
    )
    def submit_scene(body: SceneRequest):
        request = body.model_dump()
        job_id = scene_spec(settings, request).key
        return submitted("scene", job_id, request, f"/scenes/{job_id}")

    @app.get(
        "/scenes/{job_id}.zip",
        operation_id="get_scene_zip",
        response_class=FileResponse,
        responses={200: {"content": {"application/zip": {}}}, **errors(404, 409, 422)},
        dependencies=guarded,
    )
    async def scene_zip(job_id: str = ID):
        state = find(job_id, "scene")
        return artifact(state, Path((state.get("result") or {}).get("zip", "")), "application/zip")

    @app.get(
        "/scenes/{job_id}/provenance.json",
        operation_id="get_scene_provenance",
        responses={200: {"content": {"application/json": {}}}, **errors(404, 409, 422)},
        dependencies=guarded,
    )
    async def scene_provenance(job_id: str = ID):
        state = find(job_id, "scene")
        return artifact(
            state, Path((state.get("result") or {}).get("path", "")) / "provenance.json", "application/json"
        )

    status_route("scene")  # after the scene's file routes: a route's path matches before its id is checked

    @app.post(
        "/radiomaps",
        status_code=202,
        response_model=Job,
        operation_id="submit_radiomap",
        responses={
            200: {"model": Job, "description": "the radio map is already done"},
            404: ERRORS[404],
            409: ERRORS[409],
            **responses,
        },
        dependencies=guarded,
    )
    def submit_radiomap(body: RadioMapRequest):
        scene = find(body.scene_id, "scene")
        if scene["status"] != "succeeded":
            raise ApiError(409, "not_ready", f"scene {body.scene_id} is {scene['status']}")
        radius_m = scene["request"]["radius_m"]
        cell_size_m, _ = measurement.validate(radius_m, body.cell_size, body.rx_height)  # 422 now, not in the worker
        check_frequency_ranges(body.frequency_hz, scene["result"].get("frequency_ranges_ghz", {}))
        frame = SceneFrame.of_directory(Path(scene["result"]["path"]))
        for i, tx in enumerate(body.transmitters):
            east, north, _ = frame.to_local(tx.longitude, tx.latitude)
            if not frame.covers(east, north):
                raise InvalidSpecError(
                    f"transmitters.{i}",
                    f"lies outside the scene square (+-{frame.radius_m:g} m "
                    f"around its centre): {float(east):.0f} m east, {float(north):.0f} m north",
                )
        first = body.transmitters[0]
        for i, tx in enumerate(body.transmitters):  # Sionna holds one transmit array per scene
            if (tx.pattern, tx.polarization) != (first.pattern, first.polarization):
                raise InvalidSpecError(
                    f"transmitters.{i}.pattern",
                    f"every transmitter of a radio map has the first one's "
                    f"pattern and polarization ({first.pattern} {first.polarization})",
                )
        cells = Grid.covering(radius_m, cell_size_m).cells ** 2
        within_limits(
            ("cell_size", cells, settings.max_cells, "cells"),
            ("samples_per_tx", body.samples_per_tx, settings.max_samples_per_tx, "samples per transmitter"),
            ("transmitters", len(body.transmitters), settings.max_transmitters, "transmitters"),
        )
        request = body.model_dump()
        job_id = radio_map_id(request, Path(scene["result"]["path"]).name)
        return submitted("radiomap", job_id, {**request, "scene_path": scene["result"]["path"]}, f"/radiomaps/{job_id}")

    def job_file(kind: str, job_id: str, name: str, media_type: str) -> Response:
        state = find(job_id, kind)
        return artifact(state, Path((state.get("result") or {}).get("path", "")) / name, media_type)

    file_errors = errors(404, 409, 422)

    @app.get(
        "/radiomaps/{job_id}.tif",
        operation_id="get_radiomap_geotiff",
        responses={200: {"content": {"image/tiff": {}}}, **file_errors},
        dependencies=guarded,
    )
    async def radiomap_tif(job_id: str = ID):
        return job_file("radiomap", job_id, "map.tif", "image/tiff")

    @app.get(
        "/radiomaps/{job_id}.png",
        operation_id="get_radiomap_png",
        responses={200: {"content": {"image/png": {}}}, **file_errors},
        dependencies=guarded,
    )
    async def radiomap_png(job_id: str = ID):
        return job_file("radiomap", job_id, "map.png", "image/png")

    @app.get(
        "/radiomaps/{job_id}.json",
        operation_id="get_radiomap_statistics",
        responses={200: {"content": {"application/json": {}}}, **file_errors},
        dependencies=guarded,
    )
    async def radiomap_json(job_id: str = ID):
        return job_file("radiomap", job_id, "stats.json", "application/json")

    status_route("radiomap")

    @app.post(
        "/plans",
        status_code=202,
        response_model=PlanJob,
        operation_id="submit_plan",
        summary="A network plan: a job per site (scene and sector maps, on any worker), then one that combines them",
        responses={200: {"model": PlanJob, "description": "the plan is already done"}, **responses},
        dependencies=guarded,
    )
    def submit_plan(body: PlanRequest):
        request = body.model_dump()
        plan = make_plan(settings, request)
        within_limits(
            (
                "cell_size_m",
                Grid.covering(plan.site_radius_m, plan.radio.cell_size_m).cells ** 2,
                settings.max_cells,
                "cells per site",
            ),
            ("cell_size_m", plan.grid().cells ** 2, settings.max_plan_cells, "cells in the plan grid"),
            ("samples_per_tx", plan.radio.samples_per_tx, settings.max_samples_per_tx, "samples per sector"),
        )
        sites = site_jobs(settings, plan, request["scene"])
        text = json.dumps(
            {"sites": [s["id"] for s in sites], "plan": plan.arguments(), "scene": request["scene"]}, sort_keys=True
        )
        plan_id = hashlib.sha256(text.encode()).hexdigest()[:20]
        base = f"/plans/{plan_id}"
        state = store.get(plan_id, time.time())
        if state is None:
            now = time.time()
            new = [s for s, existing in zip(sites, store.get_many([s["id"] for s in sites], now)) if existing is None]
            if store.queued() + len(new) + 1 > settings.max_queue:
                raise ApiError(
                    503,
                    "queue_full",
                    f"{len(new) + 1} more jobs would exceed the {settings.max_queue} that may wait",
                    {"Retry-After": str(settings.retry_after_s)},
                )
            queue_sites(sites, now)  # a site another plan left failed runs again
            request = {
                "plan": plan.arguments(),
                "scene": request["scene"],
                "skipped": list(plan.skipped),
                "site_jobs": sites,
            }
            state, _ = store.create(plan_id, "plan", request, time.time())
        return JSONResponse(
            plan_view(state), status_code=200 if state["status"] == "succeeded" else 202, headers={"Location": base}
        )

    def plan_view(state: dict) -> dict:
        """A plan's Job body with each site job's."""
        now, sites, site_jobs = time.time(), [], state["request"]["site_jobs"]
        for site, site_state in zip(site_jobs, store.get_many([s["id"] for s in site_jobs], now)):
            view = (
                job_view(site_state, f"/sites/{site['id']}")
                if site_state
                # its record expired
                else {
                    "id": site["id"],
                    "kind": "site",
                    "status": "succeeded" if state["status"] == "succeeded" else "queued",
                    "attempt": 0,
                    "links": {},
                    "progress": "its record expired",
                }
            )
            sites.append({"name": site["name"], **view})
        return {
            **job_view(state, f"/plans/{state['id']}"),
            "sites": sites,
            "skipped_sites": state["request"]["skipped"],
        }

    def file_route(kind: str, suffix: str, name: str, media_type: str, what: str) -> None:
        def route(job_id: str = ID):
            return job_file(kind, job_id, name, media_type)

        app.get(
            f"/{kind}s/{{job_id}}{suffix}",
            operation_id=f"get_{kind}_{name.replace('.', '_')}",
            summary=what,
            responses={200: {"content": {media_type: {}}}, **file_errors},
            dependencies=guarded,
        )(route)

    for file in (  # before /plans/{job_id}: a route's path matches before its id is checked
        ("plan", ".tif", "plan.tif", "image/tiff", "bands rss (dBm), server (sector index), sinr (dB), covered"),
        ("plan", ".png", "best_server.png", "image/png", "a picture of the best server"),
        ("plan", "/sinr.png", "sinr.png", "image/png", "a picture of the SINR"),
        ("plan", ".json", "plan.json", "application/json", "coverage, RSS and SINR percentiles, each sector's area"),
        ("site", ".tif", "map.tif", "image/tiff", "the site's RSS map, a band per sector (dBm)"),
        ("site", ".json", "stats.json", "application/json", "the site map's statistics"),
    ):
        file_route(*file)

    @app.get(
        "/plans/{job_id}",
        response_model=PlanJob,
        operation_id="get_plan",
        responses=errors(404, 422),
        dependencies=guarded,
    )
    def plan_status(job_id: str = ID):
        return JSONResponse(plan_view(find(job_id, "plan")))

    status_route("site")

    @app.post(
        "/plans/{job_id}/retry",
        status_code=202,
        response_model=PlanJob,
        operation_id="retry_plan",
        summary="Queue a failed plan again: its failed (or expired) sites run again, the others are kept",
        responses=errors(404, 409, 422),
        dependencies=guarded,
    )
    def retry_plan(job_id: str = ID):
        state = find(job_id, "plan")
        if state["status"] != "failed":
            raise ApiError(409, "not_failed", f"the plan is {state['status']}: only a failed plan can be retried")
        now = time.time()
        queue_sites(state["request"]["site_jobs"], now)  # the ids the plan waits for, made again where expired
        if not store.retry(job_id, now):
            raise ApiError(409, "not_failed", "the plan changed meanwhile")
        return JSONResponse(plan_view(find(job_id, "plan")), status_code=202, headers={"Location": f"/plans/{job_id}"})

    @app.get(
        "/scenes/{job_id}/buildings.geojson",
        operation_id="get_scene_buildings",
        responses={200: {"content": {"application/geo+json": {}}}, **file_errors},
        dependencies=guarded,
    )
    async def scene_buildings(job_id: str = ID):
        state = find(job_id, "scene")
        return artifact(
            state, Path((state.get("result") or {}).get("path", "")) / "buildings.geojson", "application/geo+json"
        )

    def finished_directory(state: dict) -> Path:
        if state["status"] != "succeeded":
            raise ApiError(409, "not_ready", f"the job is {state['status']}")
        directory = Path(state["result"]["path"])
        if not directory.is_dir():
            raise ApiError(404, "not_found", "the job's files are gone from the data directory")
        return directory

    @app.get(
        "/scenes/{job_id}/map.json",
        operation_id="get_scene_map",
        summary="What the map page draws of a scene: its square, centre and buildings",
        responses=file_errors,
        dependencies=guarded,
    )
    async def scene_map(job_id: str = ID):
        return maps.scene_view(job_id, finished_directory(find(job_id, "scene")))

    @app.get(
        "/scenes/{job_id}/ground.geojson",
        operation_id="get_scene_ground",
        summary="The scene's ground classes (water, vegetation, pavement) as meshed, in longitude and latitude",
        responses={200: {"content": {"application/geo+json": {}}}, **file_errors},
        dependencies=guarded,
    )
    def scene_ground(job_id: str = ID):
        return JSONResponse(
            maps.ground_classes(finished_directory(find(job_id, "scene"))), media_type="application/geo+json"
        )

    @app.get(
        "/scenes/{job_id}/terrain/{z}/{x}/{y}.png",
        operation_id="get_scene_terrain_tile",
        summary="A Web Mercator tile of the scene's ground heights, terrarium-encoded (beyond the square: its edge)",
        responses={200: {"content": {"image/png": {}}}, **file_errors},
        dependencies=guarded,
    )
    def scene_terrain_tile(
        job_id: str = ID, z: int = PathParam(ge=0, le=maps.MAX_ZOOM), x: int = PathParam(ge=0), y: int = PathParam(ge=0)
    ):
        png = maps.terrain_png(finished_directory(find(job_id, "scene")), z, x, y)
        return Response(png, media_type="image/png", headers={"cache-control": "private, max-age=3600"})

    def map_raster(kind: str, job_id: str) -> tuple[dict, maps.MapRaster]:
        state = find(job_id, kind)
        path = finished_directory(state) / {"radiomap": "map.tif", "plan": "plan.tif"}[kind]
        if not path.is_file():
            raise ApiError(404, "not_found", "the job's GeoTIFF is gone from the data directory")
        return state, maps.read(path)

    def map_routes(kind: str, view, what: str, default_band: str | None) -> None:
        """map.json, tiles and the value at a point of a radio map or a plan, for the map page."""
        band_query = Query(
            default=None,
            min_length=1,
            max_length=100,
            description=f"a value band; default: {default_band or 'the strongest'}",
        )

        def map_json(job_id: str = ID):
            state, raster = map_raster(kind, job_id)
            return view(job_id, state["request"], raster)

        def tile(
            job_id: str = ID,
            z: int = PathParam(ge=0, le=maps.MAX_ZOOM),
            x: int = PathParam(ge=0),
            y: int = PathParam(ge=0),
            band: str | None = band_query,
        ):
            _, raster = map_raster(kind, job_id)
            png = maps.tile_png(raster, raster.band(band or default_band), z, x, y)
            return Response(png, media_type="image/png", headers={"cache-control": "private, max-age=3600"})

        def value(
            job_id: str = ID,
            longitude: float = Query(ge=-180, le=180),
            latitude: float = Query(ge=-90, le=90),
            band: str | None = band_query,
        ):
            _, raster = map_raster(kind, job_id)
            return maps.point_value(raster, raster.band(band or default_band), longitude, latitude)

        base = f"/{kind}s/{{job_id}}"
        app.get(
            f"{base}/map.json",
            operation_id=f"get_{kind}_map",
            responses=file_errors,
            dependencies=guarded,
            summary=f"What the map page draws of {what}: bands, colours, legends, transmitters",
        )(map_json)
        app.get(
            f"{base}/tiles/{{z}}/{{x}}/{{y}}.png",
            operation_id=f"get_{kind}_tile",
            dependencies=guarded,
            summary="A Web Mercator tile of a band, coloured as map.json says, transparent where no value",
            responses={200: {"content": {"image/png": {}}}, **file_errors},
        )(tile)
        app.get(
            f"{base}/value",
            operation_id=f"get_{kind}_value",
            responses=file_errors,
            dependencies=guarded,
            summary="The value (and sigma) of a band at a point: the GeoTIFF cell the point lies in",
        )(value)

    map_routes("radiomap", maps.radiomap_view, "a radio map", None)
    map_routes("plan", maps.plan_view, "a plan", "rss")

    @app.get(
        "/jobs",
        operation_id="list_jobs",
        summary="The newest jobs first, with their status",
        responses=errors(422),
        dependencies=guarded,
    )
    async def jobs(limit: int = Query(default=50, ge=1, le=500)):
        listed = []
        for state in store.recent(time.time(), limit):
            view = job_view(state, f"/{state['kind']}s/{state['id']}")
            request = state["request"] or {}
            view["created"] = state["created"]
            view["scene_id"] = request.get("scene_id")
            place = request.get("scene", request) if state["kind"] in ("scene", "site") else {}
            view["place"] = {k: place[k] for k in ("latitude", "longitude", "radius_m")} if place else None
            listed.append(view)
        return {"jobs": listed}

    @app.get(
        "/config.json",
        operation_id="page_config",
        summary="The map page's settings: whether keys are needed, the basemap",
    )
    async def page_config():
        return {
            "auth": bool(keys),
            "basemap_url": settings.basemap_url,
            "basemap_attribution": settings.basemap_attribution,
        }

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def page():
        index = STATIC / "index.html"
        if not (STATIC / "vendor" / "maplibre-gl.mjs").is_file():
            raise ApiError(
                404, "not_found", "the map page's libraries are not installed: run scripts/setup.sh (it needs npm)"
            )
        return HTMLResponse(index.read_text())

    app.mount("/static", StaticFiles(directory=STATIC, check_dir=False), name="static")

    def retried(job_id: str, kind: str) -> JSONResponse:
        state = find(job_id, kind)
        if state["status"] != "failed" or not store.retry(job_id, time.time()):
            raise ApiError(409, "not_failed", f"the job is {state['status']}: only a failed job can be retried")
        base = f"/{kind}s/{job_id}"
        return JSONResponse(job_view(find(job_id, kind), base), status_code=202, headers={"Location": base})

    def retry_route(kind: str):
        def retry(job_id: str = ID):
            return retried(job_id, kind)

        app.post(
            f"/{kind}s/{{job_id}}/retry",
            status_code=202,
            response_model=Job,
            operation_id=f"retry_{kind}",
            summary=f"Queue a failed {kind} job again",
            responses=errors(404, 409, 422),
            dependencies=guarded,
        )(retry)

    retry_route("scene")
    retry_route("radiomap")
    retry_route("site")

    @app.get("/healthz", response_model=Health, operation_id="healthz")
    def healthz():
        return Health(status="ok")

    @app.get("/readyz", response_model=Health, operation_id="readyz", responses={503: {"model": Health}})
    def readyz():
        try:
            seen_at = store.seen()
            queue = True
        except StoreUnavailable:
            seen_at, queue = None, False
        seen = None if seen_at is None else time.time() - seen_at
        ready = queue and seen is not None and seen < settings.stale_after_s
        body = Health(status="ok" if ready else "unavailable", queue=queue, worker_seen_s_ago=seen)
        return JSONResponse(body.model_dump(), status_code=200 if ready else 503)

    return app
