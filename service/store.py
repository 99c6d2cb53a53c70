"""Job records that are also the queue, in SQLite (default) or Redis, changed only atomically.

A job is one record: submitting it is one insert-if-absent, and a queued record *is* its queue entry,
so no crash can leave a job recorded but never queued. A worker claims the oldest ready job and gets a
lease: a random token and an expiry it keeps renewing. Every later change by that worker is a
compare-and-set on the token, so a worker that lost its lease (it went silent, the job was queued
again) can write nothing, and a finished job never turns back into a running one. Expired leases are
requeued, at most ``max_attempts`` times, by :meth:`Store.expire_leases`. Finished records expire
after ``ttl_s``.

Store outages (Redis gone, SQLite locked or unreadable) raise :class:`StoreUnavailable`.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
import threading
import uuid
from pathlib import Path

FIELDS = (
    "id",
    "kind",
    "status",
    "attempt",
    "runs",
    "lease",
    "lease_until",
    "ready_at",
    "created",
    "updated",
    "expires_at",
    "worker",
    "stage",
    "progress",
    "request",
    "result",
    "error",
)
JSON_FIELDS = ("request", "result", "error")
NUMBERS = {
    "attempt": int,
    "runs": int,
    "lease_until": float,
    "ready_at": float,
    "created": float,
    "updated": float,
    "expires_at": float,
}
FINISHED = ("succeeded", "failed")


class StoreUnavailable(Exception):
    """The job store cannot be reached now; the caller should retry later."""


def _encode(changes: dict) -> dict:
    """Field values as the store keeps them: JSON text for documents."""
    out = {}
    for name, value in changes.items():
        if name not in FIELDS:
            raise KeyError(f"not a job field: {name}")
        out[name] = json.dumps(value, sort_keys=True) if name in JSON_FIELDS and value is not None else value
    return out


def _decode(raw: dict) -> dict:
    state = {}
    for name in FIELDS:
        value = raw.get(name, "")
        if isinstance(value, bytes):
            value = value.decode()
        if value in ("", None):
            state[name] = None
        elif name in JSON_FIELDS:
            state[name] = json.loads(value)
        else:
            state[name] = NUMBERS[name](value) if name in NUMBERS else value
    return state


def finished(status: str, now: float, ttl_s: float, **fields) -> dict:
    """The changes that end a running job as succeeded or failed; its record expires after ``ttl_s``."""
    return {"status": status, "lease": None, "lease_until": None, "updated": now, "expires_at": now + ttl_s, **fields}


def requeued(attempt: int, ready_at: float, now: float, progress: str) -> dict:
    """The changes that put a running job back in the queue as ``attempt``, ready at ``ready_at``."""
    return {
        "status": "queued",
        "attempt": attempt,
        "lease": None,
        "lease_until": None,
        "worker": None,
        "ready_at": ready_at,
        "updated": now,
        "stage": None,
        "progress": progress,
    }


def abandoned(state: dict, why: str, now: float, max_attempts: int, ttl_s: float) -> dict:
    """The changes for a running job whose worker is gone: the next attempt, or failed after ``max_attempts``."""
    if state["attempt"] < max_attempts:
        return requeued(state["attempt"] + 1, now, now, f"requeued: {why}")
    return finished(
        "failed",
        now,
        ttl_s,
        error={
            "code": "worker_lost",
            "stage": state["stage"],
            "detail": f"{why}, on each of {state['attempt']} attempts",
        },
    )


def retried(now: float) -> dict:
    """The changes that queue a failed job afresh."""
    return {
        "status": "queued",
        "attempt": 1,
        "ready_at": now,
        "updated": now,
        "expires_at": None,
        "error": None,
        "result": None,
        "stage": None,
        "progress": "retried",
    }


class Store:
    """The operations on job records; :func:`open_store` picks the backend."""

    def __init__(self, ttl_s: float):
        self.ttl_s = ttl_s

    def close(self) -> None:
        """Close the backend's connections (the API at shutdown, a worker when it stops)."""

    def finish(self, job_id: str, lease: str, status: str, now: float, **fields) -> bool:
        """Compare-and-set the job to succeeded or failed (it then expires after ``ttl_s``)."""
        return self.update(job_id, lease, finished(status, now, self.ttl_s, **fields))

    def expire_leases(self, now: float, max_attempts: int) -> int:
        """Queue again (or fail, after ``max_attempts``) every job whose lease ran out; returns how many."""
        changed = 0
        for state in self.expired(now):
            changes = abandoned(
                state, f"its worker {state['worker']} went silent in {state['stage']}", now, max_attempts, self.ttl_s
            )
            changed += self.update(state["id"], state["lease"], changes, expired_before=now)
        return changed

    @staticmethod
    def new_job(job_id: str, kind: str, request: dict, now: float) -> dict:
        return {
            "id": job_id,
            "kind": kind,
            "status": "queued",
            "attempt": 1,
            "runs": 0,
            "ready_at": now,
            "created": now,
            "updated": now,
            "request": request,
        }


