"""Points: submit (checked against its scene and the limits), status, the CSV, GeoJSON and paths, retry."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter

from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.materials import check_frequency_ranges
from owrt.spec import content_key
from service.requests import points_request
from service.routes.common import (
    ERRORS,
    SettingsDep,
    StoreDep,
    add_file_route,
    add_retry_route,
    add_status_route,
    errors,
    ready_scene,
    submitted,
    within_limits,
)
from service.schemas import Job, PointsRequest

router = APIRouter()


@router.post(
    "/points",
    status_code=202,
    response_model=Job,
    operation_id="submit_points",
    responses={
        200: {"model": Job, "description": "the points are already done"},
        404: ERRORS[404],
        409: ERRORS[409],
        **errors(400, 422),
    },
)
def submit_points(body: PointsRequest, store: StoreDep, settings: SettingsDep):
    scene = ready_scene(store, body.scene_id)
    request = body.model_dump()
    radio, made = points_request(settings, request)  # the worker runs exactly these: 422 now, not in the worker
    scene_path = Path(scene["result"]["path"])
    frame = SceneFrame.of_directory(scene_path)
    radio.check_scene(frame)  # its transmitters inside the square
    for k, point in enumerate(made):
        east, north, _ = frame.to_local(point.longitude, point.latitude)
        if max(abs(float(east)), abs(float(north))) > frame.radius_m:
            raise InvalidSpecError(
                f"points.{k}", f"{point.name!r} lies outside the scene square (+-{frame.radius_m:g} m)"
            )
    check_frequency_ranges(radio.frequency_hz, scene["result"].get("frequency_ranges_ghz", {}))
    within_limits(
        ("points", len(made), settings.max_points, "points"),
        ("samples_per_tx", radio.samples_per_tx, settings.max_samples_per_tx, "samples per transmitter"),
        ("transmitters", len(radio.transmitters), settings.max_transmitters, "transmitters"),
    )
    job_id = content_key({"scene": scene_path.name, "radio": radio.arguments(), "points": [vars(p) for p in made]})
    return submitted(store, settings, "point", job_id, {**request, "scene_path": str(scene_path)}, f"/points/{job_id}")


for suffix, name, media_type, what in (
    (".csv", "points.csv", "text/csv", "each point and transmitter: gains, RSS, LOS, delay spread, K, angles"),
    (".geojson", "points.geojson", "application/geo+json", "the same as GeoJSON Points"),
    (".parquet", "points.parquet", "application/vnd.apache.parquet", "the same as a Parquet table"),
    ("/paths.npz", "paths.npz", "application/octet-stream", "every path: delays, complex gains, angles (NumPy)"),
):
    add_file_route(router, "point", suffix, name, media_type, what)
add_status_route(router, "point")
add_retry_route(router, "point")
