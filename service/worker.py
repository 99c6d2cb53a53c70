"""The worker: a supervisor process that claims jobs and keeps their leases, and an engine process
that owns the Mitsuba variant (chosen once) and runs them."""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import math
import multiprocessing
import os
import re
import signal
import socket
import time
import zipfile
from pathlib import Path

from service.housekeeping import remove_stale_temporaries
from service.requests import points_request, radio_request, scene_spec
from service.settings import Settings
from service.store import StoreUnavailable, abandoned, finished, open_store, requeued

log = logging.getLogger(__name__)


def execute(settings: Settings):
    """What the engine calls for a job: (kind, id, request, progress) -> result."""

    kinds = {"scene": _scene, "radiomap": _radiomap, "point": _points, "site": _site, "plan": _plan}

    def run(kind: str, job_id: str, request: dict, progress) -> dict:
        return kinds[kind](settings, job_id, request, progress)

    return run


def _scene(settings: Settings, job_id: str, request: dict, progress) -> dict:
    from owrt import rt
    from owrt.compile import compile_scene
    from owrt.writer import replace_atomically

    result = compile_scene(
        scene_spec(settings, request),
        cache_dir=settings.scene_dir,
        progress=progress,
        network=settings.network,
        source_root=settings.source_dir,
    )
    progress("zip", "packing the scene directory")
    target = settings.artifact_dir / "scenes" / f"{result.path.name}.zip"  # per scene, not per request
    target.parent.mkdir(parents=True, exist_ok=True)
    if not target.exists():

        def pack(temporary: Path) -> None:
            with zipfile.ZipFile(temporary, "w", compression=zipfile.ZIP_DEFLATED) as archive:
                for path in sorted(p for p in result.path.rglob("*") if p.is_file() and "measurement" not in p.parts):
                    archive.write(path, f"{result.path.name}/{path.relative_to(result.path)}")

        replace_atomically(target, pack)
    materials = [o["material"] for o in json.loads((result.path / "scene_info.json").read_text())["objects"].values()]
    return {
        "path": str(result.path),
        "zip": str(target),
        "directory": result.path.name,
        "frequency_ranges_ghz": rt.frequency_ranges_ghz(materials),
    }  # radio-map requests are checked against it


def _radiomap(settings: Settings, job_id: str, request: dict, progress) -> dict:
    from owrt import radio

    final = settings.artifact_dir / "radiomaps" / job_id  # kept where an earlier attempt published it
    radio.publish(radio_request(settings, request), Path(request["scene_path"]), final, progress=progress)
    return {"path": str(final)}


def _points(settings: Settings, job_id: str, request: dict, progress) -> dict:
    """Receivers at given places: points.csv, .geojson, .parquet and paths.npz, published at once."""
    from owrt import points
    from owrt.writer import publish, staging_directory

    final = settings.artifact_dir / "points" / job_id
    if final.is_dir():  # an earlier attempt published it, then lost its worker
        return {"path": str(final)}
    radio, made = points_request(settings, request)
    rows, arrays = points.solve(radio, Path(request["scene_path"]), made, progress=progress)
    with staging_directory(final.parent) as staging:
        points.write(rows, arrays, staging)
        publish(staging, final)
    return {"path": str(final)}


def _site(settings: Settings, job_id: str, request: dict, progress) -> dict:
    """A plan's site: its scene (compiled once into the shared scene cache) and the map of its sectors."""
    from owrt import plan
    from owrt.compile import compile_scene
    from owrt.radio import make_request

    final = settings.artifact_dir / "sites" / job_id
    if final.is_dir():  # an earlier attempt published it, then lost its worker
        return {"path": str(final)}
    progress("scene", "the site's scene: compiled, or found in the scene cache")
    scene = compile_scene(
        scene_spec(settings, request["scene"]),
        cache_dir=settings.scene_dir,
        progress=progress,
        network=settings.network,
        source_root=settings.source_dir,
    )
    site, radio = plan.make_site("site", request["site"]), make_request(**request["radio"])
    plan.solve_site(site, radio, scene.path, final, progress)
    return {"path": str(final), "scene_path": str(scene.path)}


def _plan(settings: Settings, job_id: str, request: dict, progress) -> dict:
    """A plan whose sites have all succeeded (the supervisor gives their directories): the combined rasters."""
    from owrt import plan
    from owrt.writer import publish, staging_directory

    final = settings.artifact_dir / "plans" / job_id
    if final.is_dir():
        return {"path": str(final)}
    network_plan = plan.make_plan(
        **request["plan"], max_area_radius_m=math.inf, max_site_radius_m=math.inf
    )  # checked at submit
    progress("far field", "reading the terrain under the area and the sites")
    elevation_m = plan.area_elevation(
        network_plan,
        request["scene"],
        spec_of=lambda square: scene_spec(settings, square, max_radius_m=math.inf),
        cache_dir=settings.scene_dir,
        network=settings.network,
    )
    with staging_directory(final.parent) as staging:
        plan.combine(network_plan, request["site_dirs"], staging, elevation_m=elevation_m, progress=progress)
        publish(staging, final)
    return {"path": str(final)}


