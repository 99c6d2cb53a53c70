"""Service settings: read once at the edge (``from_env``), then passed down explicitly."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from owrt.errors import InvalidSpecError
from owrt.sources.network import NetworkSources

PREFIX = "OWRT_SERVICE_"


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
    max_queue: int = 1000  # a plan adds a job per site
    max_plan_sites: int = 500
    max_plan_radius_m: float = 10_000.0
    max_plan_cells: int = 4_000_000  # 2,000 a side; the API holds a plan's bands and colours in memory for its map page
    plan_poll_s: float = 1.0  # a plan waiting for its sites looks again this often
    heartbeat_s: float = 1.0  # a worker renews its job's lease this often
    stale_after_s: float = 15.0  # the lease: a job whose worker was silent this long is queued again
    max_attempts: int = 3
    retry_after_s: int = 5
    poll_s: float = 0.2  # an idle worker looks for jobs this often
    max_job_s: float = 6 * 3600.0  # a job still running after this is stopped and fails (a hung engine)
    record_ttl_s: float = 7 * 86400.0  # finished job records are forgotten after this
    basemap_url: str | None = (
        None  # a {z}/{x}/{y} raster tile URL the map page draws under the scene; none: no request leaves the page
    )
    basemap_attribution: str | None = (
        None  # shown on the map with that basemap (its provider's terms usually ask for it)
    )
    auto_ttl_s: float = 86400.0  # ... and those with an "auto" layer after this: a new submit takes the newest release

    @classmethod
    def from_env(cls, **overrides) -> Settings:
        """Settings from ``OWRT_SERVICE_<FIELD>`` variables (also the fields of the network sources, and
        ``API_KEYS`` comma-separated or ``API_KEYS_FILE``), then ``overrides``; a bad value names its variable."""
        values = _fields_from_env(cls)
        network = _fields_from_env(NetworkSources)
        values.pop("network", None)
        if network:
            values["network"] = NetworkSources(**network)
        if os.environ.get(f"{PREFIX}API_KEYS_FILE"):
            values["api_keys"] = read_keys(Path(os.environ[f"{PREFIX}API_KEYS_FILE"]))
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


def _fields_from_env(kind) -> dict:
    """The dataclass fields of ``kind`` that ``OWRT_SERVICE_<NAME>`` sets (an empty value sets nothing),
    parsed by each field's annotation."""
    values = {}
    for field in dataclasses.fields(kind):
        name = f"{PREFIX}{field.name.upper()}"
        text = os.environ.get(name, "").strip()
        if not text:
            continue
        base = str(field.type).split("|")[0].strip().split("[")[0]
        try:
            if base == "tuple":
                values[field.name] = tuple(item.strip() for item in text.split(",") if item.strip())
            elif base == "bool":
                values[field.name] = {"1": True, "true": True, "yes": True, "0": False, "false": False, "no": False}[
                    text.lower()
                ]
            else:
                values[field.name] = {"Path": Path, "int": int, "float": float}.get(base, str)(text)
        except (KeyError, ValueError):
            raise InvalidSpecError(name, f"must be of type {base}, got {text[:40]!r}") from None
    return values
