"""Plans and their sites: submit a plan (a job per site, then one that combines them), status, files, retry."""

from __future__ import annotations

import time

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from owrt.geometry.grid import Grid
from owrt.spec import content_key
from service.requests import make_plan, site_jobs
from service.routes.common import (
    ID,
    JOB,
    ApiError,
    SettingsDep,
    StoreDep,
    add_file_route,
    add_retry_route,
    add_status_route,
    errors,
    find,
    job_view,
    queue_full,
    within_limits,
)
from service.schemas import PlanJob, PlanRequest
from service.store import Store

router = APIRouter()


def queue_sites(store: Store, sites: list[dict], now: float) -> None:
    """A plan's site jobs queued: each made where it is absent, and run again where it failed."""
    for site in sites:
        _, created = store.create(site["id"], "site", site["request"], now)
        if not created:
            store.retry(site["id"], now)  # only a failed job is retried


def plan_job_body(store: Store, state: dict) -> dict:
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
    return {**job_view(state, f"/plans/{state['id']}"), "sites": sites, "skipped_sites": state["request"]["skipped"]}


@router.post(
    "/plans",
    status_code=202,
    response_model=PlanJob,
    operation_id="submit_plan",
    summary="A network plan: a job per site (scene and sector maps, on any worker), then one that combines them",
    responses={200: {"model": PlanJob, "description": "the plan is already done"}, **errors(400, 422)},
)
def submit_plan(body: PlanRequest, store: StoreDep, settings: SettingsDep):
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
    plan_id = content_key({"sites": [s["id"] for s in sites], "plan": plan.arguments(), "scene": request["scene"]})
    state = store.get(plan_id, time.time())
    if state is None:
        now = time.time()
        new = [s for s, existing in zip(sites, store.get_many([s["id"] for s in sites], now)) if existing is None]
        if store.queued() + len(new) + 1 > settings.max_queue:
            raise queue_full(settings, f"{len(new) + 1} more jobs would exceed the {settings.max_queue} that may wait")
        queue_sites(store, sites, now)  # a site another plan left failed runs again
        request = {
            "plan": plan.arguments(),
            "scene": request["scene"],
            "skipped": list(plan.skipped),
            "site_jobs": sites,
        }
        state, _ = store.create(plan_id, "plan", request, time.time())
    return JSONResponse(
        plan_job_body(store, state),
        status_code=200 if state["status"] == "succeeded" else 202,
        headers={"Location": f"/plans/{plan_id}"},
    )


@router.get(f"/plans/{JOB}", response_model=PlanJob, operation_id="get_plan", responses=errors(404, 422))
def plan_status(store: StoreDep, job_id: str = ID):
    return JSONResponse(plan_job_body(store, find(store, job_id, "plan")))


@router.post(
    f"/plans/{JOB}/retry",
    status_code=202,
    response_model=PlanJob,
    operation_id="retry_plan",
    summary="Queue a failed plan again: its failed (or expired) sites run again, the others are kept",
    responses=errors(404, 409, 422),
)
def retry_plan(store: StoreDep, job_id: str = ID):
    state = find(store, job_id, "plan")
    if state["status"] != "failed":
        raise ApiError(409, "not_failed", f"the plan is {state['status']}: only a failed plan can be retried")
    now = time.time()
    queue_sites(store, state["request"]["site_jobs"], now)  # the ids the plan waits for, made again where expired
    if not store.retry(job_id, now):
        raise ApiError(409, "not_failed", "the plan changed meanwhile")
    return JSONResponse(
        plan_job_body(store, find(store, job_id, "plan")), status_code=202, headers={"Location": f"/plans/{job_id}"}
    )


for file in (
    ("plan", ".tif", "plan.tif", "image/tiff", "bands rss (dBm), server (sector index), sinr (dB), covered"),
    ("plan", ".png", "best_server.png", "image/png", "a picture of the best server"),
    ("plan", "/sinr.png", "sinr.png", "image/png", "a picture of the SINR"),
    ("plan", ".json", "plan.json", "application/json", "coverage, RSS and SINR percentiles, each sector's area"),
    ("site", ".tif", "map.tif", "image/tiff", "the site's RSS map, a band per sector (dBm)"),
    ("site", ".json", "stats.json", "application/json", "the site map's statistics"),
):
    add_file_route(router, *file)
add_status_route(router, "site")
add_retry_route(router, "site")
