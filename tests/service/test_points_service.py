"""POST /points through a live service: a worker runs it like the other jobs, keyed by its request, its
limits checked at submission, its files the library's own."""

import csv
import io
import time

import numpy as np
import pyarrow.parquet
import pytest

from owrt import points
from owrt.radio import make_request
from tests.service.conftest import MONACO_SCENE, Service

TX = {"name": "sector", "latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0, "power_dbm": 30.0,
      "pattern": "tr38901", "azimuth_deg": 200.0}  # fmt: skip
POINTS = [
    {"name": "quay", "latitude": 43.7352, "longitude": 7.4210},
    {"name": "square", "latitude": 43.7340, "longitude": 7.4190, "height_agl": 2.0},
    {"latitude": 43.7372, "longitude": 7.4178},
]
REQUEST = {"transmitters": [TX], "points": POINTS, "frequency_hz": 3.5e9, "samples_per_tx": 50_000, "max_depth": 2,
           "diffraction": False, "seed": 5}  # fmt: skip


def test_points_through_the_service(tmp_path):
    service = Service(tmp_path / "service", OWRT_SERVICE_MAX_POINTS=3)
    try:
        service.start_worker()
        service.wait_ready()
        client = service.client
        scene = client.scene(timeout_s=300, **MONACO_SCENE)
        first = client.http.post("/points", json={"scene_id": scene["id"], **REQUEST})
        assert first.status_code == 202 and first.headers["Location"] == f"/points/{first.json()['id']}"
        job = client.wait(first.json(), timeout_s=300)
        again = client.http.post("/points", json={"scene_id": scene["id"], **REQUEST})
        assert again.status_code == 200 and again.json()["id"] == job["id"]  # keyed by its request
        table = list(csv.DictReader(io.StringIO(client.http.get(job["links"]["csv"]).text)))
        assert [r["point"] for r in table] == ["quay", "square", "3"]
        geojson = client.http.get(job["links"]["geojson"]).json()
        assert len(geojson["features"]) == 3
        parquet = pyarrow.parquet.read_table(client.download(job["links"]["parquet"], tmp_path / "p.parquet"))
        assert parquet.column("point").to_pylist() == ["quay", "square", "3"]
        assert parquet.column("rss_dbm").to_pylist() == [float(r["rss_dbm"]) if r["rss_dbm"] else None for r in table]
        saved = client.download(job["links"]["paths"], tmp_path / "paths.npz")
        with np.load(saved) as arrays:
            assert arrays["gain"].shape[:2] == (3, 1)
        # the library on the same scene and request gives the same answer
        scene_dir = service.store().get(scene["id"], time.time())["result"]["path"]
        radio = make_request([TX], **{k: v for k, v in REQUEST.items() if k not in ("transmitters", "points")})
        rows, _ = points.solve(radio, scene_dir, points.make_points(POINTS))
        for row, served in zip(rows, table):
            if row["rss_dbm"] is None:
                assert served["rss_dbm"] == ""
            else:
                # float32 paths summed in another order on the worker's LLVM threads: 4e-6 dB seen in CI
                assert float(served["rss_dbm"]) == pytest.approx(row["rss_dbm"], abs=1e-4)
        # refused at submission, naming the field: too many points, one outside the scene, a NaN
        cases = [
            ({**REQUEST, "points": POINTS + [POINTS[0] | {"name": "x"}]}, "points"),
            ({**REQUEST, "points": [POINTS[0], {"latitude": 43.7500, "longitude": 7.4190}]}, "points.1"),
            ({**REQUEST, "points": [{"name": "a", "latitude": 43.736, "longitude": 7.419, "height_agl": -1}]},
             "points.0.height_agl"),
        ]  # fmt: skip
        for body, field in cases:
            refused = client.http.post("/points", json={"scene_id": scene["id"], **body})
            assert refused.status_code == 422, refused.text
            assert field in str(refused.json()["detail"]), refused.text
    finally:
        service.stop()
