"""A Python client for the owrt service (httpx): submit jobs and wait for them."""

from __future__ import annotations

import time
from pathlib import Path

import httpx

from owrt.errors import OwrtError


class JobFailed(OwrtError):
    """A job ended as failed; ``job`` holds its state with the typed error and stage."""

    def __init__(self, job: dict):
        error = job.get("error") or {}
        super().__init__(
            f"{job['kind']} job {job['id']} failed in {error.get('stage')}: {error.get('code')}: {error.get('detail')}"
        )
        self.job = job


class Client:
    """``Client("http://127.0.0.1:8000")``; ``api_key`` is sent as a bearer token."""

    def __init__(
        self,
        base_url: str,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ):
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self.http = httpx.Client(base_url=base_url, headers=headers, timeout=timeout_s, transport=transport)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _checked(self, response: httpx.Response) -> dict:
        response.raise_for_status()
        return response.json()

    def submit_scene(self, **request) -> dict:
        """POST /scenes: the job (status queued, running or succeeded)."""
        return self._checked(self.http.post("/scenes", json=request))

    def submit_radiomap(self, **request) -> dict:
        """POST /radiomaps: the job."""
        return self._checked(self.http.post("/radiomaps", json=request))

    def submit_points(self, **request) -> dict:
        """POST /points: the job; ``points`` may be a CSV or GeoJSON path (:func:`owrt.points.read_points`)."""
        if isinstance(request.get("points"), (str, Path)):
            from owrt.points import read_points

            request["points"] = read_points(request["points"])
        return self._checked(self.http.post("/points", json=request))

    def submit_plan(self, **request) -> dict:
        """POST /plans: the plan job with its site jobs; ``sites`` may be a GeoJSON or CSV path
        (:func:`owrt.plan.read_sites`)."""
        if isinstance(request.get("sites"), (str, Path)):
            from owrt.plan import read_sites

            request["sites"] = read_sites(request["sites"])
        return self._checked(self.http.post("/plans", json=request))

    def job(self, kind: str, job_id: str) -> dict:
        return self._checked(self.http.get(f"/{kind}s/{job_id}"))

    def wait(self, job: dict, timeout_s: float = 600.0, poll_s: float = 0.5) -> dict:
        """Poll until the job succeeds (returned) or fails (:class:`JobFailed`)."""
        deadline = time.monotonic() + timeout_s
        while job["status"] not in ("succeeded", "failed"):
            if time.monotonic() > deadline:
                raise TimeoutError(f"{job['kind']} job {job['id']} still {job['status']} after {timeout_s:g} s")
            time.sleep(poll_s)
            job = self.job(job["kind"], job["id"])
        if job["status"] == "failed":
            raise JobFailed(job)
        return job

    def scene(self, timeout_s: float = 600.0, **request) -> dict:
        """Submit a scene and wait for it."""
        return self.wait(self.submit_scene(**request), timeout_s)

    def radiomap(self, timeout_s: float = 600.0, **request) -> dict:
        """Submit a radio map and wait for it."""
        return self.wait(self.submit_radiomap(**request), timeout_s)

    def points(self, timeout_s: float = 600.0, **request) -> dict:
        """Submit points and wait for them."""
        return self.wait(self.submit_points(**request), timeout_s)

    def plan(self, timeout_s: float = 3600.0, **request) -> dict:
        """Submit a plan and wait for it (its sites run on every worker of the queue)."""
        return self.wait(self.submit_plan(**request), timeout_s)

    def download(self, link: str, path: str | Path) -> Path:
        """Stream an artifact link (from ``job["links"]``) to ``path``."""
        path = Path(path)
        with self.http.stream("GET", link) as response:
            response.raise_for_status()
            with open(path, "wb") as handle:
                for chunk in response.iter_bytes():
                    handle.write(chunk)
        return path
