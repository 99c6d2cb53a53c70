"""What a client sees of a failed job: a code and a message, never a server path or a traceback's text."""

import errno
import os
import time
from pathlib import Path

from owrt.errors import SourceDataError, SourceUnavailableError
from service.settings import Settings
from service.worker import INTERNAL_ERROR, STORAGE_FULL, Supervisor, job_error
from tests.conftest import DATA
from tests.service.conftest import Service


def test_owrt_errors_name_paths_relative_to_the_service_directories(tmp_path):
    settings = Settings(data_dir=tmp_path / "service", source_dir=DATA)
    exc = SourceDataError(
        "buildings",
        f"{DATA}/monaco/x.osm.pbf is not readable; {tmp_path}/service/scenes/scene_a/scene.xml neither; "
        f"nor {DATA}, nor {DATA}2/y, nor '{DATA.resolve()}//README.md'",
    )
    error, retryable = job_error(settings, exc)
    assert error == {
        "code": "SourceDataError",
        "detail": "buildings: monaco/x.osm.pbf is not readable; scenes/scene_a/scene.xml neither; "
        f"nor the source directory, nor {DATA}2/y, nor 'README.md'",  # a directory beside it is not its own
    }
    assert not retryable
    error, retryable = job_error(settings, SourceUnavailableError("terrain_source", f"{DATA}/a: timed out", True))
    assert error == {"code": "SourceUnavailableError", "detail": "terrain_source: a: timed out"} and retryable


def test_unexpected_errors_are_internal_with_no_text_of_their_own(tmp_path):
    settings = Settings(data_dir=tmp_path / "service")
    error, retryable = job_error(settings, KeyError(f"{tmp_path}/service/secret"))
    assert error == {"code": "internal_error", "detail": INTERNAL_ERROR} and not retryable
    assert str(tmp_path) not in INTERNAL_ERROR


def test_a_full_disk_is_storage_full_and_retryable(tmp_path):
    settings = Settings(data_dir=tmp_path / "service")
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "service" / "scenes" / "x.ply"))
    assert job_error(settings, full) == ({"code": "storage_full", "detail": STORAGE_FULL}, True)
    try:  # raised from it, as the library chains its errors
        raise SourceDataError("buildings", "cannot write the cache") from full
    except SourceDataError as exc:
        assert job_error(settings, exc)[0]["code"] == "storage_full"
    gdal = RuntimeError(f"{tmp_path}/service/map.tif: Write failed: No space left on device")  # GDAL's: text only
    assert job_error(settings, gdal) == ({"code": "storage_full", "detail": STORAGE_FULL}, True)
    assert str(tmp_path) not in STORAGE_FULL


def test_the_supervisor_requeues_a_job_that_found_the_disk_full(tmp_path):
    settings = Settings(data_dir=tmp_path / "service", retry_after_s=1, max_attempts=2)
    supervisor = Supervisor(settings, "cpu")
    store = supervisor.store
    store.create("0" * 20, "scene", {"latitude": 0.0}, time.time())
    job = store.claim("test", time.time(), 60)
    full = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    supervisor.finish(job, "write", ("failed", *job_error(settings, full)))
    again = store.get(job["id"], time.time())
    assert again["status"] == "queued" and again["attempt"] == 2 and STORAGE_FULL in again["progress"]
    job = store.claim("test", again["ready_at"] + 1, 60)  # the last attempt fails, naming the code
    supervisor.finish(job, "write", ("failed", *job_error(settings, full)))
    failed = store.get(job["id"], time.time())
    assert failed["status"] == "failed" and failed["error"] == {
        "code": "storage_full",
        "detail": STORAGE_FULL,
        "stage": "write",
    }


def test_a_real_worker_names_no_server_path(tmp_path):
    service = Service(tmp_path / "service", OWRT_SERVICE_POLL_S=0.1)
    try:
        service.start_worker()
        bad = service.client.submit_scene(
            latitude=43.736, longitude=7.419, radius_m=100.0, buildings="README.md", surfaces="none", terrain="flat"
        )
        deadline = time.monotonic() + 120
        while (state := service.client.job("scene", bad["id"]))["status"] != "failed":
            assert time.monotonic() < deadline and state["status"] != "succeeded", state
            time.sleep(0.2)
        error = state["error"]
        assert error["code"] == "SourceDataError" and "README.md" in error["detail"], error
        assert str(DATA) not in error["detail"] and str(DATA.resolve()) not in error["detail"], error
        assert str(tmp_path) not in error["detail"], error
    finally:
        service.stop()


def test_a_relative_data_directory_is_named_too(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    settings = Settings(data_dir=Path(".cache/service"))
    exc = SourceDataError("buildings", ".cache/service/scenes/scene_a/scene.xml and /srv/other/.cache/x")
    error, _ = job_error(settings, exc)
    assert error["detail"] == "buildings: scenes/scene_a/scene.xml and /srv/other/.cache/x"
