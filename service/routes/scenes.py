"""Scenes: submit, status, the zip and the files of a compiled scene, retry."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter
from fastapi.responses import FileResponse

from service.requests import scene_spec
from service.routes.common import (
    FILE_ERRORS,
    ID,
    JOB,
    SettingsDep,
    StoreDep,
    add_retry_route,
    add_status_route,
    artifact,
    errors,
    find,
    job_file,
    submitted,
)
from service.schemas import Job, SceneRequest

router = APIRouter()


@router.post(
    "/scenes",
    status_code=202,
    response_model=Job,
    operation_id="submit_scene",
    responses={200: {"model": Job, "description": "the scene is already compiled"}, **errors(400, 422)},
)
def submit_scene(body: SceneRequest, store: StoreDep, settings: SettingsDep):
    request = body.model_dump()
    job_id = scene_spec(settings, request).key
    return submitted(store, settings, "scene", job_id, request, f"/scenes/{job_id}")


@router.get(
    f"/scenes/{JOB}.zip",
    operation_id="get_scene_zip",
    response_class=FileResponse,
    responses={200: {"content": {"application/zip": {}}}, **FILE_ERRORS},
)
def scene_zip(store: StoreDep, job_id: str = ID):
    state = find(store, job_id, "scene")
    return artifact(state, Path((state.get("result") or {}).get("zip", "")), "application/zip")


@router.get(
    f"/scenes/{JOB}/provenance.json",
    operation_id="get_scene_provenance",
    responses={200: {"content": {"application/json": {}}}, **FILE_ERRORS},
)
def scene_provenance(store: StoreDep, job_id: str = ID):
    return job_file(store, "scene", job_id, "provenance.json", "application/json")


@router.get(
    f"/scenes/{JOB}/buildings.geojson",
    operation_id="get_scene_buildings",
    responses={200: {"content": {"application/geo+json": {}}}, **FILE_ERRORS},
)
def scene_buildings(store: StoreDep, job_id: str = ID):
    return job_file(store, "scene", job_id, "buildings.geojson", "application/geo+json")


add_status_route(router, "scene")
add_retry_route(router, "scene")
