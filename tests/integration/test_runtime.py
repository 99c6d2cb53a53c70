"""Process-level behaviour: no Mitsuba on import, the alias package, variant selection."""

import subprocess
import sys

import pytest

from owrt import rt
from owrt.errors import InvalidSpecError
from tests.conftest import liverpool_options


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_import_owrt_loads_no_mitsuba():
    done = run(
        "import sys, owrt, owrt.compile, owrt.cli; print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('mitsuba', 'drjit', 'sionna')))"
    )
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr


def test_alias_package():
    from openworld_radio_twin import rt as alias

    assert alias is rt
    assert alias.load_scene is rt.load_scene


def test_conflicting_variant_is_a_clear_error():
    done = run(
        "import mitsuba as mi; mi.set_variant('scalar_rgb')\n"
        "from owrt import rt\n"
        "from owrt.errors import SolverError\n"
        "assert rt.select_device('auto') == 'scalar_rgb'\n"
        "try:\n    rt.select_device('cpu')\nexcept SolverError as e:\n    print(e)\n"
    )
    assert done.returncode == 0, done.stderr
    assert "llvm_ad_mono_polarized" in done.stdout and "'scalar_rgb' is already set" in done.stdout


def test_unknown_device_names_the_field():
    with pytest.raises(InvalidSpecError) as caught:
        rt.select_device("gpu")
    assert caught.value.field == "device"


def test_load_scene_compiles_from_a_place(scene_cache):
    scene = rt.load_scene(cache_dir=scene_cache, device="cpu", **liverpool_options())
    assert "terrain-ground" in scene.objects
    assert rt.scene_path(scene).parent == scene_cache.resolve()
    assert rt.terrain_elevation(scene, [10.0, -100.0], [0.0, 200.0]).tolist() == [0.0, 0.0]
    with pytest.raises(InvalidSpecError, match="path"):
        rt.load_scene(rt.scene_path(scene), terrain="flat")


def test_the_api_process_loads_no_renderer(tmp_path):
    done = run(
        "import sys\n"
        "from pathlib import Path\n"
        "from service.app import create_app\n"
        "from service.settings import Settings\n"
        f"create_app(Settings(data_dir=Path({str(tmp_path)!r})))\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('mitsuba', 'drjit', 'sionna')))"
    )
    assert done.returncode == 0 and done.stdout.strip() == "[]", done.stderr
