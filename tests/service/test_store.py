"""The job store on SQLite and on a real redis-server: atomic submit, exclusive claims, compare-and-set
on the lease, requeue capped at max_attempts, expiry of finished records, explicit retry."""

import concurrent.futures
import contextlib
import os
import threading
import time

import pytest

from service.store import RedisStore, SqliteStore, finished


@pytest.fixture(params=["sqlite", "redis"])
def store(request, tmp_path):
    if request.param == "sqlite":
        return SqliteStore(tmp_path / "jobs.sqlite3", ttl_s=60)
    return RedisStore(request.getfixturevalue("redis_url"), ttl_s=60)


def test_submit_is_atomic_and_claims_are_exclusive(store):
    now = time.time()
    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        created = list(pool.map(lambda _: store.create("a" * 20, "scene", {"x": 0.1 + 0.2}, now)[1], range(16)))
    assert created.count(True) == 1
    assert store.get("a" * 20, now)["request"] == {"x": 0.1 + 0.2}  # the request comes back bit for bit
    assert store.queued() == 1
    with concurrent.futures.ThreadPoolExecutor(8) as pool:
        claims = [c for c in pool.map(lambda i: store.claim(f"w{i}", now, 10), range(16)) if c]
    assert len(claims) == 1 and claims[0]["status"] == "running" and claims[0]["runs"] == 1
    assert store.queued() == 0 and store.claim("late", now, 10) is None


def test_a_lost_lease_writes_nothing(store):
    now = time.time()
    store.create("b" * 20, "scene", {}, now)
    first = store.claim("w1", now, lease_s=1)
    assert store.update(first["id"], first["lease"], {"progress": "working"})
    assert store.expire_leases(now + 0.5, max_attempts=3) == 0  # not expired yet
    assert store.expire_leases(now + 2, max_attempts=3) == 1
    requeued = store.get(first["id"], now)
    assert requeued["status"] == "queued" and requeued["attempt"] == 2 and "went silent" in requeued["progress"]
    # the first worker wakes up: its progress and its result are refused, the record is unchanged
    assert not store.update(first["id"], first["lease"], {"progress": "late"})
    assert not store.finish(first["id"], first["lease"], "succeeded", now, result={"path": "x"})
    second = store.claim("w2", now + 2, lease_s=1)
    assert second["attempt"] == 2 and second["runs"] == 2 and second["lease"] != first["lease"]
    assert store.finish(second["id"], second["lease"], "succeeded", now + 3, result={"path": "y"})
    done = store.get(second["id"], now + 3)
    assert done["status"] == "succeeded" and done["result"] == {"path": "y"} and done["lease"] is None
    assert not store.update(second["id"], second["lease"], {"status": "running", "progress": "late"})
    assert store.get(second["id"], now + 3)["status"] == "succeeded"


def test_a_renewed_lease_is_not_expired(store):
    now = time.time()
    store.create("c" * 20, "scene", {}, now)
    job = store.claim("w1", now, lease_s=1)
    [seen] = store.expired(now + 2)  # a sweeper read the record while the lease had run out ...
    assert store.update(job["id"], job["lease"], {"lease_until": now + 10})  # ... then the worker renewed it
    assert not store.update(seen["id"], seen["lease"], {"status": "queued"}, expired_before=now + 2)
    assert store.get(job["id"], now)["status"] == "running"


def test_requeue_stops_at_max_attempts(store):
    now = time.time()
    store.create("d" * 20, "radiomap", {}, now)
    for attempt in (1, 2):
        at = now + 2 * (attempt - 1)
        job = store.claim("w", at, lease_s=1)
        assert job["attempt"] == attempt
        assert store.expire_leases(at + 2, max_attempts=2) == 1
    failed = store.get("d" * 20, now)
    assert failed["status"] == "failed" and failed["error"]["code"] == "worker_lost" and failed["attempt"] == 2
    assert store.claim("w", now + 10, lease_s=1) is None
    assert store.retry("d" * 20, now)
    again = store.get("d" * 20, now)
    assert again["status"] == "queued" and again["attempt"] == 1 and again["error"] is None
    assert not store.retry("d" * 20, now)  # only a failed job can be retried


def test_finished_records_expire(tmp_path, request):
    for store in (
        SqliteStore(tmp_path / "jobs.sqlite3", ttl_s=1),
        RedisStore(request.getfixturevalue("redis_url"), ttl_s=1),
    ):
        now = time.time()
        store.create("e" * 20, "scene", {}, now)
        job = store.claim("w", now, lease_s=10)
        store.finish(job["id"], job["lease"], "succeeded", now, result={})
        assert store.get(job["id"], now)["status"] == "succeeded"
        time.sleep(1.2)
        assert store.get(job["id"], time.time()) is None
        assert store.create(job["id"], "scene", {}, time.time())[1]  # a new submit queues it afresh


