"""Settings from the environment: today's variable names and formats, and bad values refused at start,
naming their variable."""

import dataclasses
import os
import pickle
import subprocess
import sys

import pytest

from owrt.errors import InvalidSpecError
from owrt.sources.network import NetworkSources
from service.settings import Settings
from tests.conftest import ROOT

REFUSED = [
    ("MAX_RADIUS_M", "nan"),
    ("MAX_RADIUS_M", "inf"),
    ("MAX_RADIUS_M", "-1"),
    ("MAX_CELLS", "0"),
    ("HEARTBEAT_S", "-inf"),
    ("HTTP_BACKOFF_S", "NaN"),  # a network source's field
    ("HTTP_MAX_CONCURRENCY", "0"),
]


@pytest.mark.parametrize(("name", "value"), REFUSED)
def test_non_finite_and_non_positive_values_are_refused_naming_the_variable(monkeypatch, name, value):
    monkeypatch.setenv(f"OWRT_SERVICE_{name}", value)
    with pytest.raises(InvalidSpecError) as caught:
        Settings.from_env()
    assert caught.value.field == f"OWRT_SERVICE_{name}"
    assert value in str(caught.value)


def test_owrt_serve_refuses_a_nan_limit_at_start(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("OWRT_SERVICE_")}
    for value in ("nan", "inf", "-1"):
        refused = subprocess.run(
            [str(ROOT / ".venv" / "bin" / "owrt"), "serve", "--data-dir", str(tmp_path)],
            capture_output=True,
            text=True,
            timeout=60,
            env={**env, "OWRT_SERVICE_MAX_RADIUS_M": value},
        )
        assert refused.returncode == 2 and "OWRT_SERVICE_MAX_RADIUS_M" in refused.stderr, refused.stderr


def test_api_keys_comma_separated_or_from_a_file(monkeypatch, tmp_path):
    monkeypatch.setenv("OWRT_SERVICE_API_KEYS", "first, second,,third")
    assert Settings.from_env().api_keys == ("first", "second", "third")
    keys = tmp_path / "keys"
    keys.write_text("# one per line\nfrom-file\n\nother\n")
    monkeypatch.setenv("OWRT_SERVICE_API_KEYS_FILE", str(keys))
    assert Settings.from_env().api_keys == ("from-file", "other")  # the file wins, as before
    assert Settings.from_env(api_keys=("given",)).api_keys == ("given",)  # and keyword arguments win over both
    monkeypatch.setenv("OWRT_SERVICE_API_KEYS_FILE", str(tmp_path / "missing"))
    with pytest.raises(InvalidSpecError) as caught:
        Settings.from_env()
    assert caught.value.field == "OWRT_SERVICE_API_KEYS_FILE"


def test_keyword_settings_read_no_environment_and_cross_a_spawn(monkeypatch, tmp_path):
    monkeypatch.setenv("OWRT_SERVICE_PORT", "9001")
    monkeypatch.setenv("OWRT_SERVICE_OVERPASS_URL", "http://127.0.0.1:9/overpass")
    settings = Settings(data_dir=tmp_path, redis_url="redis://127.0.0.1:1/0")
    assert settings.port == 8000 and settings.network == NetworkSources()
    from_env = Settings.from_env(data_dir=str(tmp_path))
    assert type(from_env) is Settings and from_env.data_dir == tmp_path and from_env.port == 9001
    assert from_env.network == dataclasses.replace(NetworkSources(), overpass_url="http://127.0.0.1:9/overpass")
    assert pickle.loads(pickle.dumps(from_env)) == from_env
    with pytest.raises(ValueError):
        Settings(max_radius_m=float("nan"))


def test_the_cli_imports_the_service_only_to_hand_over():
    loaded = subprocess.run(
        [
            sys.executable,
            "-c",
            "import sys, owrt.cli; print(sorted(m for m in sys.modules if m.startswith('service')))",
        ],
        capture_output=True,
        text=True,
        check=True,
    )
    assert loaded.stdout.strip() == "[]"
