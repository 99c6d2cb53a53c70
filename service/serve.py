"""``owrt serve`` and ``owrt worker``: the service's own entry point, which the CLI hands over to.

``owrt serve`` runs the HTTP API and starts, reaps and restarts its worker processes; each worker runs
``python -m service.serve`` (as ``owrt worker``) and stops when the serve process is gone.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from owrt.errors import InvalidSpecError
from service.settings import Settings, is_loopback, read_keys

RESTART_AFTER_S = 5.0  # a dead worker is started again, at most once this often per slot


def main(command: str, device: str = "auto", workers: int = 1, parent_pid=None, api_key_file=None, **overrides) -> int:
    """``owrt serve`` (``command`` "serve") or ``owrt worker`` ("worker"): settings from the environment,
    then the ``overrides`` that are not None (``data_dir``, ``source_dir``, ``redis_url``, ``host``, ``port``)."""
    overrides = {name: value for name, value in overrides.items() if value is not None}
    if api_key_file:
        try:
            overrides["api_keys"] = read_keys(Path(api_key_file))
        except OSError as exc:
            raise InvalidSpecError("api-key-file", f"cannot read {api_key_file}: {exc.strerror}") from None
    settings = Settings.from_env(**overrides)
    if command == "worker":
        from service.worker import main as worker_main

        worker_main(settings, device=device, parent_pid=parent_pid)
    else:
        serve(settings, workers=workers, device=device)
    return 0


def serve(settings: Settings, workers: int = 1, device: str = "auto") -> None:
    """The HTTP API on ``settings.host:port`` beside ``workers`` worker processes, each started again
    when it dies; they are stopped when the API stops. Binding beyond loopback needs an API key."""
    if not settings.api_keys and not is_loopback(settings.host):
        raise InvalidSpecError(
            "host",
            f"binding {settings.host} beyond loopback needs an API key (--api-key-file or OWRT_SERVICE_API_KEYS)",
        )
    import gc
    import subprocess
    import threading

    import uvicorn

    from service.app import create_app

    command = worker_command(settings, device)
    running = [subprocess.Popen(command) for _ in range(workers)]
    stopping = threading.Event()

    def restart_dead_workers() -> None:  # poll() also reaps: no zombie stays behind
        started = [time.monotonic()] * len(running)
        while not stopping.wait(1.0):
            for i, worker in enumerate(running):
                if (
                    worker.poll() is not None
                    and not stopping.is_set()
                    and time.monotonic() - started[i] > RESTART_AFTER_S
                ):
                    print(
                        f"owrt serve: worker {worker.pid} exited ({worker.returncode}); starting another",
                        file=sys.stderr,
                    )
                    running[i], started[i] = subprocess.Popen(command), time.monotonic()

    monitor = threading.Thread(target=restart_dead_workers, daemon=True)
    monitor.start()
    try:
        app = create_app(settings)
        gc.freeze()  # the app's import-time objects leave the collector's view: no long full-collection pauses
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        stopping.set()
        monitor.join()
        for worker in running:
            worker.terminate()
        for worker in running:
            worker.wait(timeout=30)


def worker_command(settings: Settings, device: str) -> list[str]:
    """A worker process for ``settings`` (it reads the same environment) that watches this process:
    uvicorn re-raises SIGTERM after shutting down, which skips the clean-up above."""
    command = [sys.executable, "-m", "owrt.cli", "worker", "--data-dir", str(settings.data_dir), "--device", device]
    command += ["--parent-pid", str(os.getpid())]
    if settings.source_dir:
        command += ["--source-dir", str(settings.source_dir)]
    if settings.redis_url:
        command += ["--redis-url", settings.redis_url]
    return command
