"""The per-cell uncertainty band and the rays-per-cell warning, on Monaco's real scene."""

import warnings

import numpy as np
import pytest

from owrt import radiomap, rt
from owrt.errors import OwrtWarning
from owrt.writer import read_ply

TX = {"latitude": 43.7365, "longitude": 7.4200, "height_agl": 20.0}


@pytest.fixture(scope="module")
def scene(monaco_bounded_dir):
    loaded = rt.load_scene(monaco_bounded_dir)
    rt.add_transmitter(loaded, "tx", **TX)
    return loaded


def test_the_band_covers_the_error_against_a_finer_reference(scene):
    """1e6 rays over 8 lattices against one 2e7-ray lattice (its own noise is about a fifth of the
    map's), 10 m cells, no diffraction. Measured: 92 % of the cells covered in both lie within
    2 sigma (with diffraction 84 %: docs/speed-vs-error.md)."""
    common = dict(frequency_hz=3.5e9, cell_size_m=10.0, max_depth=3, diffraction=False)
    reference = radiomap.raster(
        scene,
        rt.compute_radio_map(scene, samples_per_tx=2 * 10**7, lattices=1, seed=7, **common, line_of_sight="sampled"),
    )
    assert reference.sigma_db is None, "one lattice has no spread to tell"
    data = radiomap.raster(
        scene, rt.compute_radio_map(scene, samples_per_tx=10**6, lattices=8, seed=1, **common, line_of_sight="sampled")
    )
    value, sigma, truth = data.values_db[0], data.sigma_db[0], reference.values_db[0]
    assert np.array_equal(np.isfinite(sigma), np.isfinite(value))
    both = np.isfinite(value) & np.isfinite(truth)
    error_w = np.abs(10 ** (value[both] / 10) - 10 ** (truth[both] / 10))
    sigma_w = 10 ** (value[both] / 10) * sigma[both] * np.log(10) / 10  # dB back to linear (delta method)
    assert np.mean(error_w <= 2 * sigma_w) >= 0.88
    assert np.mean(error_w <= 0.5 * sigma_w) < 0.6, "the band is not simply wide"
    assert 0.1 < np.median(sigma[both]) < 3.0


def test_too_few_rays_warn_with_the_expected_rays_per_cell(scene, monaco_bounded_dir):
    """samples_per_tx=1 gives cells 20-28 dB above any physical value: it must say so. The expected
    direct rays per cell are checked against the solid angle of each cell from the stored surface."""
    with pytest.warns(OwrtWarning, match="expects") as caught:
        rt.compute_radio_map(
            scene,
            frequency_hz=3.5e9,
            cell_size_m=10.0,
            samples_per_tx=1000,
            max_depth=1,
            lattices=1,
            line_of_sight="sampled",
        )
    message = str(caught[0].message)
    stated = float(message.split("expects ")[1].split(" ")[0])
    mesh = read_ply(monaco_bounded_dir / "measurement" / "surface_c10p0m_h1p5m" / "surface.ply")
    corners = mesh.vertices[mesh.faces]
    tx = np.array(rt.transmitters(scene)[0]["position_m"])
    offset = corners.mean(axis=1) - tx
    area_normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]) / 2
    solid_angle = np.abs(np.sum(area_normal * offset, axis=1)) / np.linalg.norm(offset, axis=1) ** 3
    per_cell = (solid_angle[0::2] + solid_angle[1::2]) * 1000 / (4 * np.pi)
    data = radiomap.raster(
        scene,
        rt.compute_radio_map(
            scene,
            frequency_hz=3.5e9,
            cell_size_m=10.0,
            samples_per_tx=10**6,
            max_depth=0,
            lattices=1,
            diffraction=False,
            line_of_sight="sampled",
        ),
    )
    expected = np.median(per_cell[~data.layout.in_building])
    assert stated == pytest.approx(expected, rel=0.05)  # printed to two digits
    assert "samples_per_tx >=" in message
    with warnings.catch_warnings():
        warnings.simplefilter("error", OwrtWarning)  # enough rays: no warning
        rt.compute_radio_map(
            scene,
            frequency_hz=3.5e9,
            cell_size_m=10.0,
            samples_per_tx=10**5,
            max_depth=0,
            lattices=1,
            diffraction=False,
            line_of_sight="sampled",
        )


def test_lattices_are_distinct_and_sum_to_the_rays():
    sizes = rt.lattice_sizes(10**6, 8)
    assert sum(sizes) == 10**6 and len(set(sizes)) == 8
    assert max(sizes) / min(sizes) == pytest.approx(1.175 / 0.825, rel=1e-4)  # 5 % apart, centred on N / 8
    with pytest.raises(Exception) as caught:
        rt.lattice_sizes(100, 8)
    assert caught.value.field == "lattices"
