"""Service settings: read once at the edge (``from_env``), then passed down explicitly."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from owrt.sources.network import NetworkSources


@dataclasses.dataclass(frozen=True)
class Settings:
    """Where the service keeps its data, which queue it uses, and its limits.

    ``data_dir`` holds the scene cache, artifacts and the embedded SQLite queue; with a
    ``redis_url`` the queue and job states live in Redis so that several machines share them.
    ``source_dir`` is the only place request-named local source files may come from.
    """

    data_dir: Path = Path(".cache/service")
    redis_url: str | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    api_keys: tuple[str, ...] = ()
    source_dir: Path | None = None
    network: NetworkSources = NetworkSources()
    max_radius_m: float = 2000.0
    max_cells: int = 250_000
    max_samples_per_tx: int = 10**8
    max_transmitters: int = 16
    max_queue: int = 100
    heartbeat_s: float = 1.0  # a worker renews its job's lease this often
    stale_after_s: float = 15.0  # the lease: a job whose worker was silent this long is queued again
    max_attempts: int = 3
    retry_after_s: int = 5
    poll_s: float = 0.2  # an idle worker looks for jobs this often
    record_ttl_s: float = 7 * 86400.0  # finished job records are forgotten after this
    auto_ttl_s: float = 86400.0  # ... and those with an "auto" layer after this: a new submit takes the newest release

    @classmethod
    def from_env(cls, **overrides) -> "Settings":
        """Settings from ``OWRT_SERVICE_*`` variables, then ``overrides``."""
        env = os.environ
        values: dict = {}
        if "OWRT_SERVICE_DATA_DIR" in env:
            values["data_dir"] = Path(env["OWRT_SERVICE_DATA_DIR"])
        if env.get("OWRT_SERVICE_REDIS_URL"):
            values["redis_url"] = env["OWRT_SERVICE_REDIS_URL"]
        if env.get("OWRT_SERVICE_API_KEYS"):
            values["api_keys"] = tuple(k.strip() for k in env["OWRT_SERVICE_API_KEYS"].split(",") if k.strip())
        if env.get("OWRT_SERVICE_API_KEYS_FILE"):
            values["api_keys"] = read_keys(Path(env["OWRT_SERVICE_API_KEYS_FILE"]))
        if env.get("OWRT_SERVICE_SOURCE_DIR"):
            values["source_dir"] = Path(env["OWRT_SERVICE_SOURCE_DIR"])
        for name, cast in (("host", str), ("port", int), ("max_radius_m", float), ("max_cells", int),
                           ("max_samples_per_tx", int), ("max_queue", int), ("stale_after_s", float),
                           ("heartbeat_s", float), ("retry_after_s", int), ("max_attempts", int), ("poll_s", float),
                           ("record_ttl_s", float), ("auto_ttl_s", float)):
            key = f"OWRT_SERVICE_{name.upper()}"
            if key in env:
                values[name] = cast(env[key])
        network = {}
        for field in dataclasses.fields(NetworkSources):
            key = f"OWRT_SERVICE_{field.name.upper()}"
            if key in env:
                kind = type(getattr(NetworkSources(), field.name))
                network[field.name] = env[key].lower() in ("1", "true", "yes") if kind is bool else (
                    env[key] if kind in (str, type(None)) else kind(env[key]))
        if network:
            values["network"] = NetworkSources(**network)
        return cls(**{**values, **overrides})

    @property
    def scene_dir(self) -> Path:
        return self.data_dir / "scenes"

    @property
    def artifact_dir(self) -> Path:
        return self.data_dir / "artifacts"


def read_keys(path: Path) -> tuple[str, ...]:
    """API keys from a file, one per line (blank lines and # comments ignored)."""
    lines = (line.strip() for line in path.read_text().splitlines())
    return tuple(line for line in lines if line and not line.startswith("#"))


def is_loopback(host: str) -> bool:
    import ipaddress

    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"

