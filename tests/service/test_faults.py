"""The service under faults, with real processes: workers killed with SIGKILL at random points, a solve
long enough to have starved the old in-process heartbeat, workers in separate pid namespaces on one
data directory, Redis killed and restarted under a running job."""

import random
import shutil
import signal
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import MONACO_SCENE, RedisServer, Service

FAST = {"OWRT_SERVICE_STALE_AFTER_S": 3, "OWRT_SERVICE_HEARTBEAT_S": 0.3, "OWRT_SERVICE_POLL_S": 0.1}
SMALL_SCENE = {**MONACO_SCENE, "radius_m": 100.0}
RADIO = {
    "transmitters": [{"latitude": 43.7362, "longitude": 7.4192, "height_agl": 20.0}],
    "frequency_hz": 3.5e9,
    "cell_size_m": 10.0,
    "samples_per_tx": 30_000,
    "max_depth": 2,
}


def engine_of(worker: subprocess.Popen) -> int | None:
    """The pid of a worker's engine process (its multiprocessing child), if it has one now."""
    try:
        children = Path(f"/proc/{worker.pid}/task/{worker.pid}/children").read_text().split()
    except FileNotFoundError:
        return None
    for pid in children:
        try:
            if b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes():  # not the resource tracker
                return int(pid)
        except FileNotFoundError:
            pass
    return None


def temporaries(data_dir: Path) -> list[Path]:
    return list(data_dir.rglob(".tmp-*"))


def wait_for_no_temporaries(data_dir: Path, timeout_s: float = 20) -> None:
    """What killed processes left half-written is removed by the sweeps of the live workers."""
    deadline = time.monotonic() + timeout_s
    while temporaries(data_dir):
        assert time.monotonic() < deadline, temporaries(data_dir)
        time.sleep(0.5)


def wait_all(service: Service, jobs: list[dict], timeout_s: float) -> list[dict]:
    deadline = time.monotonic() + timeout_s
    while True:
        states = [service.client.job(j["kind"], j["id"]) for j in jobs]
        if all(s["status"] in ("succeeded", "failed") for s in states):
            return states
        assert time.monotonic() < deadline, f"jobs stuck: {[(s['id'], s['status'], s['stage']) for s in states]}"
        time.sleep(0.3)


def chaos(service: Service, jobs: list[dict], rounds: int, rng: random.Random) -> None:
    """Each round waits for a job to run, lets it run a random while, then kills its worker with
    SIGKILL (the supervisor, which takes its engine along, or only the engine) and starts another."""
    store = service.store()
    for _ in range(rounds):
        deadline = time.monotonic() + 120
        while True:  # a job that a live worker runs (a killed worker's job stays "running" until its lease ends)
            states = [store.get(j["id"], time.time()) for j in jobs]
            if all(s["status"] in ("succeeded", "failed") for s in states):
                return
            alive = {w.pid: w for w in service.workers}
            running = [
                alive[pid]
                for s in states
                if s["status"] == "running" and (pid := int(s["worker"].rsplit(":", 1)[1])) in alive
            ]
            if running:
                break
            assert time.monotonic() < deadline, "no job ran"
            time.sleep(0.05)
        time.sleep(rng.uniform(0.0, 1.5))
        victim = rng.choice(running)
        engine = engine_of(victim)
        if engine is not None and rng.random() < 0.4:
            subprocess.run(["kill", "-9", str(engine)], check=False)  # the supervisor lives and starts another engine
        else:
            victim.send_signal(signal.SIGKILL)
            victim.wait()
            service.workers.remove(victim)
            service.start_worker()