STORAGE_FULL = "the service's data directory is full (no space left on device)"
INTERNAL_ERROR = "the job failed on an unexpected error; the worker's log has the details"


def job_error(settings: Settings, exc: Exception) -> tuple[dict, bool]:
    """What a client sees of a failed job: its error ``{code, detail}`` and whether it is retryable.

    A full disk is ``storage_full`` (retryable); an OwrtError keeps its message with the service's
    directories named relative to them; anything else is ``internal_error`` with no detail of its own.
    """
    from owrt.errors import OwrtError, SourceUnavailableError

    if _disk_full(exc):
        return {"code": "storage_full", "detail": STORAGE_FULL}, True
    if isinstance(exc, OwrtError):
        retryable = isinstance(exc, SourceUnavailableError) and exc.retryable
        return {"code": type(exc).__name__, "detail": _without_server_paths(settings, str(exc))}, retryable
    return {"code": "internal_error", "detail": INTERNAL_ERROR}, False


def _disk_full(exc: BaseException | None) -> bool:
    """Whether ``exc`` or an exception it was raised from is ENOSPC (GDAL's errors carry only its text)."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if (isinstance(exc, OSError) and exc.errno == errno.ENOSPC) or os.strerror(errno.ENOSPC) in str(exc):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _without_server_paths(settings: Settings, text: str) -> str:
    """``text`` with paths inside the data and source directories made relative to them, and the
    directories themselves named."""
    names = {}
    for directory, name in ((settings.data_dir, "the data directory"), (settings.source_dir, "the source directory")):
        if directory is not None:
            given = Path(directory)  # as configured (maybe relative), made absolute, and resolved
            names.update({str(given.absolute()): name, str(given.resolve()): name})
            if not given.is_absolute() and len(given.parts) > 1:  # .cache/service, as compile_scene names it
                names[str(given)] = name
    for path in sorted(names, key=len, reverse=True):  # the longer first: one directory may lie in the other
        text = re.sub(re.escape(path) + "/+", "", text)
        text = re.sub(re.escape(path) + r"(?![\w.-])", names[path], text)
    return text


def _engine(settings: Settings, device: str, conn, supervisor_pid: int) -> None:
    """The engine process: select the Mitsuba variant once, then run the jobs the supervisor sends,
    reporting progress, the result or a typed error over ``conn``. It dies with its supervisor."""
    _die_with(supervisor_pid)
    for signum in (signal.SIGINT, signal.SIGTERM):  # a Ctrl-C or a group's SIGTERM is the supervisor's to handle
        signal.signal(signum, signal.SIG_IGN)
    import threading

    from owrt.rt import select_device, set_threads

    variant = select_device(device)
    set_threads(settings.solver_threads)  # once, for the engine's life: solves never change it
    conn.send(("ready", variant))
    run = execute(settings)
    sending = threading.Lock()  # downloads report progress from a thread pool

    def progress(stage: str, text: str) -> None:
        with sending:
            conn.send(("progress", stage, text))

    while True:
        try:
            kind, job_id, request = conn.recv()
        except EOFError:
            return
        try:
            result = run(kind, job_id, request, progress)
            conn.send(("succeeded", result))
        except Exception as exc:  # a failed job is data, not a crash of the engine
            log.exception("job %s failed", job_id)  # the full traceback stays in the worker's log
            conn.send(("failed", *job_error(settings, exc)))


def _die_with(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (PR_SET_PDEATHSIG)."""
    import ctypes

    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before the call
        os._exit(1)


AUTO_LAYERS = ("buildings", "surfaces", "terrain_source")


class LeaseLost(Exception):
    """Another worker holds the job now (this one went silent for longer than a lease)."""


