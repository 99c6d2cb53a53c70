"""The job listing the map page shows."""

from __future__ import annotations

import time

from fastapi import APIRouter, Query

from service.routes.common import StoreDep, errors, job_view

router = APIRouter()


@router.get(
    "/jobs", operation_id="list_jobs", summary="The newest jobs first, with their status", responses=errors(422)
)
def jobs(store: StoreDep, limit: int = Query(default=50, ge=1, le=500)):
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
