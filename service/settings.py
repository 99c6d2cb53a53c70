"""Service settings: read once at the edge (``from_env``), then passed down explicitly.

:class:`Settings` holds validated values and reads nothing; :meth:`Settings.from_env` reads the
``OWRT_SERVICE_<FIELD>`` variables through pydantic-settings. NaN and infinities are refused, and so
are limits, sizes and periods that are not positive.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError
from pydantic_settings import BaseSettings, NoDecode, PydanticBaseSettingsSource, SettingsConfigDict, SettingsError

from owrt.errors import InvalidSpecError
from owrt.sources.network import NetworkSources

PREFIX = "OWRT_SERVICE_"
# the network sources' numbers that must be above 0, and those that must not be below it
NETWORK_POSITIVE = ("overpass_timeout_s", "terrain_source_resolution_m", "http_max_concurrency")
NETWORK_NOT_NEGATIVE = ("terrain_tiles_max_zoom", "http_retries", "http_backoff_s")


class Settings(BaseModel):
    """Where the service keeps its data, which queue it uses, and its limits.

    ``data_dir`` holds the scene cache, artifacts and the embedded SQLite queue; with a
    ``redis_url`` the queue and job states live in Redis so that several machines share them.
    ``source_dir`` is the only place request-named local source files may come from.
    """

    model_config = ConfigDict(frozen=True, allow_inf_nan=False, extra="forbid")

    data_dir: Path = Path(".cache/service")
    redis_url: str | None = None
    host: str = "127.0.0.1"
    port: int = Field(8000, ge=1, le=65535)
    api_keys: Annotated[tuple[str, ...], NoDecode] = ()  # OWRT_SERVICE_API_KEYS is comma-separated
    source_dir: Path | None = None
    network: NetworkSources = NetworkSources()
    max_radius_m: float = Field(2000.0, gt=0)
    max_cells: int = Field(250_000, gt=0)
    max_samples_per_tx: int = Field(10**8, gt=0)
    max_transmitters: int = Field(16, gt=0)
    max_points: int = Field(10_000, gt=0)  # a points job's receivers: 1,000 cost 8-65 s here (benchmarks/points.py)
    max_queue: int = Field(1000, gt=0)  # a plan adds a job per site
    max_plan_sites: int = Field(500, gt=0)
    max_plan_radius_m: float = Field(10_000.0, gt=0)
    # 2,000 a side; the API holds a plan's bands and colours in memory for its map page
    max_plan_cells: int = Field(4_000_000, gt=0)
    plan_poll_s: float = Field(1.0, gt=0)  # a plan waiting for its sites looks again this often
    heartbeat_s: float = Field(1.0, gt=0)  # a worker renews its job's lease this often
    stale_after_s: float = Field(15.0, gt=0)  # the lease: a job whose worker was silent this long is queued again
    max_attempts: int = Field(3, gt=0)
    retry_after_s: int = Field(5, ge=0)
    poll_s: float = Field(0.2, gt=0)  # an idle worker looks for jobs this often
    max_job_s: float = Field(6 * 3600.0, gt=0)  # a job still running after this is stopped and fails (a hung engine)
    record_ttl_s: float = Field(7 * 86400.0, gt=0)  # finished job records are forgotten after this
    # a {z}/{x}/{y} raster tile URL the map page draws under the scene; none: no request leaves the page
    basemap_url: str | None = None
    basemap_attribution: str | None = None  # shown on the map with that basemap (its provider's terms usually ask)
    # ... and those with an "auto" layer after this: a new submit takes the newest release
    auto_ttl_s: float = Field(86400.0, gt=0)
    # the engine's solver threads, set once at its start; none: every core. 1: bit-identical maps for one seed
    solver_threads: int | None = Field(None, gt=0)

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value):
        return tuple(key.strip() for key in value.split(",") if key.strip()) if isinstance(value, str) else value

    @field_validator("network")
    @classmethod
    def _check_network(cls, value: NetworkSources) -> NetworkSources:
        for name in NETWORK_POSITIVE + NETWORK_NOT_NEGATIVE:
            number, positive = getattr(value, name), name in NETWORK_POSITIVE
            if not math.isfinite(number) or number < 0 or (positive and number == 0):
                rule = "above 0" if positive else "of at least 0"
                raise PydanticCustomError("network", f"must be a finite number {rule}", {"name": name, "value": number})
        return value

    @classmethod
    def from_env(cls, **overrides) -> Settings:
        """Settings from ``OWRT_SERVICE_<FIELD>`` variables (also the fields of the network sources, and
        ``API_KEYS`` comma-separated or ``API_KEYS_FILE``), then ``overrides``; a bad value names its variable."""
        try:
            values = dict(_Environment(**overrides))
        except SettingsError as exc:  # OWRT_SERVICE_NETWORK, the one variable pydantic-settings decodes as JSON
            raise InvalidSpecError(f"{PREFIX}NETWORK", str(exc)) from None
        except ValidationError as exc:
            error = exc.errors()[0]
            context = error.get("ctx", {})
            name, value = str(context.get("name", error["loc"][-1])), context.get("value", error["input"])
            field = name if error["loc"][0] in overrides else f"{PREFIX}{name.upper()}"
            raise InvalidSpecError(field, f"{error['msg']}, got {str(value)[:40]!r}") from None
        return cls(**values)

    @property
    def scene_dir(self) -> Path:
        return self.data_dir / "scenes"

    @property
    def artifact_dir(self) -> Path:
        return self.data_dir / "artifacts"


class _Environment(Settings, BaseSettings):
    """:class:`Settings` as pydantic-settings reads them: keyword arguments first, then the keys file, the
    ``OWRT_SERVICE_<FIELD>`` variables and the network sources' variables (an empty value sets nothing)."""

    model_config = SettingsConfigDict(env_prefix=PREFIX, env_ignore_empty=True, frozen=True, allow_inf_nan=False)

    @classmethod
    def settings_customise_sources(
        cls, settings_cls, init_settings, env_settings, dotenv_settings, file_secret_settings
    ):
        return init_settings, _Source(settings_cls, _keys_file), env_settings, _Source(settings_cls, _network)


class _Source(PydanticBaseSettingsSource):
    """A settings source whose values ``read()`` gives."""

    def __init__(self, settings_cls, read):
        super().__init__(settings_cls)
        self.read = read

    def get_field_value(self, field, field_name):  # abstract in the base class; __call__ does the work
        return None, field_name, False

    def __call__(self) -> dict:
        return self.read()


def _keys_file() -> dict:
    """``api_keys`` from the file ``OWRT_SERVICE_API_KEYS_FILE`` names, one per line."""
    if not (path := _variable("api_keys_file")):
        return {}
    try:
        return {"api_keys": read_keys(Path(path))}
    except OSError as exc:
        raise InvalidSpecError(f"{PREFIX}API_KEYS_FILE", f"cannot read {path}: {exc.strerror}") from None


def _network() -> dict:
    """The network sources' fields, read flat as ``OWRT_SERVICE_<NAME>`` like the service's own."""
    values = {f.name: _variable(f.name) for f in dataclasses.fields(NetworkSources) if _variable(f.name)}
    return {"network": values} if values else {}


def _variable(name: str) -> str:
    """``OWRT_SERVICE_<NAME>``, stripped ("" when unset)."""
    return os.environ.get(f"{PREFIX}{name.upper()}", "").strip()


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
