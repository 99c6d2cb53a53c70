"""The worker process: it owns the Mitsuba variant (chosen once at start) and runs jobs in-process."""

from __future__ import annotations

import json
import logging
import os
import shutil
import signal
import tempfile
import threading
import zipfile
from pathlib import Path

from service.jobs import Jobs
from service.settings import Settings

log = logging.getLogger(__name__)


def resolve_sources(settings: Settings, field: str, value):
    """Request-named local files resolved inside ``settings.source_dir`` (modes pass through), each
    once: they must exist, and building and surface layers must be files (a terrain source may be a
    directory of tiles)."""
    from owrt.errors import InvalidSpecError

    if isinstance(value, str) and value in ("auto", "none"):
        return value
    names = [value] if isinstance(value, str) else list(value)
    if settings.source_dir is None:
        raise InvalidSpecError(field, "this service takes no local source files: use 'auto' or 'none'")
    root = settings.source_dir.resolve()
    paths = []
    for name in names:
        try:
            path = (root / name).resolve()
            usable = path.is_file() or (field == "terrain_source" and path.is_dir() and path != root)
        except (ValueError, OSError) as exc:  # a NUL byte, a name too long
            raise InvalidSpecError(field, f"{name!r} is not a usable file name") from exc
        if not path.is_relative_to(root):
            raise InvalidSpecError(field, f"{name!r} lies outside the service's source directory")
        if not usable:
            kind = "a file or a directory of tiles below it" if field == "terrain_source" else "a file"
            raise InvalidSpecError(field, f"{name!r} is not {kind} in the service's source directory")
        if str(path) not in paths:
            paths.append(str(path))
    return tuple(paths)


def scene_spec(settings: Settings, request: dict):
    """The SceneSpec of a scene request (the job id is its key)."""
    from owrt.spec import make_spec

    options = dict(request)
    for name in ("buildings", "surfaces", "terrain_source"):
        if name in options:
            options[name] = resolve_sources(settings, name, options[name])
    return make_spec(**options, max_radius_m=settings.max_radius_m)


def _publish_directory(staging: Path, final: Path) -> None:
    try:
        os.rename(staging, final)
    except OSError:
        shutil.rmtree(staging, ignore_errors=True)  # another attempt published it first


def execute(settings: Settings):
    """The executor the worker's :class:`Jobs` calls: (kind, id, request, progress) -> result."""

    def run(kind: str, job_id: str, request: dict, progress) -> dict:
        return (_scene if kind == "scene" else _radiomap)(settings, job_id, request, progress)

    return run


def _scene(settings: Settings, job_id: str, request: dict, progress) -> dict:
    from owrt.compile import compile_scene
    from owrt.writer import replace_atomically

    result = compile_scene(scene_spec(settings, request), cache_dir=settings.scene_dir, progress=progress,
                           network=settings.network)
    progress("zip", "packing the scene directory")
    target = settings.artifact_dir / "scenes" / f"{job_id}.zip"
    target.parent.mkdir(parents=True, exist_ok=True)
    if not target.exists():

        def pack(temporary: Path) -> None:
            with zipfile.ZipFile(temporary, "w", compression=zipfile.ZIP_DEFLATED) as archive:
                for path in sorted(p for p in result.path.rglob("*") if p.is_file() and "measurement" not in p.parts):
                    archive.write(path, f"{result.path.name}/{path.relative_to(result.path)}")

        replace_atomically(target, pack)
    return {"path": str(result.path), "zip": str(target), "directory": result.path.name}


def _radiomap(settings: Settings, job_id: str, request: dict, progress) -> dict:
    from owrt import radiomap, rt

    scene_dir = Path(request["scene_path"])
    scene = rt.load_scene(scene_dir)
    for i, tx in enumerate(request["transmitters"]):
        rt.add_transmitter(scene, f"tx{i}", **tx)
    progress("solve", f"{len(request['transmitters'])} transmitter(s), {request['samples_per_tx']:,} rays each")
    radio_map = rt.compute_radio_map(
        scene, frequency_hz=request["frequency_hz"], cell_size=request["cell_size"], height=request["rx_height"],
        samples_per_tx=request["samples_per_tx"], max_depth=request["max_depth"], seed=request["seed"],
        diffraction=request.get("diffraction", True), lattices=request.get("lattices", rt.LATTICES), progress=progress,
    )
    progress("export", "GeoTIFF, PNG and statistics")
    final = settings.artifact_dir / "radiomaps" / job_id
    final.parent.mkdir(parents=True, exist_ok=True)
    if not final.exists():
        staging = Path(tempfile.mkdtemp(dir=final.parent, prefix=f".{job_id}."))
        metric = request["metric"]
        radiomap.write_geotiff(scene, radio_map, staging / "map.tif", metric=metric)
        radiomap.write_png(scene, radio_map, staging / "map.png", metric=metric)
        (staging / "stats.json").write_text(json.dumps(radiomap.statistics(scene, radio_map, metric=metric), indent=2))
        _publish_directory(staging, final)
    return {"path": str(final)}


def main(settings: Settings, device: str = "auto", parent_pid: int | None = None) -> None:
    """Select the Mitsuba variant, then consume jobs on one thread of this process (no forking).

    With ``parent_pid`` (set by ``owrt serve``) the worker stops when that process is gone.
    """
    from owrt.rt import select_device

    variant = select_device(device)
    log.info("worker %d: Mitsuba variant %s", os.getpid(), variant)
    jobs = Jobs(settings, executor=execute(settings))
    stop = threading.Event()

    def alive() -> None:
        sweep_at = 0.0
        while not stop.wait(settings.heartbeat_s):
            if parent_pid is not None and os.getppid() != parent_pid:
                log.warning("worker %d: owrt serve (%d) is gone, stopping", os.getpid(), parent_pid)
                os.kill(os.getpid(), signal.SIGTERM)
                return
            jobs.mark_worker_alive()
            sweep_at += settings.heartbeat_s
            if sweep_at >= settings.stale_after_s / 2:  # requeue jobs of dead workers nobody asks about
                sweep_at = 0.0
                try:
                    jobs.reap()
                except Exception:  # the sweep must never take the worker down
                    log.exception("sweep for stale jobs failed")

    jobs.mark_worker_alive()
    threading.Thread(target=alive, daemon=True).start()
    consumer = jobs.huey.create_consumer(workers=1, worker_type="thread", initial_delay=0.05, max_delay=0.5,
                                         check_worker_health=True)
    try:
        consumer.run()
    finally:
        stop.set()
