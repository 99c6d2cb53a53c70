"""Every cell answered: the profile model where the rays cannot say anything, and each cell's source.

Oracles: the exact knife edge (Fresnel integrals) for ITU-R P.526's J(nu) and for a wall across
the path; Friis and the incoherent two-ray sum over flat ITU ground (the slab coefficient of
test_analytic, written independently of Sionna's) on a square of 2 km radius; the buildings' own
heights and the terrain for the raster the profiles are read from.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import shapely
from scipy.special import fresnel

from owrt import measurement, radio, radiomap, rt
from owrt.compile import compile_scene
from owrt.errors import InvalidSpecError
from owrt.rt import profile
from owrt.spec import make_spec
from tests.integration.helpers import buildings
from tests.integration.test_analytic import C, medium_dry_ground_slab

FREQUENCY_HZ = 3.5e9
WAVELENGTH_M = C / FREQUENCY_HZ
CENTRE = {"latitude": 43.736, "longitude": 7.419}


def exact_knife_edge_db(nu):
    """-20 log10 |E / E0| behind an ideal knife edge: |(1 - C - S) + j (C - S)| / 2, Fresnel integrals of nu."""
    s, c = fresnel(nu)
    return -20 * np.log10(np.hypot(1 - c - s, c - s) / 2)


def friis(distance_m):
    return (WAVELENGTH_M / (4 * np.pi * distance_m)) ** 2


def test_knife_edge_loss_is_p526_within_its_approximation():
    nu = np.linspace(-0.78, 10, 5000)
    error = np.abs(profile.knife_edge_loss_db(nu) - exact_knife_edge_db(nu))
    assert error.max() < 0.13, error.max()  # eq. (31) against the integral: 0.123 dB at most (nu = 4.6)
    assert profile.knife_edge_loss_db(np.array([-0.79, -5.0])).tolist() == [0.0, 0.0]


@pytest.fixture(scope="module")
def free_space(tmp_path_factory):
    spec = make_spec(**CENTRE, radius_m=250.0, buildings="none", surfaces="none", terrain="none")
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path_factory.mktemp("free")).path)
    transmitter = rt.add_transmitter(scene, "tx", **CENTRE, height_agl=20.0)
    scene.frequency = FREQUENCY_HZ
    return scene, transmitter


def test_a_wall_across_the_path_is_the_exact_knife_edge(free_space):
    """A wall 30 m high, 0.5 m thick, 100 m east of a transmitter 20 m up: every receiver behind it
    (1.5 m up, 30-140 m beyond it, up to 100 m off the axis) gets Friis times the exact knife edge
    loss of its own path, within 0.35 dB (eq. (31)'s 0.12 dB and the wall's thickness)."""
    scene, transmitter = free_space
    spacing, wall_m = 0.25, 100.0
    axis = np.arange(-250.0, 250.0 + spacing / 2, spacing)
    top = np.full((axis.size, axis.size), profile.NOTHING_M)
    top[:, np.abs(axis - wall_m) <= spacing + 1e-9] = 30.0
    raster = profile.Heights(-250.0, spacing, top, None, np.full(top.shape, -1), [])
    east, north = (a.ravel() for a in np.meshgrid(np.arange(130.0, 241.0, 10.0), np.arange(-100.0, 101.0, 20.0)))
    receivers = np.column_stack([east, north, np.full(east.size, 1.5)])
    gain = profile.rest_gain(scene, transmitter, raster, receivers, np.zeros(east.size, bool))
    horizontal = np.hypot(east, north)
    d1 = horizontal * wall_m / east  # where each path crosses the wall
    clearance = 30.0 - (20.0 + (1.5 - 20.0) * d1 / horizontal)
    nu = clearance * np.sqrt(2 * horizontal / (WAVELENGTH_M * d1 * (horizontal - d1)))
    oracle = friis(np.hypot(horizontal, 18.5)) * 10 ** (-exact_knife_edge_db(nu) / 10)
    error = np.abs(10 * np.log10(gain / oracle))
    assert nu.min() > 1.0 and error.max() < 0.35, (nu.min(), error.max())


def two_ray(east, north, tx_height_m, rx_height_m):
    """Incoherent two-ray path gain over flat medium dry ground, V: direct plus |R|^2 times the image path."""
    horizontal_sq = east**2 + north**2
    d1 = np.sqrt(horizontal_sq + (tx_height_m - rx_height_m) ** 2)
    d2 = np.sqrt(horizontal_sq + (tx_height_m + rx_height_m) ** 2)
    reflection = medium_dry_ground_slab(np.arcsin((tx_height_m + rx_height_m) / d2), "V", FREQUENCY_HZ)
    return friis(d1) + np.abs(reflection) ** 2 * friis(d2)


def cell_mean_db(gain, east, north, cell_m=10.0, sub=4):
    offsets = ((np.arange(sub) + 0.5) / sub - 0.5) * cell_m
    return 10 * np.log10(sum(gain(east + dx, north + dy) for dx in offsets for dy in offsets) / sub**2)


def test_flat_ground_at_2_km_is_two_ray_in_every_cell(tmp_path):
    """Terrain "flat", no buildings, radius 2 km, 10 m cells, the transmitter 30 m up at the centre,
    every default. Measured: no cell empty, 100 % inside the incoherent band, median 0.000 / p95
    0.000 / max 1.17 dB against the two-ray cell mean (the profile model answers 95 % of the cells;
    the ray-traced ones near the transmitter carry the lattice noise: p95 0.51 dB)."""
    spec = make_spec(**CENTRE, radius_m=2000.0, buildings="none", surfaces="none", terrain="flat",
                     terrain_resolution_m=10.0)  # fmt: skip
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", **CENTRE, height_agl=30.0)
    radio_map = rt.compute_radio_map(scene, frequency_hz=FREQUENCY_HZ, cell_size_m=10.0)
    data = radiomap.raster(scene, radio_map)
    values, sigma = data.values_db[0].ravel().astype(float), data.sigma_db[0].ravel().astype(float)
    east, north = (a.ravel() for a in data.layout.grid().cell_centres())
    assert np.isfinite(values).all() and np.isfinite(sigma).all()
    friis_db = cell_mean_db(lambda e, n: friis(np.sqrt(e**2 + n**2 + 28.5**2)), east, north)
    inside = (values >= friis_db - 0.1 - 2 * sigma) & (values <= friis_db + 3.1 + 2 * sigma)
    assert inside.mean() >= 0.99, inside.mean()
    error = np.abs(values - cell_mean_db(lambda e, n: two_ray(e, n, 30.0, 1.5), east, north))
    assert np.median(error) <= 0.3 and np.percentile(error, 95) <= 1.5, (np.median(error), np.percentile(error, 95))
    sources = data.sources[0].ravel()
    assert (sources == rt.PROFILE_MODEL).mean() > 0.9 and set(np.unique(sources)) <= {1, 2, rt.PROFILE_MODEL}
    figures = radiomap.statistics(scene, radio_map)["bands"]["tx"]
    assert figures["valued_fraction"] == 1.0 and sum(figures["sources"].values()) == pytest.approx(1.0)
    assert rt.radio_map_run(radio_map)["profile_cells"] == int((sources == rt.PROFILE_MODEL).sum())


def test_the_profiles_are_read_from_the_scene(monaco_dir):
    """The height raster's top is each building's roof inside its footprint (1 m in from its walls) and
    the ground elsewhere (1 m out), where the terrain is each ground class's surface."""
    scene = rt.load_scene(monaco_dir)
    frame = rt.scene_frame(scene)
    raster = profile.heights(scene, 250.0, 2.0, lambda e, n: rt.terrain_elevation(scene, e, n))
    axis = raster.origin_m + raster.spacing_m * np.arange(raster.top_m.shape[0])
    east, north = (a.ravel() for a in np.meshgrid(axis, axis))
    top, ground = raster.top_m.ravel(), raster.ground_m.ravel()
    points = shapely.points(east, north)
    footprints, _, tops = measurement.building_volumes(monaco_dir, frame)
    roofs = np.full(east.size, -np.inf)
    for footprint, roof in zip(footprints, tops):
        inside = shapely.contains(shapely.buffer(footprint, -1.0), points)
        roofs[inside] = np.maximum(roofs[inside], roof)
    under = np.isfinite(roofs)  # above a roof only where a narrow part (a bridge: 6 nodes) passes over it
    assert under.sum() > 1000 and (np.abs(top[under] - roofs[under]) < 0.01).mean() > 0.999
    assert (top[under] > roofs[under] - 0.01).all()
    clear = ~shapely.intersects(shapely.buffer(shapely.union_all(footprints), 1.0), points)
    assert clear.sum() > 1000 and np.abs(top[clear] - ground[clear]).max() < 0.01
    assert len(buildings(monaco_dir)) == len(footprints)
    material = raster.material.ravel()
    assert (material[clear] >= 0).all() and (material[under] == -1).all()  # terrain outside, a building inside
    water = [m.name for m in raster.materials].index("itu_wet_ground")  # the harbour's corner is water
    assert (material[clear] == water).mean() > 0.005