@pytest.mark.parametrize("backend", ["sqlite", "redis"])
def test_chaos_every_job_succeeds_exactly_once(tmp_path, backend, request):
    redis_url = request.getfixturevalue("redis_url") if backend == "redis" else None
    service = Service(tmp_path / "service", redis_url=redis_url, OWRT_SERVICE_MAX_ATTEMPTS=20, **FAST)
    rng = random.Random(7 if backend == "sqlite" else 8)
    try:
        service.start_worker()
        service.start_worker()
        scenes = [
            service.client.submit_scene(**{**MONACO_SCENE, "radius_m": r, "terrain_resolution_m": 1.0})
            for r in (150.0, 160.0, 170.0)
        ]
        chaos(service, scenes, rounds=4, rng=rng)
        done = wait_all(service, scenes, timeout_s=240)
        assert [s["status"] for s in done] == ["succeeded"] * 3, done
        maps = [
            service.client.submit_radiomap(scene_id=scenes[0]["id"], seed=seed, **{**RADIO, "samples_per_tx": 300_000})
            for seed in (1, 2, 3)
        ]
        chaos(service, maps, rounds=4, rng=rng)
        done = wait_all(service, maps, timeout_s=240)
        assert [s["status"] for s in done] == ["succeeded"] * 3, done
        store = service.store()
        records = [store.get(job["id"], time.time()) for job in scenes + maps]
        for record in records:
            assert record["status"] == "succeeded" and record["lease"] is None and record["attempt"] <= record["runs"]
        print("runs per job:", [r["runs"] for r in records])
        assert sum(r["runs"] for r in records) > len(records)  # the kills did hit running jobs
        # one published scene per job, each complete; one directory per radio map, each complete
        published = sorted((service.data_dir / "scenes").glob("scene_*"))
        assert len(published) == 3 and all((p / "scene_info.json").exists() for p in published)
        assert len(list((service.data_dir / "artifacts" / "scenes").glob("*.zip"))) == 3
        for job in maps:
            assert {p.name for p in (service.data_dir / "artifacts" / "radiomaps" / job["id"]).iterdir()} == {
                "map.tif",
                "map.png",
                "stats.json",
            }
        wait_for_no_temporaries(service.data_dir)
    finally:
        service.stop()


def test_a_long_solve_is_never_requeued_and_the_service_stays_ready(tmp_path):
    # leases of 3 s renewed every 0.3 s, and a solve that holds the engine's GIL for longer than that:
    # the old in-process heartbeat stalled 16 s in such a solve, and the job was run again
    service = Service(tmp_path / "service", **FAST)
    try:
        service.start_worker()
        scene = service.client.scene(timeout_s=300, **MONACO_SCENE)
        service.wait_ready()
        job = service.client.submit_radiomap(
            scene_id=scene["id"], **{**RADIO, "samples_per_tx": 30_000_000, "lattices": 1, "diffraction": False}
        )
        ready, states, started = [], [], time.monotonic()
        while (state := service.client.job("radiomap", job["id"]))["status"] not in ("succeeded", "failed"):
            ready.append(service.client.http.get("/readyz").status_code)
            states.append((state["status"], state["attempt"]))
            time.sleep(0.2)
        solve_s = time.monotonic() - started
        assert state["status"] == "succeeded" and state["attempt"] == 1
        assert service.store().get(job["id"], time.time())["runs"] == 1
        assert solve_s > 2 * 3, f"the solve took {solve_s:.1f} s: too short to test a 3 s lease"
        assert set(ready) == {200}, ready
        assert {s for s, _ in states} <= {"queued", "running"} and {a for _, a in states} == {1}
    finally:
        service.stop()


def test_workers_in_separate_pid_namespaces_share_a_data_dir(tmp_path):
    unshare = shutil.which("unshare")
    assert unshare, "util-linux's unshare is missing"
    service = Service(tmp_path / "service", **FAST)
    try:
        namespaced = (unshare, "--pid", "--fork", "--mount-proc", "--kill-child")
        for _ in range(2):
            service.start_worker(prefix=namespaced)
        slow = [
            service.client.submit_scene(**{**MONACO_SCENE, "terrain_resolution_m": 0.5, "radius_m": r})
            for r in (150.0, 160.0)
        ]  # long enough for the other worker to sweep many times meanwhile
        done = wait_all(service, slow, timeout_s=300)
        assert [s["status"] for s in done] == ["succeeded"] * 2, done
        store = service.store()
        records = [store.get(j["id"], time.time()) for j in slow]
        assert [r["runs"] for r in records] == [1, 1]
        workers = {r["worker"] for r in records}
        assert len(workers) == 2, workers  # side by side, one job each, both named pid 1 in their namespaces
        assert {w.rsplit(":", 1)[1] for w in workers} == {"1"}
        assert not temporaries(service.data_dir)
    finally:
        service.stop()