class SqliteStore(Store):
    """One SQLite file (WAL) beside the data; one connection per thread, closed when the thread has
    ended (at the next new connection) or by :meth:`close`."""

    SCHEMA = """
    CREATE TABLE IF NOT EXISTS jobs (
        id TEXT PRIMARY KEY, kind TEXT, status TEXT, attempt INTEGER, runs INTEGER, lease TEXT, lease_until REAL,
        ready_at REAL, created REAL, updated REAL, expires_at REAL, worker TEXT, stage TEXT, progress TEXT,
        request TEXT, result TEXT, error TEXT);
    CREATE INDEX IF NOT EXISTS jobs_ready ON jobs (status, ready_at);
    CREATE INDEX IF NOT EXISTS jobs_lease ON jobs (status, lease_until);
    CREATE INDEX IF NOT EXISTS jobs_created ON jobs (created);
    CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value REAL);
    """

    def __init__(self, path: Path, ttl_s: float):
        super().__init__(ttl_s)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._connections: dict[threading.Thread, sqlite3.Connection] = {}
        with self._cursor() as db:
            db.executescript(self.SCHEMA)

    def close(self) -> None:
        """Close every thread's connection; a later call opens new ones."""
        with self._lock:
            connections, self._connections = list(self._connections.values()), {}
        for db in connections:
            db.close()

    def _connection(self) -> sqlite3.Connection:
        """This thread's connection, opened on first use (closing those of threads that have ended)."""
        thread = threading.current_thread()
        with self._lock:
            db = self._connections.get(thread)
            ended = [t for t in self._connections if not t.is_alive()] if db is None else []
            finished = [self._connections.pop(t) for t in ended]
        for old in finished:
            old.close()
        if db is None:
            # check_same_thread=False only so that another thread may close it once this one has ended
            db = sqlite3.connect(self.path, timeout=10, isolation_level=None, check_same_thread=False)
            try:
                db.row_factory = sqlite3.Row
                db.execute("PRAGMA journal_mode=WAL")
                db.execute("PRAGMA synchronous=NORMAL")
            except sqlite3.Error:
                db.close()
                raise
            with self._lock:
                self._connections[thread] = db
        return db

    @contextlib.contextmanager
    def _cursor(self):
        db = None
        try:
            db = self._connection()
            yield db
        except (sqlite3.OperationalError, sqlite3.ProgrammingError) as exc:  # ProgrammingError: closed by close()
            if db is not None:  # a broken connection is closed, and the next call opens a new one
                with self._lock:
                    self._connections.pop(threading.current_thread(), None)
                db.close()
            raise StoreUnavailable(f"the SQLite job store {self.path} is unavailable: {exc}") from exc

    def _row(self, row) -> dict | None:
        return None if row is None else _decode(dict(row))

    def get(self, job_id: str, now: float) -> dict | None:
        with self._cursor() as db:
            return self._row(
                db.execute(
                    "SELECT * FROM jobs WHERE id = ? AND (expires_at IS NULL OR expires_at > ?)", (job_id, now)
                ).fetchone()
            )

    def get_many(self, job_ids: list[str], now: float) -> list[dict | None]:
        """The records of ``job_ids`` in their order (None where absent or expired), 500 ids a query."""
        found = {}
        with self._cursor() as db:
            for start in range(0, len(job_ids), 500):  # SQLite's limit on parameters
                chunk = job_ids[start : start + 500]
                rows = db.execute(
                    f"SELECT * FROM jobs WHERE id IN ({', '.join('?' * len(chunk))}) AND "
                    "(expires_at IS NULL OR expires_at > ?)",
                    (*chunk, now),
                ).fetchall()
                found.update((row["id"], self._row(row)) for row in rows)
        return [found.get(i) for i in job_ids]

    def create(self, job_id: str, kind: str, request: dict, now: float) -> tuple[dict, bool]:
        fields = _encode(self.new_job(job_id, kind, request, now))
        with self._cursor() as db:
            db.execute("DELETE FROM jobs WHERE id = ? AND expires_at <= ?", (job_id, now))
            created = (
                db.execute(
                    f"INSERT OR IGNORE INTO jobs ({', '.join(fields)}) VALUES ({', '.join('?' * len(fields))})",
                    tuple(fields.values()),
                ).rowcount
                == 1
            )
        return self.get(job_id, now), created

    def claim(self, worker: str, now: float, lease_s: float) -> dict | None:
        lease = uuid.uuid4().hex
        with self._cursor() as db:
            row = db.execute(
                "UPDATE jobs SET status = 'running', lease = ?, lease_until = ?, worker = ?, runs = runs + 1, "
                "updated = ?, "
                "stage = 'starting', progress = NULL WHERE id = (SELECT id FROM jobs WHERE status = 'queued' AND "
                "ready_at <= ? "
                "ORDER BY ready_at LIMIT 1) AND status = 'queued' RETURNING *",
                (lease, now + lease_s, worker, now, now),
            ).fetchone()
        return self._row(row)

    def update(self, job_id: str, lease: str, changes: dict, expired_before: float | None = None) -> bool:
        """Compare-and-set: apply ``changes`` only while the job runs under ``lease`` (and, with
        ``expired_before``, only if that lease ran out before then)."""
        fields = _encode(changes)
        expiry = "" if expired_before is None else " AND lease_until < ?"
        with self._cursor() as db:
            return (
                db.execute(
                    f"UPDATE jobs SET {', '.join(f'{k} = ?' for k in fields)} WHERE id = ? AND status = 'running' "
                    f"AND lease = ?{expiry}",
                    (*fields.values(), job_id, lease, *(() if expired_before is None else (expired_before,))),
                ).rowcount
                == 1
            )

    def expired(self, now: float) -> list[dict]:
        with self._cursor() as db:
            rows = db.execute("SELECT * FROM jobs WHERE status = 'running' AND lease_until < ?", (now,)).fetchall()
        return [self._row(r) for r in rows]

    def retry(self, job_id: str, now: float) -> bool:
        fields = _encode(retried(now))
        with self._cursor() as db:
            return (
                db.execute(
                    f"UPDATE jobs SET {', '.join(f'{k} = ?' for k in fields)} WHERE id = ? AND status = 'failed' "
                    "AND expires_at > ?",
                    (*fields.values(), job_id, now),
                ).rowcount
                == 1
            )

    def recent(self, now: float, limit: int) -> list[dict]:
        with self._cursor() as db:
            rows = db.execute(
                "SELECT * FROM jobs WHERE expires_at IS NULL OR expires_at > ? ORDER BY created DESC LIMIT ?",
                (now, limit),
            ).fetchall()
        return [self._row(r) for r in rows]

    def queued(self) -> int:
        with self._cursor() as db:
            return db.execute("SELECT count(*) FROM jobs WHERE status = 'queued'").fetchone()[0]

    def purge(self, now: float) -> int:
        with self._cursor() as db:
            return db.execute("DELETE FROM jobs WHERE expires_at <= ?", (now,)).rowcount

    def mark_seen(self, now: float) -> None:
        with self._cursor() as db:
            db.execute(
                "INSERT INTO meta (key, value) VALUES ('workers_seen', ?) ON CONFLICT (key) DO UPDATE SET "
                "value = max(value, excluded.value)",
                (now,),
            )

    def seen(self) -> float | None:
        with self._cursor() as db:
            row = db.execute("SELECT value FROM meta WHERE key = 'workers_seen'").fetchone()
        return None if row is None else row[0]


