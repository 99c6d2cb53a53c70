"""The map page and its settings, and the health checks (never behind an API key)."""

from __future__ import annotations

import time
from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import HTMLResponse, JSONResponse

from service.routes.common import ApiError, SettingsDep, StoreDep
from service.schemas import Health
from service.store import StoreUnavailable

STATIC = Path(__file__).parents[1] / "static"  # the map page; scripts/build_page.sh puts its libraries in vendor/
router = APIRouter()


@router.get(
    "/config.json", operation_id="page_config", summary="The map page's settings: whether keys are needed, the basemap"
)
async def page_config(settings: SettingsDep):
    return {
        "auth": bool(settings.api_keys),
        "basemap_url": settings.basemap_url,
        "basemap_attribution": settings.basemap_attribution,
    }


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def page():
    if not (STATIC / "vendor" / "maplibre-gl.mjs").is_file():
        raise ApiError(
            404, "not_found", "the map page's libraries are not installed: run scripts/setup.sh (it needs npm)"
        )
    return HTMLResponse((STATIC / "index.html").read_text())


@router.get("/healthz", response_model=Health, operation_id="healthz")
async def healthz():  # on the event loop: it answers even while every thread waits on the store
    return Health(status="ok")


@router.get("/readyz", response_model=Health, operation_id="readyz", responses={503: {"model": Health}})
def readyz(store: StoreDep, settings: SettingsDep):
    try:
        seen_at = store.seen()
        queue = True
    except StoreUnavailable:
        seen_at, queue = None, False
    seen = None if seen_at is None else time.time() - seen_at
    ready = queue and seen is not None and seen < settings.stale_after_s
    body = Health(status="ok" if ready else "unavailable", queue=queue, worker_seen_s_ago=seen)
    return JSONResponse(body.model_dump(), status_code=200 if ready else 503)
