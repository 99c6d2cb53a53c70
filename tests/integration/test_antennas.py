"""A 3GPP TR 38.901 sector through owrt against the analytic pattern-weighted Friis, in free space.

Oracle: TR 38.901 Table 7.3-1 (8 dBi peak, 65 degree half-power beamwidths, 30 dB front-to-back and
side-lobe limits), at the zenith and azimuth angles of each direction in the antenna's own frame:
boresight at the azimuth (degrees from north, clockwise) and the downtilt (below the horizon). The
receiver is isotropic. Sionna's radio map takes the power of the field at the receiver whatever its
direction of polarization: with the cos^2 projection of the tilted antenna's theta direction onto the
receiver's (up to 0.085 dB at 8 degrees, sideways) the 8 degree maps came out 0.065 dB above the
oracle on average, without it 0.000, so the oracle has none. As in test_analytic.py the oracle is
each cell's mean over a sub-grid, and the rays are one lattice: the error is lattice noise.
"""

import numpy as np
import pytest

from owrt import radiomap, rt
from owrt.compile import compile_scene
from owrt.spec import make_spec
from tests.integration.test_analytic import C, cell_mean_db

FREQUENCY_HZ = 3.5e9
TX_HEIGHT_M, RX_HEIGHT_M = 30.0, 1.5
CELL_M, RADIUS_M, SAMPLES = 5.0, 100.0, 4 * 10**6
# |error dB| median, p95, max over the 1,600 cells: measured 0.0122-0.0124, 0.083-0.085, 0.271-0.285 over the
# six sectors below; bounds 1.5 x that, rounded up (a sign error in the tilt costs dB, the x-from-east azimuth 3+ dB)
BOUNDS_DB = (0.019, 0.13, 0.43)


def tr38901_gain(theta, phi):
    """TR 38.901 Table 7.3-1, linear: zenith angle theta and azimuth phi in radians in the antenna frame."""
    vertical = -np.minimum(12 * ((np.degrees(theta) - 90) / 65) ** 2, 30)
    horizontal = -np.minimum(12 * (np.degrees(phi) / 65) ** 2, 30)
    return 10 ** ((-np.minimum(-(vertical + horizontal), 30) + 8) / 10)


def antenna_angles(directions, azimuth_deg, downtilt_deg):
    """(zenith, azimuth) in radians in the frame of an antenna turned to ``azimuth_deg`` and ``downtilt_deg``
    of unit ``directions`` [..., 3] (east, north, up)."""
    az, tilt = np.radians(azimuth_deg), np.radians(downtilt_deg)
    forward = np.array([np.sin(az) * np.cos(tilt), np.cos(az) * np.cos(tilt), -np.sin(tilt)])
    left = np.array([-np.cos(az), np.sin(az), 0.0])
    up = np.cross(forward, left)
    return np.arccos(np.clip(directions @ up, -1, 1)), np.arctan2(directions @ left, directions @ forward)


def sector_gain(east, north, azimuth_deg, downtilt_deg):
    """Path gain of an isotropic V receiver at (east, north, RX_HEIGHT_M) from the sector at (0, 0, TX_HEIGHT_M)."""
    d = np.stack([east, north, np.full_like(east, RX_HEIGHT_M - TX_HEIGHT_M)], axis=-1)
    distance = np.linalg.norm(d, axis=-1)
    theta, phi = antenna_angles(d / distance[..., None], azimuth_deg, downtilt_deg)
    return (C / FREQUENCY_HZ / (4 * np.pi)) ** 2 / distance**2 * tr38901_gain(theta, phi)


@pytest.fixture(scope="module")
def empty_scene(tmp_path_factory):
    spec = make_spec(
        43.736, 7.419, RADIUS_M, buildings="none", surfaces="none", terrain="none", terrain_resolution_m=CELL_M
    )
    return compile_scene(spec, cache_dir=tmp_path_factory.mktemp("antennas")).path


