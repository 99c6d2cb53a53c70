"""Radio maps against closed forms: free space (Friis) and flat ITU ground (two-ray with Fresnel).

Sionna's RadioMapSolver sums ray-tube powers incoherently, so the two-ray oracle is
(lambda / 4 pi)^2 (1 / d1^2 + |Gamma|^2 / d2^2), with Gamma the Fresnel coefficient of the
ITU-R P.2040 medium-dry-ground half-space at the grazing angle (the 0.2 m slab is lossy
enough at 3.5 GHz, about 14 Np/m, that its back face adds nothing).
"""

import numpy as np
import pytest

from owrt import radiomap, rt
from owrt.compile import compile_scene
from owrt.spec import make_spec

FREQUENCY_HZ = 3.5e9
TX_HEIGHT_M, RX_HEIGHT_M = 20.0, 1.5
SAMPLES = 10**7
EPSILON_0 = 8.854187817e-12
C = 299_792_458.0


def solve(tmp_path, terrain: str, polarization: str):
    spec = make_spec(43.736, 7.419, 100.0, buildings="none", surfaces="none", terrain=terrain, terrain_resolution_m=5.0)
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", latitude=43.736, longitude=7.419, height_agl=TX_HEIGHT_M, polarization=polarization)
    radio_map = rt.compute_radio_map(scene, frequency_hz=FREQUENCY_HZ, cell_size=5.0, height=RX_HEIGHT_M,
                                     samples_per_tx=SAMPLES, max_depth=3, seed=7)
    data = radiomap.raster(scene, radio_map)
    east, north = data.layout.grid().cell_centres()
    return data.values_db[0].ravel(), east, north


def medium_dry_ground_fresnel(grazing_rad, polarization):
    f_ghz = FREQUENCY_HZ / 1e9
    epsilon = 15.0 * f_ghz**-0.1 - 1j * 0.035 * f_ghz**1.63 / (2 * np.pi * FREQUENCY_HZ * EPSILON_0)
    root = np.sqrt(epsilon - np.cos(grazing_rad) ** 2)
    s = np.sin(grazing_rad)
    return (epsilon * s - root) / (epsilon * s + root) if polarization == "V" else (s - root) / (s + root)


def test_free_space_matches_friis(tmp_path):
    values_db, east, north = solve(tmp_path, "none", "V")
    d = np.sqrt(east**2 + north**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
    friis_db = 20 * np.log10(C / FREQUENCY_HZ / (4 * np.pi * d))
    covered = np.isfinite(values_db)
    assert covered.mean() == 1.0
    error = np.abs(values_db - friis_db)
    # 1e7 rays give a few hundred hits per 5 m cell: Monte Carlo noise ~0.05 dB; measured median 0.01 dB
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 95) < 0.3, np.percentile(error, 95)


@pytest.mark.parametrize("polarization", ["V", "H"])
def test_flat_ground_matches_two_ray(tmp_path, polarization):
    values_db, east, north = solve(tmp_path, "flat", polarization)
    horizontal = np.sqrt(east**2 + north**2)
    d1 = np.sqrt(horizontal**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
    d2 = np.sqrt(horizontal**2 + (TX_HEIGHT_M + RX_HEIGHT_M) ** 2)
    grazing = np.arcsin((TX_HEIGHT_M + RX_HEIGHT_M) / d2)

    def two_ray_db(pol):
        gamma = medium_dry_ground_fresnel(grazing, pol)
        return 10 * np.log10((C / FREQUENCY_HZ / (4 * np.pi)) ** 2 * (1 / d1**2 + np.abs(gamma) ** 2 / d2**2))

    assert np.isfinite(values_db).all()
    error = np.abs(values_db - two_ray_db(polarization))
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 95) < 0.3, np.percentile(error, 95)
    # the other polarization's Fresnel coefficient misses by far more: the oracle discriminates
    other = "H" if polarization == "V" else "V"
    assert np.median(np.abs(values_db - two_ray_db(other))) > 1.0
