"""Real service processes for the tests: uvicorn on 127.0.0.1, worker processes, a redis-server."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from owrt.client import Client
from service.store import open_store
from tests.conftest import DATA, ROOT


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def wait_for(url: str, process: subprocess.Popen, timeout_s: float = 60) -> None:
    """Poll ``url`` until it answers 200, failing if ``process`` exits or time runs out."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if httpx.get(url, timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        assert process.poll() is None and time.monotonic() < deadline, f"{url} never answered 200"
        time.sleep(0.2)


class Service:
    """``owrt serve --workers 0`` plus workers started and killed by the test."""

    def __init__(self, data_dir: Path, redis_url: str | None = None, api_key: str | None = None, **env):
        self.data_dir = data_dir
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.redis_url = redis_url
        # every network source of the workers points at a closed loopback port unless a test says otherwise
        closed = "http://127.0.0.1:9"
        self.env = {
            **os.environ,
            "OWRT_SERVICE_STALE_AFTER_S": "4",
            "OWRT_SERVICE_OVERTURE_ROOT": str(data_dir / "no-overture"),
            "OWRT_SERVICE_OVERTURE_STAC_URL": f"{closed}/catalog.json",
            "OWRT_SERVICE_OVERPASS_URL": f"{closed}/overpass",
            "OWRT_SERVICE_TERRAIN_TILES_URL": closed + "/{z}/{x}/{y}.png",
            **{k: str(v) for k, v in env.items()},
        }
        self.common = ["--data-dir", str(data_dir), "--source-dir", str(DATA)] + (
            ["--redis-url", redis_url] if redis_url else []
        )
        if api_key:
            self.env["OWRT_SERVICE_API_KEYS"] = api_key
        command = [sys.executable, "-m", "owrt.cli", "serve", "--workers", "0", "--port", str(self.port), *self.common]
        self.api = subprocess.Popen(command, env=self.env, cwd=ROOT)
        self.workers: list[subprocess.Popen] = []
        wait_for(f"{self.url}/healthz", self.api)
        self.client = Client(self.url, api_key=api_key)

    def start_worker(self, prefix: tuple[str, ...] = ()) -> subprocess.Popen:
        """A worker process; ``prefix`` runs it under another command (``unshare ...``)."""
        worker = subprocess.Popen(
            [*prefix, sys.executable, "-m", "owrt.cli", "worker", "--device", "cpu", *self.common],
            env=self.env,
            cwd=ROOT,
        )
        self.workers.append(worker)
        return worker

    def store(self):
        """The service's job store, read directly."""
        return open_store(self.data_dir, self.redis_url, ttl_s=86400)

    def wait_ready(self, timeout_s: float = 60) -> None:
        deadline = time.monotonic() + timeout_s
        while self.client.http.get("/readyz").status_code != 200:
            assert time.monotonic() < deadline, "no worker became ready"
            time.sleep(0.2)

    def stop(self) -> None:
        for process in [*self.workers, self.api]:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in [*self.workers, self.api]:
            try:
                process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                process.kill()
        self.client.close()


@pytest.fixture()
def service(tmp_path):
    running = Service(tmp_path / "service")
    yield running
    running.stop()


class RedisServer:
    """A real redis-server (Debian's package) on a free loopback port, persisting every write (AOF,
    fsync always) in ``directory``, so that a kill -9 and a restart lose nothing, as in compose."""

    def __init__(self, directory: Path):
        binary = shutil.which("redis-server")
        if binary is None:
            pytest.fail("redis-server is missing: scripts/setup.sh installs Debian's redis-server")
        directory.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.command = [
            binary,
            "--port",
            str(self.port),
            "--bind",
            "127.0.0.1",
            "--save",
            "",
            "--appendonly",
            "yes",
            "--appendfsync",
            "always",
            "--dir",
            str(directory),
        ]
        self.start()

    def start(self) -> None:
        self.process = subprocess.Popen(self.command, stdout=subprocess.DEVNULL)
        deadline = time.monotonic() + 20
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.5).close()
                return
            except OSError:
                assert time.monotonic() < deadline, "redis-server did not start"
                time.sleep(0.1)

    def kill(self) -> None:
        self.process.kill()
        self.process.wait(timeout=10)


@pytest.fixture()
def redis_server(tmp_path):
    server = RedisServer(tmp_path)
    yield server
    server.kill()


@pytest.fixture()
def redis_url(redis_server):
    return redis_server.url


MONACO_SCENE = {
    "latitude": 43.7360,
    "longitude": 7.4190,
    "radius_m": 250.0,
    "buildings": "monaco/monaco-latest.osm.pbf",
    "terrain_source": "monaco/N43E007.hgt.zip",
    "terrain_resolution_m": 2.0,
}
