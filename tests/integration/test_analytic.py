"""Radio maps against closed forms: free space (Friis) and flat ITU ground (two-ray with Fresnel).

Sionna's RadioMapSolver sums ray-tube powers incoherently, so the two-ray oracle is
(lambda / 4 pi)^2 (1 / d1^2 + |Gamma|^2 / d2^2), with Gamma the Fresnel coefficient of the
ITU-R P.2040 medium-dry-ground half-space at the grazing angle (the 0.2 m slab is lossy
enough, about 5 Np/m at 1.8 GHz and 14 Np/m at 3.5 GHz, that its back face adds little).
Free space is also checked at 28 GHz and flat ground at 1.8 and 6 GHz.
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


def solve(tmp_path, terrain: str, polarization: str, frequency_hz: float = FREQUENCY_HZ):
    spec = make_spec(43.736, 7.419, 100.0, buildings="none", surfaces="none", terrain=terrain, terrain_resolution_m=5.0)
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", latitude=43.736, longitude=7.419, height_agl=TX_HEIGHT_M, polarization=polarization)
    radio_map = rt.compute_radio_map(scene, frequency_hz=frequency_hz, cell_size=5.0, height=RX_HEIGHT_M,
                                     samples_per_tx=SAMPLES, max_depth=3, seed=7)
    data = radiomap.raster(scene, radio_map)
    east, north = data.layout.grid().cell_centres()
    return data.values_db[0].ravel(), east, north


def medium_dry_ground_fresnel(grazing_rad, polarization, frequency_hz=FREQUENCY_HZ):
    """ITU-R P.2040 medium dry ground: eta' = 15 f^-0.1, sigma = 0.035 f^1.63 S/m (f in GHz)."""
    f_ghz = frequency_hz / 1e9
    epsilon = 15.0 * f_ghz**-0.1 - 1j * 0.035 * f_ghz**1.63 / (2 * np.pi * frequency_hz * EPSILON_0)
    root = np.sqrt(epsilon - np.cos(grazing_rad) ** 2)
    s = np.sin(grazing_rad)
    return (epsilon * s - root) / (epsilon * s + root) if polarization == "V" else (s - root) / (s + root)


@pytest.mark.parametrize("frequency_hz", [3.5e9, 28e9])  # mid-band and millimetre wave
def test_free_space_matches_friis(tmp_path, frequency_hz):
    values_db, east, north = solve(tmp_path, "none", "V", frequency_hz)
    d = np.sqrt(east**2 + north**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
    friis_db = 20 * np.log10(C / frequency_hz / (4 * np.pi * d))
    covered = np.isfinite(values_db)
    assert covered.mean() == 1.0
    error = np.abs(values_db - friis_db)
    # 1e7 rays give a few hundred hits per 5 m cell: Monte Carlo noise ~0.05 dB; measured median 0.01 dB
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 95) < 0.3, np.percentile(error, 95)


@pytest.mark.parametrize(("polarization", "frequency_hz"), [("V", 3.5e9), ("H", 3.5e9), ("V", 6e9), ("H", 1.8e9)])
def test_flat_ground_matches_two_ray(tmp_path, polarization, frequency_hz):
    values_db, east, north = solve(tmp_path, "flat", polarization, frequency_hz)
    horizontal = np.sqrt(east**2 + north**2)
    d1 = np.sqrt(horizontal**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
    d2 = np.sqrt(horizontal**2 + (TX_HEIGHT_M + RX_HEIGHT_M) ** 2)
    grazing = np.arcsin((TX_HEIGHT_M + RX_HEIGHT_M) / d2)

    def two_ray_db(pol):
        gamma = medium_dry_ground_fresnel(grazing, pol, frequency_hz)
        return 10 * np.log10((C / frequency_hz / (4 * np.pi)) ** 2 * (1 / d1**2 + np.abs(gamma) ** 2 / d2**2))

    assert np.isfinite(values_db).all()
    error = np.abs(values_db - two_ray_db(polarization))
    assert np.median(error) < 0.05, np.median(error)
    assert np.percentile(error, 95) < 0.3, np.percentile(error, 95)
    # the other polarization's Fresnel coefficient misses by far more: the oracle discriminates
    other = "H" if polarization == "V" else "V"
    assert np.median(np.abs(values_db - two_ray_db(other))) > 1.0