def test_auto_rays_follow_the_cube_law(tmp_path):
    """samples_per_tx="auto" on flat ground (250 m radius, 10 m cells, the transmitter 20 m up): the
    farthest cell, a corner, expects N A (h_tx - h_rx) / (4 pi d^3) direct rays, so N is AUTO_RAYS
    times 4 pi d^3 / (A (h_tx - h_rx)); the map then has no profile cell, and says what it chose."""
    spec = make_spec(**CENTRE, radius_m=250.0, buildings="none", surfaces="none", terrain="flat",
                     terrain_resolution_m=10.0)  # fmt: skip
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", **CENTRE, height_agl=20.0)
    radio_map = rt.compute_radio_map(
        scene, frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, samples_per_tx="auto", diffraction=False
    )
    run = rt.radio_map_run(radio_map)
    corner = np.sqrt(2 * 245.0**2 + 18.5**2)
    oracle = rt.AUTO_RAYS * 4 * np.pi * corner**3 / (100.0 * 18.5)
    assert run["samples_per_tx_asked"] == "auto" and run["samples_per_tx"] == pytest.approx(oracle, rel=0.01)
    assert run["expected_direct_rays_fewest_cell"] == pytest.approx(rt.AUTO_RAYS, rel=0.01)
    assert run["profile_cells"] == 0 and (rt.radio_map_sources(radio_map) != rt.PROFILE_MODEL).all()
    with pytest.raises(InvalidSpecError, match="samples_per_tx.*or 'auto'"):
        rt.compute_radio_map(scene, frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, samples_per_tx="many")
    request = radio.make_request([{**CENTRE, "height_agl": 20.0}], frequency_hz=FREQUENCY_HZ, samples_per_tx="auto")
    assert radio.make_request(**json.loads(json.dumps(request.arguments()))) == request
    with pytest.raises(InvalidSpecError, match=r"samples_per_tx: must be a whole number .* or 'auto'"):
        radio.make_request([{**CENTRE, "height_agl": 20.0}], frequency_hz=FREQUENCY_HZ, samples_per_tx="all")