def test_redis_restarted_under_a_running_job(tmp_path):
    redis = RedisServer(tmp_path / "redis-data")
    service = Service(tmp_path / "service", redis_url=redis.url, **FAST)
    try:
        worker = service.start_worker()
        service.wait_ready()
        job = service.client.submit_scene(**{**MONACO_SCENE, "terrain_resolution_m": 0.5})
        deadline = time.monotonic() + 120
        while service.client.job("scene", job["id"])["status"] != "running":
            assert time.monotonic() < deadline
            time.sleep(0.1)
        redis.kill()
        down = service.client.http.get(f"/scenes/{job['id']}")
        assert down.status_code == 503 and down.json()["code"] == "store_unavailable"
        assert down.headers["Retry-After"].isdigit()
        submit = service.client.http.post("/scenes", json=SMALL_SCENE)
        assert submit.status_code == 503 and submit.json()["code"] == "store_unavailable"
        assert service.client.http.get("/readyz").status_code == 503
        time.sleep(2)
        redis.start()
        finished = service.client.wait(service.client.job("scene", job["id"]), timeout_s=300)
        assert finished["attempt"] == 1 and service.store().get(job["id"], time.time())["runs"] == 1
        small = service.client.scene(timeout_s=120, **SMALL_SCENE)  # a job submitted after the restart
        assert small["status"] == "succeeded"
        service.wait_ready(timeout_s=10)
        assert worker.poll() is None and service.api.poll() is None  # nobody was restarted
    finally:
        service.stop()
        redis.kill()


def test_a_failed_job_can_be_retried(tmp_path):
    service = Service(tmp_path / "service", **FAST)
    try:
        service.start_worker()
        bad = service.client.submit_scene(
            latitude=43.736, longitude=7.419, radius_m=100.0, buildings="README.md", surfaces="none", terrain="flat"
        )
        failed = wait_all(service, [bad], timeout_s=120)[0]
        assert failed["status"] == "failed" and failed["error"]["code"] == "SourceDataError"
        again = service.client.http.post(
            "/scenes",
            json={
                "latitude": 43.736,
                "longitude": 7.419,
                "radius_m": 100.0,
                "buildings": "README.md",
                "surfaces": "none",
                "terrain": "flat",
            },
        )
        assert again.status_code == 202 and again.json()["status"] == "failed"  # a submit does not rerun it ...
        retried = service.client.http.post(f"/scenes/{bad['id']}/retry")  # ... an explicit retry does
        assert retried.status_code == 202 and retried.json()["status"] == "queued"
        assert wait_all(service, [bad], timeout_s=120)[0]["status"] == "failed"
        assert service.store().get(bad["id"], time.time())["runs"] == 2
        good = service.client.scene(timeout_s=120, **SMALL_SCENE)
        assert httpx.post(f"{service.url}/scenes/{good['id']}/retry").json()["code"] == "not_failed"
    finally:
        service.stop()


def test_a_job_past_its_deadline_fails_and_the_worker_goes_on(tmp_path):
    service = Service(tmp_path / "service", OWRT_SERVICE_MAX_JOB_S=4, **FAST)
    try:
        service.start_worker()
        scene = service.client.scene(timeout_s=120, **SMALL_SCENE)  # about 2 s
        # 1e8 rays (the service's limit): 1.5e7 took 3-9 s of solving on one thread and once finished inside
        # the 4 s (an idle machine, warm kernel cache); every core halves that; past the deadline it costs nothing
        slow = service.client.submit_radiomap(
            scene_id=scene["id"], **{**RADIO, "samples_per_tx": 100_000_000, "lattices": 1, "diffraction": False}
        )
        [failed] = wait_all(service, [slow], timeout_s=120)
        assert failed["status"] == "failed" and failed["error"]["code"] == "deadline_exceeded", failed
        assert "max_job_s" in failed["error"]["detail"] and failed["error"]["stage"] == "solve"
        quick = service.client.radiomap(timeout_s=120, scene_id=scene["id"], **{**RADIO, "lattices": 1})
        assert quick["status"] == "succeeded"  # the worker carries on with a new engine
    finally:
        service.stop()
