"""The queue (huey: SQLite by default, Redis when configured) and job states kept in its storage.

A job's id is its hash, so a repeated submit finds the same job. States live under
``job:<id>``; a running job's worker refreshes ``heartbeat:<id>``. A job whose heartbeat is
older than ``stale_after_s`` (its worker died) is queued again, once per attempt, by whoever
looks at it next: a status request, a submit, or the sweep every live worker makes.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time

from huey import RedisHuey, SqliteHuey

from service.settings import Settings

log = logging.getLogger(__name__)
TASK_NAME = "owrt_job"


class Jobs:
    """Submit, look up and (in a worker) run jobs."""

    def __init__(self, settings: Settings, executor=None):
        self.settings = settings
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        if settings.redis_url:
            self.huey = RedisHuey("owrt", url=settings.redis_url)
        else:
            self.huey = SqliteHuey("owrt", filename=str(settings.data_dir / "queue.sqlite3"), timeout=30)
        self.executor = executor
        self.task = self.huey.task(name=TASK_NAME)(self._run)

    # --- state -------------------------------------------------------------------------
    def get(self, job_id: str) -> dict | None:
        return self.huey.get(f"job:{job_id}", peek=True)

    def _put(self, state: dict) -> None:
        self.huey.put(f"job:{state['id']}", {**state, "updated": time.time()})

    def heartbeat_age_s(self, job_id: str) -> float | None:
        beat = self.huey.get(f"heartbeat:{job_id}", peek=True)
        return None if beat is None else time.time() - beat

    def worker_seen_s_ago(self) -> float | None:
        seen = self.huey.get("workers:seen", peek=True)
        return None if seen is None else time.time() - seen

    def queue_size(self) -> int:
        return self.huey.pending_count()

    def runs(self, job_id: str) -> int:
        """How many times a worker started this job."""
        return int(self.huey.storage.incr(f"runs:{job_id}", 0))

    # --- API side ----------------------------------------------------------------------
    def submit(self, kind: str, job_id: str, request: dict) -> tuple[dict, bool]:
        """The job's state, and whether this call created it (and queued it)."""
        state = {"id": job_id, "kind": kind, "status": "queued", "stage": None, "progress": None,
                 "attempt": 1, "error": None, "request": request, "result": None, "updated": time.time()}
        if self.huey.put_if_empty(f"job:{job_id}", state):
            self.task(kind, job_id, 1)
            return state, True
        return self.look(job_id), False

    def look(self, job_id: str) -> dict | None:
        """The state, after queueing again a job whose worker stopped sending heartbeats."""
        state = self.get(job_id)
        if state is None or state["status"] != "running":
            return state
        age = self.heartbeat_age_s(job_id)
        if age is not None and age < self.settings.stale_after_s:
            return state
        if self.huey.put_if_empty(f"requeue:{job_id}:{state['attempt']}", time.time()):
            log.warning("job %s: worker silent for %s s, queueing attempt %d", job_id, age, state["attempt"] + 1)
            state = {**state, "status": "queued", "attempt": state["attempt"] + 1, "stage": None,
                     "progress": "requeued: the worker stopped"}
            self._put(state)
            self.task(state["kind"], job_id, state["attempt"])
        return self.get(job_id)

    def reap(self) -> int:
        """Requeue every running job whose worker went silent; returns how many were looked at."""
        ids = [key[4:] for key in self.huey.storage.result_items() if str(key).startswith("job:")]
        for job_id in ids:
            self.look(job_id)
        return len(ids)

    # --- worker side -------------------------------------------------------------------
    def _run(self, kind: str, job_id: str, attempt: int) -> None:
        state = self.get(job_id)
        if state is None or state["attempt"] != attempt or state["status"] in ("succeeded", "failed"):
            return  # a superseded attempt, or already done
        self.huey.storage.incr(f"runs:{job_id}")
        worker = f"{socket.gethostname()}:{os.getpid()}"
        state = {**state, "status": "running", "worker": worker, "stage": "starting"}
        self._put(state)
        stop = threading.Event()
        beat = threading.Thread(target=self._beat, args=(job_id, stop), daemon=True)
        self.huey.put(f"heartbeat:{job_id}", time.time())
        beat.start()

        def progress(stage: str, message: str) -> None:
            state.update(stage=stage, progress=message)
            self._put(state)

        try:
            result = self.executor(kind, job_id, state["request"], progress)
            state.update(status="succeeded", result=result, progress=None)
        except Exception as exc:  # a failed job is data, not a crash of the worker
            from owrt.errors import SourceUnavailableError

            retry = isinstance(exc, SourceUnavailableError) and exc.retryable and attempt < self.settings.max_attempts
            if retry:
                delay = self.settings.retry_after_s * 2 ** (attempt - 1)
                state.update(status="queued", attempt=attempt + 1, progress=f"retrying in {delay} s: {exc}")
                self._put(state)
                self.task.schedule((kind, job_id, attempt + 1), delay=delay)
                return
            log.exception("job %s failed", job_id)
            code = type(exc).__name__ if exc.__class__.__module__.startswith("owrt") else "internal_error"
            state.update(status="failed", error={"code": code, "detail": str(exc), "stage": state.get("stage")})
        finally:
            stop.set()
            beat.join()
        self._put(state)

    def _beat(self, job_id: str, stop: threading.Event) -> None:
        while not stop.wait(self.settings.heartbeat_s):
            now = time.time()
            self.huey.put(f"heartbeat:{job_id}", now)
            self.huey.put("workers:seen", now)

    def mark_worker_alive(self) -> None:
        self.huey.put("workers:seen", time.time())
