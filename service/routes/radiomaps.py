"""Radio maps: submit (checked against its scene), status, the GeoTIFF, PNG and statistics, retry."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter

from owrt.frame import SceneFrame
from owrt.geometry.grid import Grid
from owrt.materials import check_frequency_ranges
from service.requests import radio_request
from service.routes.common import (
    ERRORS,
    FILE_ERRORS,
    ID,
    JOB,
    SettingsDep,
    StoreDep,
    add_retry_route,
    add_status_route,
    errors,
    job_file,
    ready_scene,
    submitted,
    within_limits,
)
from service.schemas import Job, RadioMapRequest

router = APIRouter()


@router.post(
    "/radiomaps",
    status_code=202,
    response_model=Job,
    operation_id="submit_radiomap",
    responses={
        200: {"model": Job, "description": "the radio map is already done"},
        404: ERRORS[404],
        409: ERRORS[409],
        **errors(400, 422),
    },
)
def submit_radiomap(body: RadioMapRequest, store: StoreDep, settings: SettingsDep):
    scene = ready_scene(store, body.scene_id)
    request = body.model_dump()
    radio = radio_request(settings, request)  # the worker runs exactly this: 422 now, not in the worker
    scene_path = Path(scene["result"]["path"])
    cell_size_m = radio.check_scene(SceneFrame.of_directory(scene_path))
    check_frequency_ranges(radio.frequency_hz, scene["result"].get("frequency_ranges_ghz", {}))
    within_limits(
        (
            "cell_size_m",
            Grid.covering(scene["request"]["radius_m"], cell_size_m).cells ** 2,
            settings.max_cells,
            "cells",
        ),
        ("samples_per_tx", radio.samples_per_tx, settings.max_samples_per_tx, "samples per transmitter"),
        ("transmitters", len(radio.transmitters), settings.max_transmitters, "transmitters"),
    )
    job_id = radio.key(scene_path.name)
    return submitted(
        store, settings, "radiomap", job_id, {**request, "scene_path": str(scene_path)}, f"/radiomaps/{job_id}"
    )


@router.get(
    f"/radiomaps/{JOB}.tif",
    operation_id="get_radiomap_geotiff",
    responses={200: {"content": {"image/tiff": {}}}, **FILE_ERRORS},
)
def radiomap_tif(store: StoreDep, job_id: str = ID):
    return job_file(store, "radiomap", job_id, "map.tif", "image/tiff")


@router.get(
    f"/radiomaps/{JOB}.png",
    operation_id="get_radiomap_png",
    responses={200: {"content": {"image/png": {}}}, **FILE_ERRORS},
)
def radiomap_png(store: StoreDep, job_id: str = ID):
    return job_file(store, "radiomap", job_id, "map.png", "image/png")


@router.get(
    f"/radiomaps/{JOB}.json",
    operation_id="get_radiomap_statistics",
    responses={200: {"content": {"application/json": {}}}, **FILE_ERRORS},
)
def radiomap_json(store: StoreDep, job_id: str = ID):
    return job_file(store, "radiomap", job_id, "stats.json", "application/json")


add_status_route(router, "radiomap")
add_retry_route(router, "radiomap")