# Redis: a hash per job, a sorted set of queued ids (by ready time) and one of running ids (by lease
# expiry). Each change is one Lua script, so it is atomic; reindex() keeps the two sets in step.
_REINDEX = """
local function reindex(key, id)
    local status, ready_at, lease_until, expires_at =
        unpack(redis.call('HMGET', key, 'status', 'ready_at', 'lease_until', 'expires_at'))
    redis.call('ZREM', KEYS[2], id)
    redis.call('ZREM', KEYS[3], id)
    if status == 'queued' then redis.call('ZADD', KEYS[2], ready_at, id) end
    if status == 'running' then redis.call('ZADD', KEYS[3], lease_until, id) end
    if expires_at and expires_at ~= '' then
        redis.call('PEXPIREAT', key, math.floor(tonumber(expires_at) * 1000))
    else
        redis.call('PERSIST', key)
    end
end
local function set(key, first)
    for i = first, #ARGV, 2 do
        if ARGV[i + 1] == '' then redis.call('HDEL', key, ARGV[i])
        else redis.call('HSET', key, ARGV[i], ARGV[i + 1]) end
    end
end
"""
# KEYS: job hash, queued set, running set; ARGV: id, then field/value pairs
_CREATE = (
    _REINDEX
    + """
if redis.call('EXISTS', KEYS[1]) == 1 then return 0 end
set(KEYS[1], 2)
reindex(KEYS[1], ARGV[1])
return 1
"""
)
# ARGV: id, lease, expired before (a time or 'inf'), then field/value pairs
_UPDATE = (
    _REINDEX
    + """
local status, lease, lease_until = unpack(redis.call('HMGET', KEYS[1], 'status', 'lease', 'lease_until'))
if status ~= 'running' or lease ~= ARGV[2] then return 0 end
if ARGV[3] ~= 'inf' and tonumber(lease_until) >= tonumber(ARGV[3]) then return 0 end
set(KEYS[1], 4)
reindex(KEYS[1], ARGV[1])
return 1
"""
)
# KEYS: prefix, queued set, running set; ARGV: now, lease, lease_until, worker
_CLAIM = (
    _REINDEX
    + """
while true do
    local ids = redis.call('ZRANGEBYSCORE', KEYS[2], '-inf', ARGV[1], 'LIMIT', 0, 1)
    if #ids == 0 then return false end
    local id = ids[1]
    local key = KEYS[1] .. id
    if redis.call('HGET', key, 'status') == 'queued' then
        redis.call('HSET', key, 'status', 'running', 'lease', ARGV[2], 'lease_until', ARGV[3], 'worker', ARGV[4],
                   'updated', ARGV[1], 'stage', 'starting')
        redis.call('HDEL', key, 'progress')
        redis.call('HINCRBY', key, 'runs', 1)
        reindex(key, id)
        return redis.call('HGETALL', key)
    end
    redis.call('ZREM', KEYS[2], id)
end
"""
)
# KEYS: job hash, queued set, running set; ARGV: id, now, then field/value pairs
_RETRY = (
    _REINDEX
    + """
if redis.call('HGET', KEYS[1], 'status') ~= 'failed' then return 0 end
set(KEYS[1], 3)
reindex(KEYS[1], ARGV[1])
return 1
"""
)

