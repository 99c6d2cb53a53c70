"""Same inputs and seed: byte-identical scene directories and GeoTIFFs, across processes."""

import subprocess
import sys

from tests.conftest import ROOT, data_file

SCRIPT = """
import sys
from owrt import radiomap, rt
from owrt.compile import compile_scene
from owrt.spec import make_spec
out = sys.argv[1]
spec = make_spec(43.7360, 7.4190, 150.0, buildings=sys.argv[2], terrain_source=sys.argv[3], terrain_resolution_m=2.0)
scene = rt.load_scene(compile_scene(spec, cache_dir=out + "/scenes").path, device="cpu")
rt.set_threads(1)  # bit-identical maps: one solver thread for the process
rt.add_transmitter(scene, "tx", latitude=43.7365, longitude=7.4200, height_agl=20.0)
radio_map = rt.compute_radio_map(scene, frequency_hz=3.5e9, cell_size_m=5.0, samples_per_tx=300_000, seed=5)
radiomap.write_geotiff(scene, radio_map, out + "/map.tif", metric="rss")
"""


def test_two_processes_write_identical_bytes(tmp_path):
    outputs = []
    for name in ("a", "b"):
        out = tmp_path / name
        out.mkdir()
        subprocess.run(
            [
                sys.executable,
                "-c",
                SCRIPT,
                str(out),
                str(data_file("monaco/monaco-latest.osm.pbf")),
                str(data_file("monaco/N43E007.hgt.zip")),
            ],
            check=True,
            cwd=ROOT,
        )
        [scene] = (out / "scenes").glob("scene_*")
        files = {p.relative_to(scene): p.read_bytes() for p in sorted(scene.rglob("*")) if p.is_file()}
        outputs.append((scene.name, files, (out / "map.tif").read_bytes()))
    (name_a, files_a, tif_a), (name_b, files_b, tif_b) = outputs
    assert name_a == name_b
    assert files_a.keys() == files_b.keys() and len(files_a) > 8
    assert [p for p in files_a if files_a[p] != files_b[p]] == []
    assert tif_a == tif_b
