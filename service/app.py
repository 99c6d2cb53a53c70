"""The HTTP app: routers per resource (service/routes), the store and settings on ``app.state``, and
one table of error answers ``{code, detail}``. No Mitsuba here."""

from __future__ import annotations

import contextlib

from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

import owrt
from owrt.errors import InvalidSpecError, OwrtError, outcome
from service.routes import jobs, page, plans, points, radiomaps, scenes, views
from service.routes.common import ERRORS, ApiError, authorize, short
from service.settings import Settings
from service.store import StoreUnavailable, open_store


async def api_error(request: Request, exc: ApiError):
    return JSONResponse({"code": exc.code, "detail": exc.detail}, status_code=exc.status, headers=exc.headers)


async def http_error(request: Request, exc: StarletteHTTPException):
    code = {400: "bad_request", 404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
    return JSONResponse({"code": code, "detail": str(exc.detail)}, status_code=exc.status_code, headers=exc.headers)


async def invalid(request: Request, exc: RequestValidationError):
    errors = exc.errors()
    if any(e["type"] == "json_invalid" for e in errors):
        return JSONResponse({"code": "bad_request", "detail": "the body is not valid JSON"}, status_code=400)
    detail = [{"field": ".".join(str(p) for p in e["loc"][1:]), "message": short(e["msg"])} for e in errors[:20]]
    return JSONResponse({"code": "invalid_request", "detail": detail}, status_code=422)


async def invalid_spec(request: Request, exc: InvalidSpecError):
    return JSONResponse(
        {"code": "invalid_request", "detail": [{"field": exc.field, "message": short(str(exc))}]},
        status_code=outcome(exc)[1],
    )


async def store_unavailable(request: Request, exc: StoreUnavailable):
    return JSONResponse(
        {"code": "store_unavailable", "detail": "the job store is unreachable; retry later"},
        status_code=503,
        headers={"Retry-After": str(request.app.state.settings.retry_after_s)},
    )


async def owrt_error(request: Request, exc: OwrtError):
    return JSONResponse({"code": type(exc).__name__, "detail": short(str(exc))}, status_code=outcome(exc)[1])


HANDLERS = {
    ApiError: api_error,
    StarletteHTTPException: http_error,
    RequestValidationError: invalid,
    InvalidSpecError: invalid_spec,
    StoreUnavailable: store_unavailable,
    OwrtError: owrt_error,
}

GUARDED = (
    scenes.router,
    radiomaps.router,
    points.router,
    plans.router,
    views.router,
    jobs.router,
)  # behind the API keys, if any
OPEN = (page.router,)


@contextlib.asynccontextmanager
async def lifespan(app: FastAPI):
    """The store's connections are closed when the app shuts down."""
    yield
    app.state.store.close()


def create_app(settings: Settings) -> FastAPI:
    """The FastAPI app for ``settings``."""
    app = FastAPI(
        title="owrt service",
        version=owrt.__version__,
        description="Scene and radio-map jobs for owrt, keyed by the hash of their request.",
        exception_handlers=HANDLERS,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = open_store(settings.data_dir, settings.redis_url, settings.record_ttl_s)
    # the security scheme (and 401) exist only where keys are configured
    guarded = {"dependencies": [Depends(authorize)], "responses": {401: ERRORS[401]}} if settings.api_keys else {}
    for router in GUARDED:
        app.include_router(router, **guarded)
    for router in OPEN:
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=page.STATIC, check_dir=False), name="static")
    return app
