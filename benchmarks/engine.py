"""The worker engine's own job code in a benchmark's process: the LLVM variant, a temporary data directory."""

from __future__ import annotations

import contextlib
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


@contextlib.contextmanager
def jobs():
    """``run(kind, job_id, request) -> result`` as a worker's engine runs a job, sources from ../shared/data."""
    sys.path.insert(0, str(ROOT))
    from owrt.rt import select_device
    from service.settings import Settings
    from service.worker import execute

    select_device("cpu")
    with tempfile.TemporaryDirectory() as data_dir:
        run = execute(Settings(data_dir=Path(data_dir), source_dir=DATA))
        yield lambda kind, job_id, request: run(kind, job_id, request, lambda stage, message: None)


@contextlib.contextmanager
def serve(workers: int = 1):
    """``owrt serve`` with ``workers`` CPU workers on a free loopback port and a temporary data directory,
    sources from ../shared/data; yields its URL and data directory once a worker is ready."""
    import socket
    import subprocess
    import time

    import httpx

    with tempfile.TemporaryDirectory() as data_dir, socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
        probe.close()
        server = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "owrt.cli",
                "serve",
                "--port",
                str(port),
                "--data-dir",
                data_dir,
                "--source-dir",
                str(DATA),
                "--workers",
                str(workers),
                "--device",
                "cpu",
            ],
            cwd=ROOT,
        )
        url = f"http://127.0.0.1:{port}"
        try:
            for _ in range(300):
                try:
                    if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                time.sleep(0.2)
            yield url, Path(data_dir)
        finally:
            server.terminate()
            server.wait(timeout=60)