@pytest.mark.parametrize("downtilt_deg", [0.0, 8.0])
@pytest.mark.parametrize("azimuth_deg", [0.0, 90.0, 200.0])
def test_a_tr38901_sector_follows_its_pattern(empty_scene, azimuth_deg, downtilt_deg):
    scene = rt.load_scene(empty_scene)
    rt.add_transmitter(
        scene,
        "sector",
        latitude=43.736,
        longitude=7.419,
        height_agl=TX_HEIGHT_M,
        pattern="tr38901",
        azimuth_deg=azimuth_deg,
        downtilt_deg=downtilt_deg,
    )
    radio_map = rt.compute_radio_map(
        scene,
        frequency_hz=FREQUENCY_HZ,
        cell_size_m=CELL_M,
        rx_height_m=RX_HEIGHT_M,
        samples_per_tx=SAMPLES,
        max_depth=0,
        seed=1,
        diffraction=False,
        lattices=1,
        line_of_sight="sampled",
    )
    data = radiomap.raster(scene, radio_map)
    values = data.values_db[0].ravel().astype(float)
    east, north = (a.ravel() for a in data.layout.grid().cell_centres())
    oracle = cell_mean_db(lambda e, n: sector_gain(e, n, azimuth_deg, downtilt_deg), east, north, CELL_M)
    assert np.isfinite(values).all()
    error = np.abs(values - oracle)
    stats = np.median(error), np.percentile(error, 95), error.max()
    assert all(a < b for a, b in zip(stats, BOUNDS_DB)), stats
    # the boresight is where the map peaks, and a pattern turned by the x-from-east convention is far off
    wrong = cell_mean_db(lambda e, n: sector_gain(e, n, (90.0 - azimuth_deg) % 360, downtilt_deg), east, north, CELL_M)
    if (90.0 - azimuth_deg) % 360 != azimuth_deg:
        assert np.median(np.abs(values - wrong)) > 3.0
    [tx] = rt.transmitters(scene)
    assert (tx["pattern"], tx["azimuth_deg"], tx["downtilt_deg"]) == ("tr38901", azimuth_deg, downtilt_deg)


def test_one_antenna_per_scene_and_a_callers_own_arrays_are_kept(empty_scene):
    import sionna.rt

    own = rt.load_scene(empty_scene)
    own.tx_array = own.rx_array = sionna.rt.PlanarArray(num_rows=2, num_cols=2, pattern="dipole", polarization="H")
    rt.add_transmitter(own, "mine", latitude=43.736, longitude=7.419, height_agl=10.0)
    assert own.tx_array.num_ant == 4 and rt.transmitters(own)[0]["pattern"] == "custom"
    scene = rt.load_scene(empty_scene)
    rt.add_transmitter(scene, "a", latitude=43.736, longitude=7.419, height_agl=10.0, pattern="tr38901")
    with pytest.raises(rt.InvalidSpecError) as refused:
        rt.add_transmitter(scene, "b", latitude=43.736, longitude=7.4195, height_agl=10.0, pattern="iso")
    assert refused.value.field == "pattern" and "tr38901" in str(refused.value)
    for field, value in (("azimuth_deg", 360.0), ("downtilt_deg", -91.0), ("pattern", "yagi"), ("polarization", "X")):
        with pytest.raises(rt.InvalidSpecError) as refused:
            rt.add_transmitter(
                rt.load_scene(empty_scene), "c", latitude=43.736, longitude=7.419, height_agl=10.0, **{field: value}
            )
        assert refused.value.field == field


@pytest.mark.parametrize("downtilt_deg", [0.0, 8.0])
@pytest.mark.parametrize("azimuth_deg", [0.0, 90.0, 200.0])
def test_the_far_fields_pattern_gain_is_tr38901(azimuth_deg, downtilt_deg):
    """``los.pattern_gain`` (the far field's antenna, without a scene) against TR 38.901 Table 7.3-1 in
    1,000 random directions (the pattern's own power in the world frame: float32, 1e-4 dB)."""
    from owrt.rt import los

    rt.select_device("cpu")
    directions = np.random.default_rng(7).normal(size=(1000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    theta, phi = antenna_angles(directions, azimuth_deg, downtilt_deg)
    gain = los.pattern_gain("tr38901", "V", azimuth_deg, downtilt_deg, directions)
    np.testing.assert_allclose(10 * np.log10(gain), 10 * np.log10(tr38901_gain(theta, phi)), atol=1e-3)
