"""What the routers share: the job id in paths, the store and settings as dependencies, error answers,
job bodies and artifact files.

Routes are plain ``def`` (FastAPI runs them in its threadpool) wherever they touch the store or the
disk, so a slow store stalls only the requests that wait on it, never the event loop.
"""

from __future__ import annotations

import hmac
import time
from pathlib import Path
from typing import Annotated

from fastapi import Depends, Request
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.convertors import StringConvertor, register_url_convertor

from owrt.errors import InvalidSpecError
from service.schemas import ErrorBody, Job
from service.settings import Settings
from service.store import Store


class StemConvertor(StringConvertor):
    """One path segment without a dot: ``/scenes/{job_id:stem}`` never matches ``/scenes/<id>.zip``,
    so no route depends on the order of definition; a malformed id still reaches the route (422)."""

    regex = "[^/.]+"


register_url_convertor("stem", StemConvertor())
JOB = "{job_id:stem}"  # a job id in a route's path
ID = PathParam(pattern=r"^[0-9a-f]{20}$", description="a job id: 20 hex digits of the request's hash")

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
MESSAGE_CHARS = 300  # no input is echoed beyond this
IN_MEMORY_BYTES = 4 << 20  # artifacts up to this size are answered from memory, larger ones streamed


def errors(*codes: int) -> dict:
    """The documented error answers: these and 503 (the store); the app adds 401 where keys are set."""
    return {k: ERRORS[k] for k in sorted({*codes, 503})}


FILE_ERRORS = errors(404, 409, 422)


class ApiError(Exception):
    """An error answer: status code, a stable code and a detail."""

    def __init__(self, status: int, code: str, detail: str, headers: dict | None = None):
        super().__init__(detail)
        self.status, self.code, self.detail, self.headers = status, code, detail, headers


def short(text: str) -> str:
    """``text`` cut to MESSAGE_CHARS, so that an error never echoes a large input back."""
    return text if len(text) <= MESSAGE_CHARS else text[:MESSAGE_CHARS] + f"... ({len(text):,} characters)"


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


StoreDep = Annotated[Store, Depends(get_store)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
bearer = HTTPBearer(auto_error=False)


async def authorize(request: Request, credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    """Any of the settings' API keys as a bearer token (the app uses this only where keys are set)."""
    offered = (credentials.credentials if credentials else "").encode()
    keys = [k.encode() for k in request.app.state.settings.api_keys]
    matches = [hmac.compare_digest(offered, key) for key in keys]  # every key, in constant time each
    if not any(matches):
        raise ApiError(401, "unauthorized", "a valid bearer API key is required", {"WWW-Authenticate": "Bearer"})


LINKS = {
    "scene": lambda base: {"zip": f"{base}.zip", "provenance": f"{base}/provenance.json", "map": f"{base}/map.json"},
    "radiomap": lambda base: {
        "geotiff": f"{base}.tif",
        "png": f"{base}.png",
        "statistics": f"{base}.json",
        "map": f"{base}/map.json",
    },
    "site": lambda base: {"geotiff": f"{base}.tif", "statistics": f"{base}.json"},
    "point": lambda base: {
        "csv": f"{base}.csv",
        "geojson": f"{base}.geojson",
        "parquet": f"{base}.parquet",
        "paths": f"{base}/paths.npz",
    },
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
    links = LINKS[state["kind"]](base) if state["status"] == "succeeded" else {}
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


def find(store: Store, job_id: str, kind: str) -> dict:
    """The job's record, or a 404 where there is none of this kind."""
    state = store.get(job_id, time.time())
    if state is None or state["kind"] != kind:
        raise ApiError(404, "not_found", f"no {kind} job {job_id}")
    return state


def ready_scene(store: Store, scene_id: str) -> dict:
    """A compiled scene's record (a 404 where there is none, a 409 while it is not done)."""
    scene = find(store, scene_id, "scene")
    if scene["status"] != "succeeded":
        raise ApiError(409, "not_ready", f"scene {scene_id} is {scene['status']}")
    return scene


def queue_full(settings: Settings, detail: str) -> ApiError:
    return ApiError(503, "queue_full", detail, {"Retry-After": str(settings.retry_after_s)})


def submitted(store: Store, settings: Settings, kind: str, job_id: str, request: dict, base: str) -> JSONResponse:
    """The answer to a submit: the job as it is, created where absent (while the queue has room)."""
    state = store.get(job_id, time.time())
    if state is None:
        if store.queued() >= settings.max_queue:
            raise queue_full(settings, f"{settings.max_queue} jobs are waiting")
        state, _ = store.create(job_id, kind, request, time.time())
    status = 200 if state["status"] == "succeeded" else 202
    return JSONResponse(job_view(state, base), status_code=status, headers={"Location": base})


def within_limits(*limits: tuple[str, int, int, str]) -> None:
    """(field, value, limit, what) each: a value over this service's limit is refused, naming its field."""
    for field, value, limit, what in limits:
        if value > limit:
            raise InvalidSpecError(field, f"{value:,} {what} exceed this service's limit of {limit:,}")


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


def job_file(store: Store, kind: str, job_id: str, name: str, media_type: str) -> Response:
    """The file ``name`` in a finished job's directory."""
    state = find(store, job_id, kind)
    return artifact(state, Path((state.get("result") or {}).get("path", "")) / name, media_type)


def finished_directory(state: dict) -> Path:
    if state["status"] != "succeeded":
        raise ApiError(409, "not_ready", f"the job is {state['status']}")
    directory = Path(state["result"]["path"])
    if not directory.is_dir():
        raise ApiError(404, "not_found", "the job's files are gone from the data directory")
    return directory


def add_status_route(router, kind: str) -> None:
    """GET /<kind>s/{job_id}: the job's state. (Endpoints carry no docstrings: they would enter the OpenAPI.)"""

    def status(store: StoreDep, job_id: str = ID):
        return JSONResponse(job_view(find(store, job_id, kind), f"/{kind}s/{job_id}"))

    router.get(
        f"/{kind}s/{JOB}",
        response_model=Job,
        operation_id=f"get_{kind}",
        summary=f"{kind.capitalize()} Status",
        responses=errors(404, 422),
    )(status)


def add_retry_route(router, kind: str) -> None:
    """POST /<kind>s/{job_id}/retry: a failed job queued again."""

    def retry(store: StoreDep, job_id: str = ID):
        state = find(store, job_id, kind)
        if state["status"] != "failed" or not store.retry(job_id, time.time()):
            raise ApiError(409, "not_failed", f"the job is {state['status']}: only a failed job can be retried")
        base = f"/{kind}s/{job_id}"
        return JSONResponse(job_view(find(store, job_id, kind), base), status_code=202, headers={"Location": base})

    router.post(
        f"/{kind}s/{JOB}/retry",
        status_code=202,
        response_model=Job,
        operation_id=f"retry_{kind}",
        summary=f"Queue a failed {kind} job again",
        responses=errors(404, 409, 422),
    )(retry)


def add_file_route(router, kind: str, suffix: str, name: str, media_type: str, what: str) -> None:
    """GET /<kind>s/{job_id}<suffix>: the file ``name`` of a finished job."""

    def route(store: StoreDep, job_id: str = ID):
        return job_file(store, kind, job_id, name, media_type)

    router.get(
        f"/{kind}s/{JOB}{suffix}",
        operation_id=f"get_{kind}_{name.replace('.', '_')}",
        summary=what,
        responses={200: {"content": {media_type: {}}}, **FILE_ERRORS},
    )(route)
