"""The tutorial runs end to end at test fidelity and draws its figures, as a script and in a real Jupyter
kernel; the notebook matches the script, has cell ids, and a missing data folder is named clearly."""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import nbformat
from nbclient import NotebookClient
from PIL import Image

from tests.conftest import DATA, ROOT

FIGURES = ("preview.png", "cdf.png", "map.png", "environments.png")


def _test_fidelity(tmp_path) -> dict:
    return {
        "OWRT_TUTORIAL_SAMPLES": "1e5",
        "OWRT_TUTORIAL_CELL_SIZE": "10",
        "OWRT_TUTORIAL_DEVICE": "cpu",
        "OWRT_TUTORIAL_OUT": str(tmp_path / "out"),
        "OWRT_SCENE_CACHE_ROOT": str(tmp_path / "cache"),
        "OWRT_TEST_DATA": str(DATA),
    }


def test_tutorial_script_runs_and_draws(tmp_path):
    env = {**os.environ, **_test_fidelity(tmp_path)}
    done = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "tutorial.py")], capture_output=True, text=True, env=env, cwd=ROOT
    )
    assert done.returncode == 0, done.stderr[-3000:]
    for label in ("uniform concrete", "flat terrain", "no buildings"):
        assert f"{label:18s} minus ITU: median" in done.stdout
    assert "the GeoTIFF agrees at that point" in done.stdout
    for name in FIGURES:
        with Image.open(tmp_path / "out" / name) as image:
            assert image.format == "PNG" and min(image.size) > 200
    assert len(list((tmp_path / "cache").glob("scene_*"))) == 4  # the four environments


def test_notebook_runs_in_a_jupyter_kernel_with_inline_figures(tmp_path, monkeypatch):
    # A kernel spec for this very interpreter (the project's venv), found through JUPYTER_PATH.
    spec = tmp_path / "jupyter" / "kernels" / "owrt-venv"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(
        json.dumps(
            {
                "argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
                "display_name": "owrt venv",
                "language": "python",
            }
        )
    )
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    for key, value in _test_fidelity(tmp_path).items():
        monkeypatch.setenv(key, value)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a cell without an id warns (MissingIDFieldWarning)
        notebook = nbformat.read(ROOT / "docs" / "tutorial.ipynb", as_version=4)
        nbformat.validate(notebook)
    ids = [cell["id"] for cell in notebook.cells]
    assert len(set(ids)) == len(ids) == len(notebook.cells)

    notebook.cells.append(nbformat.v4.new_code_cell("import sys; print('kernel python:', sys.executable)"))
    NotebookClient(
        notebook, kernel_name="owrt-venv", timeout=600, resources={"metadata": {"path": str(ROOT / "docs")}}
    ).execute()  # raises on a cell error

    outputs = [output for cell in notebook.cells if cell.cell_type == "code" for output in cell.outputs]
    assert not [output for output in outputs if output.output_type == "error"]
    images = [output for output in outputs if "image/png" in output.get("data", {})]
    assert len(images) == len(FIGURES)  # each figure inline, once
    text = "".join(output.get("text", "") for output in outputs)
    assert f"kernel python: {sys.executable}" in text
    assert "the GeoTIFF agrees at that point" in text
    for name in FIGURES:
        assert (tmp_path / "out" / name).stat().st_size > 1000  # and still written to its file
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        nbformat.validate(notebook)


def test_tutorial_without_data_names_owrt_test_data(tmp_path):
    env = {key: value for key, value in os.environ.items() if key != "OWRT_TEST_DATA"}
    done = subprocess.run(
        [sys.executable, str(ROOT / "docs" / "tutorial.py")],
        capture_output=True,
        text=True,
        env={**env, "OWRT_TUTORIAL_OUT": str(tmp_path / "out")},
        cwd=tmp_path,
    )
    assert done.returncode != 0
    assert "StopIteration" not in done.stderr
    assert "set OWRT_TEST_DATA" in done.stderr, done.stderr[-3000:]
    assert str((tmp_path / "../shared/data").resolve()) in done.stderr


def test_notebook_is_generated_from_the_script():
    done = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "make_notebook.py"), "--check"], capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    assert Path(ROOT / "docs" / "tutorial.ipynb").stat().st_size > 1000