class Supervisor:
    """A worker: it claims jobs, runs each in its engine process and renews the job's lease while the
    engine works, so a long solve that holds the engine's GIL cannot starve the heartbeat. It sweeps
    expired leases, finished records and temporaries of dead processes, and survives store outages."""

    def __init__(self, settings: Settings, device: str, parent_pid: int | None = None):
        self.settings, self.device, self.parent_pid = settings, device, parent_pid
        self.store = open_store(settings.data_dir, settings.redis_url, settings.record_ttl_s)
        namespace = os.stat("/proc/self/ns/pid").st_ino  # pids repeat across namespaces
        self.name = f"{socket.gethostname()}:{namespace}:{os.getpid()}"
        self.engine: multiprocessing.Process | None = None
        self.conn = None
        self.swept_at = 0.0

    # --- the engine process -------------------------------------------------------------------
    def start_engine(self) -> None:
        context = multiprocessing.get_context("spawn")
        self.conn, child = context.Pipe()
        self.engine = context.Process(
            target=_engine, args=(self.settings, self.device, child, os.getpid()), daemon=True
        )
        self.engine.start()
        child.close()
        kind, variant = self.conn.recv()  # EOFError when the engine died starting up
        log.info("worker %s: engine %d, Mitsuba variant %s", self.name, self.engine.pid, variant)

    def stop_engine(self) -> None:
        if self.engine is not None:
            self.engine.kill()
            self.engine.join()
            self.engine = None

    # --- the loop -------------------------------------------------------------------------------
    def run(self) -> None:
        failures = 0
        while True:
            self.check_parent()
            if self.engine is None or not self.engine.is_alive():
                self.stop_engine()
                try:
                    self.start_engine()  # before a claim: a lease must not run while the engine starts
                    failures = 0
                except (EOFError, OSError):  # it died starting up (killed, or a broken install): try again later
                    failures += 1
                    log.exception("worker %s: the engine did not start (%d times in a row)", self.name, failures)
                    self.stop_engine()
                    time.sleep(min(30.0, self.settings.heartbeat_s * 2**failures))
                    continue
            try:
                self.chores()
                job = self.store.claim(self.name, time.time(), self.settings.stale_after_s)
            except StoreUnavailable as exc:
                log.warning("worker %s: %s; retrying", self.name, exc)
                time.sleep(self.settings.heartbeat_s)
                continue
            if job is None:
                time.sleep(self.settings.poll_s)
                continue
            self.run_job(job)

    def check_parent(self) -> None:
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            log.warning("worker %s: owrt serve (%d) is gone, stopping", self.name, self.parent_pid)
            raise SystemExit(0)

    def chores(self) -> None:
        """Say this worker lives; now and then (and at its first call) requeue expired leases, purge old
        records and remove the temporaries of dead processes (the library never does)."""
        now = time.time()
        self.store.mark_seen(now)
        if now - self.swept_at >= self.settings.stale_after_s / 2:
            self.swept_at = now
            self.store.expire_leases(now, self.settings.max_attempts)
            self.store.purge(now)
            with contextlib.suppress(OSError):  # a directory that went away mid-walk: the next sweep sees it
                remove_stale_temporaries(self.settings.data_dir)

    def write(self, job: dict, changes: dict) -> None:
        """A compare-and-set on the job's lease; waits out store outages, raises LeaseLost."""
        while True:
            try:
                if self.store.update(job["id"], job["lease"], changes):
                    return
                raise LeaseLost(job["id"])
            except StoreUnavailable as exc:
                log.warning("worker %s: %s; retrying", self.name, exc)
                time.sleep(self.settings.heartbeat_s)

    def site_state(self, site: dict, state: dict | None, now: float) -> dict:
        """A plan's site job's record; one that expired is done where its map was published, else made again."""
        if state is None:
            published = self.settings.artifact_dir / "sites" / site["id"]
            if published.is_dir():
                return {"status": "succeeded", "result": {"path": str(published)}}
            state, _ = self.store.create(site["id"], "site", site["request"], now)
        return state

    def plan_inputs(self, job: dict) -> dict | None:
        """A plan's request with its sites' directories once every site succeeded; else None, the plan
        queued again to wait (some sites still queued or running) or failed (naming the failed sites)."""
        now, sites = time.time(), job["request"]["site_jobs"]

        def wait(why: str) -> None:  # queued again, its attempt kept: waiting is not the plan's fault
            self.write(job, requeued(job["attempt"], now + self.settings.plan_poll_s, now, why))

        try:
            states = [
                self.site_state(site, state, now)
                for site, state in zip(sites, self.store.get_many([s["id"] for s in sites], now))
            ]
        except StoreUnavailable as exc:
            return wait(f"waiting for the job store: {exc}")
        done = sum(1 for s in states if s["status"] == "succeeded")
        failed = [(site, s) for site, s in zip(sites, states) if s["status"] == "failed"]
        if done + len(failed) < len(sites):
            return wait(
                f"waiting for sites: {done} of {len(sites)} done" + (f", {len(failed)} failed" if failed else "")
            )
        if failed:
            named = "; ".join(
                f"{site['name']} ({s['error']['code']} in {s['error'].get('stage')}: {s['error']['detail']})"
                for site, s in failed[:10]
            )
            error = {
                "code": "sites_failed",
                "stage": "sites",
                "detail": f"{len(failed)} of {len(sites)} sites failed: "
                f"{named}; POST /plans/{job['id']}/retry runs them again and keeps the others",
            }
            self.write(job, finished("failed", now, self.ttl_s(job), error=error))
            return None
        return {**job["request"], "site_dirs": {site["name"]: s["result"]["path"] for site, s in zip(sites, states)}}

    def run_job(self, job: dict) -> None:
        lease_s, stage, renewed = self.settings.stale_after_s, "starting", time.monotonic()
        deadline = renewed + self.settings.max_job_s
        try:
            request = job["request"]
            if job["kind"] == "plan" and (request := self.plan_inputs(job)) is None:
                return
            self.conn.send((job["kind"], job["id"], request))
            while True:
                self.check_parent()
                if time.monotonic() > deadline:  # a hung engine would renew the lease for ever
                    self.stop_engine()
                    error = {
                        "code": "deadline_exceeded",
                        "stage": stage,
                        "detail": f"still running after {self.settings.max_job_s:g} s (max_job_s)",
                    }
                    self.write(job, finished("failed", time.time(), self.ttl_s(job), error=error))
                    return
                if self.conn.poll(self.settings.heartbeat_s):
                    message = self.conn.recv()
                    if message[0] != "progress":
                        self.finish(job, stage, message)
                        return
                    stage = message[1]
                    self.write(job, {"stage": stage, "progress": message[2], "updated": time.time()})
                if time.monotonic() - renewed >= self.settings.heartbeat_s:  # however busy or chatty the engine is
                    now = time.time()
                    with contextlib.suppress(StoreUnavailable):  # the lease runs on; the next beat tries again
                        self.store.mark_seen(now)
                        if not self.store.update(job["id"], job["lease"], {"lease_until": now + lease_s}):
                            raise LeaseLost(job["id"])
                        renewed = time.monotonic()
        except (EOFError, OSError):  # the engine died with the job: its fault or a kill, count an attempt
            self.stop_engine()
            self.lost(job, stage, "the engine process died")
        except LeaseLost:
            log.warning("worker %s: job %s is another worker's now; stopping our copy", self.name, job["id"])
            self.stop_engine()
        except (SystemExit, KeyboardInterrupt):  # SIGTERM or SIGINT: give the job back as it was
            self.stop_engine()
            with contextlib.suppress(StoreUnavailable):
                now = time.time()
                self.store.update(
                    job["id"], job["lease"], requeued(job["attempt"], now, now, "requeued: its worker stopped")
                )
            raise
        except Exception:  # a fault of the supervisor itself: the job counts an attempt
            log.exception("worker %s: job %s", self.name, job["id"])
            self.stop_engine()
            self.lost(job, stage, "its worker failed")

    def ttl_s(self, job: dict) -> float:
        """How long a finished record is kept: shorter when an "auto" layer is re-resolved on a new submit."""
        options = job["request"].get("scene", job["request"])  # a site's or a plan's scene options
        auto = any(options.get(name) == "auto" for name in AUTO_LAYERS)
        return min(self.settings.record_ttl_s, self.settings.auto_ttl_s) if auto else self.settings.record_ttl_s

    def finish(self, job: dict, stage: str, message: tuple) -> None:
        now, ttl_s = time.time(), self.ttl_s(job)
        if message[0] == "succeeded":
            self.write(job, finished("succeeded", now, ttl_s, result=message[1], progress=None))
            return
        error, retryable = {**message[1], "stage": stage}, message[2]
        if retryable and job["attempt"] < self.settings.max_attempts:
            delay_s = self.settings.retry_after_s * 2 ** (job["attempt"] - 1)
            self.write(
                job, requeued(job["attempt"] + 1, now + delay_s, now, f"retrying in {delay_s} s: {error['detail']}")
            )
        else:
            self.write(job, finished("failed", now, ttl_s, error=error))

    def lost(self, job: dict, stage: str, why: str) -> None:
        changes = abandoned(
            {**job, "stage": stage}, f"{why} in {stage}", time.time(), self.settings.max_attempts, self.ttl_s(job)
        )
        with contextlib.suppress(LeaseLost):
            self.write(job, changes)


def main(settings: Settings, device: str = "auto", parent_pid: int | None = None) -> None:
    """Run one worker until SIGTERM or SIGINT (or, with ``parent_pid``, until that process is gone)."""

    def stop(signum, frame):
        raise SystemExit(0)

    signal.signal(signal.SIGTERM, stop)
    supervisor = Supervisor(settings, device, parent_pid)
    try:
        supervisor.run()
    except KeyboardInterrupt:
        pass
    finally:
        supervisor.stop_engine()
        supervisor.store.close()
