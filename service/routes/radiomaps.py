"""Radio maps: submit (checked against its scene), status, the GeoTIFF, PNG and statistics, retry."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from fastapi import APIRouter

from owrt import measurement, radiomap
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.geometry.grid import Grid
from owrt.materials import check_frequency_ranges
from service.routes.common import (
    ERRORS,
    FILE_ERRORS,
    ID,
    JOB,
    ApiError,
    SettingsDep,
    StoreDep,
    add_retry_route,
    add_status_route,
    errors,
    find,
    job_file,
    submitted,
    within_limits,
)
from service.schemas import Job, RadioMapRequest

router = APIRouter()


def radio_map_id(request: dict, scene_directory: str) -> str:
    """A radio map's id: its request, its scene's directory (whose key covers the scene's data and
    compiler) and every version that changes the map."""
    text = json.dumps(
        {"request": request, "scene": scene_directory, "software": radiomap.software_versions()}, sort_keys=True
    )
    return hashlib.sha256(text.encode()).hexdigest()[:20]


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
    scene = find(store, body.scene_id, "scene")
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
    return submitted(
        store, settings, "radiomap", job_id, {**request, "scene_path": scene["result"]["path"]}, f"/radiomaps/{job_id}"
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