def test_settings_come_from_the_environment_by_field_type(monkeypatch, tmp_path):
    from owrt.errors import InvalidSpecError
    from service.settings import Settings

    keys = tmp_path / "keys"
    keys.write_text("k1\n# a comment\nk2\n")
    for name, value in {
        "PORT": "9001",
        "OFFLINE": "yes",
        "MAX_TRANSMITTERS": "4",
        "SOURCE_DIR": str(tmp_path),
        "HTTP_BACKOFF_S": "0.1",
        "REDIS_URL": "",
        "API_KEYS_FILE": str(keys),
    }.items():
        monkeypatch.setenv(f"OWRT_SERVICE_{name}", value)
    settings = Settings.from_env(host="::1")
    assert (settings.port, settings.max_transmitters, settings.source_dir, settings.host) == (9001, 4, tmp_path, "::1")
    assert settings.network.offline is True and settings.network.http_backoff_s == 0.1 and settings.redis_url is None
    assert settings.api_keys == ("k1", "k2")
    monkeypatch.setenv("OWRT_SERVICE_STALE_AFTER_S", "soon")
    with pytest.raises(InvalidSpecError) as caught:
        Settings.from_env()
    assert caught.value.field == "OWRT_SERVICE_STALE_AFTER_S"


def test_the_listing_is_newest_first_and_forgets_expired_records(tmp_path, request):
    for store in (
        SqliteStore(tmp_path / "list.sqlite3", ttl_s=1),
        RedisStore(request.getfixturevalue("redis_url"), ttl_s=1),
    ):
        now = time.time()
        ids = [f"{i:020x}" for i in range(3)]
        for i, job_id in enumerate(ids):
            store.create(job_id, "scene", {"i": i}, now + i * 1e-3)
        assert [j["id"] for j in store.recent(now, 2)] == [ids[2], ids[1]]
        job = store.claim("w", time.time(), lease_s=10)  # the oldest
        store.finish(job["id"], job["lease"], "succeeded", time.time(), result={})
        time.sleep(1.2)
        store.purge(time.time())
        if isinstance(store, RedisStore):  # the sweep's purge drops it from the listing's index too
            assert store.redis.zcard(store.CREATED) == 2
        assert [j["id"] for j in store.recent(time.time(), 10)] == [ids[2], ids[1]]


def test_many_records_come_back_in_one_read_in_their_order(store):
    now = time.time()
    ids = [f"{k:020x}" for k in range(1203)]  # more than one SQLite batch of parameters
    for k, job_id in enumerate(ids[::2]):
        store.create(job_id, "site", {"k": k}, now)
    states = store.get_many(list(reversed(ids)), now)
    assert [s is None for s in states] == [k % 2 == 1 for k in reversed(range(len(ids)))]
    assert [s["request"]["k"] for s in states if s] == list(reversed(range(len(ids[::2]))))
    assert store.get_many([], now) == []
    # a finished record that expired is gone from both, as from get
    job = store.claim("w", now, 10)
    store.update(job["id"], job["lease"], finished("succeeded", now, 0.5))
    time.sleep(0.6)
    later = time.time()
    assert store.get(job["id"], later) is None and store.get_many([job["id"]], later) == [None]


def open_files_under(directory) -> list[str]:
    """The files below ``directory`` this process holds open (Linux: /proc/self/fd)."""
    found = []
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):  # a descriptor closed meanwhile
            target = os.readlink(f"/proc/self/fd/{fd}")
            found += [target] if target.startswith(str(directory)) else []
    return found


def test_sqlite_connections_are_closed(tmp_path):
    store = SqliteStore(tmp_path / "db" / "jobs.sqlite3", ttl_s=60)
    counts = []
    for _ in range(4):  # one thread after another: each new connection closes that of the thread before, now ended
        worker = threading.Thread(target=store.get, args=("x" * 20, time.time()))
        worker.start()
        worker.join()
        counts.append(len(open_files_under(tmp_path / "db")))
    assert counts[0] > 0 and counts == counts[:1] * 4
    store.close()
    assert not open_files_under(tmp_path / "db")
    assert store.create("y" * 20, "scene", {}, time.time())[1]  # a closed store opens a new connection
    store.close()
