"""The tutorial runs end to end at test fidelity and draws its figures; the notebook matches the script."""

import os
import subprocess
import sys
from pathlib import Path

from PIL import Image

from tests.conftest import DATA, ROOT


def test_tutorial_script_runs_and_draws(tmp_path):
    env = {**os.environ, "OWRT_TUTORIAL_SAMPLES": "1e5", "OWRT_TUTORIAL_CELL_SIZE": "10", "OWRT_TUTORIAL_DEVICE": "cpu",
           "OWRT_TUTORIAL_OUT": str(tmp_path / "out"), "OWRT_SCENE_CACHE_ROOT": str(tmp_path / "cache"),
           "OWRT_TEST_DATA": str(DATA)}
    done = subprocess.run([sys.executable, str(ROOT / "docs" / "tutorial.py")], capture_output=True, text=True,
                          env=env, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    for label in ("uniform concrete", "flat terrain", "no buildings"):
        assert f"{label:18s} minus ITU: median" in done.stdout
    assert "the GeoTIFF agrees at that point" in done.stdout
    for name in ("preview.png", "cdf.png", "map.png", "environments.png"):
        with Image.open(tmp_path / "out" / name) as image:
            assert image.format == "PNG" and min(image.size) > 200
    assert len(list((tmp_path / "cache").glob("scene_*"))) == 4  # the four environments


def test_notebook_is_generated_from_the_script():
    done = subprocess.run([sys.executable, str(ROOT / "scripts" / "make_notebook.py"), "--check"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert Path(ROOT / "docs" / "tutorial.ipynb").stat().st_size > 1000