# KEYS: the seen key; ARGV: now. The latest time any worker said it lives.
_SEEN = """
local seen = redis.call('GET', KEYS[1])
if not seen or tonumber(seen) < tonumber(ARGV[1]) then redis.call('SET', KEYS[1], ARGV[1]) end
"""


class RedisStore(Store):
    """Job records in Redis, shared by every API process and worker that names the same URL."""

    PREFIX = "owrt:job:"
    QUEUED, RUNNING, SEEN = "owrt:queued", "owrt:running", "owrt:workers_seen"
    CREATED = "owrt:created"  # every job id by creation time, for listings only (never for the queue)

    def __init__(self, url: str, ttl_s: float):
        import redis

        super().__init__(ttl_s)
        self._errors = (redis.ConnectionError, redis.TimeoutError, redis.BusyLoadingError, redis.ReadOnlyError, OSError)
        self.redis = redis.Redis.from_url(url, socket_timeout=5, socket_connect_timeout=2, health_check_interval=10)
        self._create, self._update, self._claim, self._retry, self._seen = (
            self.redis.register_script(s) for s in (_CREATE, _UPDATE, _CLAIM, _RETRY, _SEEN)
        )

    def close(self) -> None:
        self.redis.close()

    @contextlib.contextmanager
    def _guard(self):
        try:
            yield
        except self._errors as exc:
            raise StoreUnavailable(f"the Redis job store is unavailable: {exc}") from exc

    def _keys(self, job_id: str) -> list[str]:
        return [self.PREFIX + job_id, self.QUEUED, self.RUNNING]

    @staticmethod
    def _from_hash(raw: dict) -> dict:
        return _decode({k.decode(): v for k, v in raw.items()})

    @staticmethod
    def _pairs(changes: dict) -> list:
        return [
            x
            for k, v in _encode(changes).items()
            for x in (k, "" if v is None else repr(v) if isinstance(v, float) else v)
        ]  # '' deletes the field

    def get(self, job_id: str, now: float) -> dict | None:
        with self._guard():
            raw = self.redis.hgetall(self.PREFIX + job_id)
        return self._from_hash(raw) if raw else None

    def get_many(self, job_ids: list[str], now: float) -> list[dict | None]:
        """The records of ``job_ids`` in their order (None where absent: Redis expires records itself), in one
        round trip."""
        with self._guard():
            with self.redis.pipeline(transaction=False) as pipe:
                for job_id in job_ids:
                    pipe.hgetall(self.PREFIX + job_id)
                raws = pipe.execute()
        return [self._from_hash(raw) if raw else None for raw in raws]

    def create(self, job_id: str, kind: str, request: dict, now: float) -> tuple[dict, bool]:
        with self._guard():
            created = self._create(
                keys=self._keys(job_id), args=[job_id, *self._pairs(self.new_job(job_id, kind, request, now))]
            )
            if created:
                self.redis.zadd(self.CREATED, {job_id: now})
        return self.get(job_id, now), bool(created)

    def claim(self, worker: str, now: float, lease_s: float) -> dict | None:
        with self._guard():  # the record comes back with the claim: no second round trip to lose
            flat = self._claim(
                keys=[self.PREFIX, self.QUEUED, self.RUNNING],
                args=[repr(now), uuid.uuid4().hex, repr(now + lease_s), worker],
            )
        return None if not flat else _decode({k.decode(): v for k, v in zip(flat[::2], flat[1::2])})

    def update(self, job_id: str, lease: str, changes: dict, expired_before: float | None = None) -> bool:
        before = "inf" if expired_before is None else repr(expired_before)
        with self._guard():
            return bool(self._update(keys=self._keys(job_id), args=[job_id, lease, before, *self._pairs(changes)]))

    def expired(self, now: float) -> list[dict]:
        with self._guard():
            ids = self.redis.zrangebyscore(self.RUNNING, "-inf", f"({now!r}")
        return [s for s in (self.get(i.decode(), now) for i in ids) if s and s["status"] == "running"]

    def retry(self, job_id: str, now: float) -> bool:
        with self._guard():
            return bool(self._retry(keys=self._keys(job_id), args=[job_id, repr(now), *self._pairs(retried(now))]))

    def recent(self, now: float, limit: int) -> list[dict]:
        with self._guard():
            ids = [i.decode() for i in self.redis.zrevrange(self.CREATED, 0, limit - 1)]
        return [
            state for state in self.get_many(ids, now) if state
        ]  # an expired record's id stays until the next purge

    def queued(self) -> int:
        with self._guard():
            return self.redis.zcard(self.QUEUED)

    def purge(self, now: float) -> int:
        """Finished records carry a Redis expiry; this drops the listing's ids of those that expired."""
        with self._guard():
            ids = self.redis.zrange(self.CREATED, 0, -1)
            with self.redis.pipeline(transaction=False) as pipe:
                for job_id in ids:
                    pipe.exists(self.PREFIX + job_id.decode())
                alive = pipe.execute()
            gone = [i for i, exists in zip(ids, alive) if not exists]
            if gone:
                self.redis.zrem(self.CREATED, *gone)
        return len(gone)

    def mark_seen(self, now: float) -> None:
        with self._guard():
            self._seen(keys=[self.SEEN], args=[repr(now)])

    def seen(self) -> float | None:
        with self._guard():
            value = self.redis.get(self.SEEN)
        return None if value is None else float(value)


def open_store(data_dir: Path, redis_url: str | None, ttl_s: float) -> Store:
    """Redis when ``redis_url`` is set, else ``<data_dir>/jobs.sqlite3``."""
    return RedisStore(redis_url, ttl_s) if redis_url else SqliteStore(Path(data_dir) / "jobs.sqlite3", ttl_s)
