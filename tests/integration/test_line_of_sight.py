"""The exact line of sight (owrt.rt.los): every cell of a free-space map against the cell-mean Friis
and the pattern-weighted Friis, the point evaluator against Sionna's own PathSolver on real Monaco,
and a cell's value against the mean of the evaluator over a 32 x 32 sub-grid, shadow edges included.

Tolerances are the issue's: the free-space maps median <= 0.01 dB and max <= 0.05 dB (measured
before writing the test: median 5e-6, max 0.003 dB for the isotropic 2 km map); the evaluator within
0.05 dB of Sionna's path coefficients (float32 fields: measured below 1e-4 dB).
"""

import numpy as np
import pytest

from owrt import radio, radiomap, rt
from owrt.compile import compile_scene
from owrt.spec import make_spec
from tests.conftest import data_file
from tests.integration.test_antennas import tr38901_gain

C = 299_792_458.0
FREQUENCY_HZ = 3.5e9
CENTRE = {"latitude": 43.7360, "longitude": 7.4190}
TX_HEIGHT_M, RX_HEIGHT_M = 30.0, 1.5


def friis_mean_db(east, north, gain, sub=16, cell_m=10.0):
    """10 log10 of ``gain(dx, dy, dz)`` (offsets from the transmitter) averaged over a sub x sub grid of each cell."""
    offsets = ((np.arange(sub) + 0.5) / sub - 0.5) * cell_m
    total = np.zeros_like(east)
    for dx in offsets:
        for dy in offsets:
            total += gain(east + dx, north + dy, np.full_like(east, RX_HEIGHT_M - TX_HEIGHT_M))
    return 10 * np.log10(total / sub**2)


def isotropic(dx, dy, dz):
    return (C / FREQUENCY_HZ / (4 * np.pi)) ** 2 / (dx**2 + dy**2 + dz**2)


def sector(azimuth_deg, downtilt_deg):
    def gain(dx, dy, dz):
        d = np.stack([dx, dy, dz], axis=-1)
        distance = np.linalg.norm(d, axis=-1)
        d = d / distance[..., None]
        az, tilt = np.radians(azimuth_deg), np.radians(downtilt_deg)
        forward = np.array([np.sin(az) * np.cos(tilt), np.cos(az) * np.cos(tilt), -np.sin(tilt)])
        left = np.array([-np.cos(az), np.sin(az), 0.0])
        theta = np.arccos(np.clip(d @ np.cross(forward, left), -1, 1))
        phi = np.arctan2(d @ left, d @ forward)
        return (C / FREQUENCY_HZ / (4 * np.pi)) ** 2 / distance**2 * tr38901_gain(theta, phi)

    return gain


@pytest.fixture(scope="module")
def free_space(tmp_path_factory):
    spec = make_spec(**CENTRE, radius_m=2000.0, buildings="none", surfaces="none", terrain="none")
    return compile_scene(spec, cache_dir=tmp_path_factory.mktemp("free")).path


@pytest.mark.parametrize(
    ("pattern", "azimuth_deg", "downtilt_deg", "oracle"),
    [("iso", 0.0, 0.0, isotropic), ("tr38901", 200.0, 6.0, sector(200.0, 6.0))],
    ids=["isotropic", "sector"],
)
def test_free_space_at_2_km_is_friis_in_every_cell(free_space, pattern, azimuth_deg, downtilt_deg, oracle):
    """Every default (1e6 rays, 4 lattices, diffraction): a 4 km square of 10 m cells, 160,000 cells."""
    tx = {**CENTRE, "height_agl": TX_HEIGHT_M, "azimuth_deg": azimuth_deg, "downtilt_deg": downtilt_deg}
    request = radio.make_request([tx], frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, pattern=pattern)
    scene, radio_map = radio.solve(request, free_space)
    data = radiomap.raster(scene, radio_map)
    assert data.tags["line_of_sight"] == "exact"
    east, north = data.layout.grid().cell_centres()
    error = np.abs(data.values_db[0].ravel() - friis_mean_db(east, north, oracle))
    assert np.isfinite(error).all()  # every cell has a value
    assert np.median(error) <= 0.01 and error.max() <= 0.05, (np.median(error), error.max())
    assert radiomap.statistics(scene, radio_map)["line_of_sight"] == "exact"


@pytest.fixture(scope="module")
def monaco_1km(tmp_path_factory):
    spec = make_spec(
        **CENTRE,
        radius_m=1000.0,
        buildings=data_file("monaco/monaco-latest.osm.pbf"),
        terrain_source=data_file("monaco/N43E007.hgt.zip"),
    )
    return compile_scene(spec, cache_dir=tmp_path_factory.mktemp("monaco1km")).path


def receivers_on_the_ground(scene, count: int, seed: int = 5) -> np.ndarray:
    """``count`` points 1.5 m above the modelled ground, outside buildings, spread over the square."""
    from owrt import measurement

    rng = np.random.default_rng(seed)
    east, north = rng.uniform(-950, 950, (2, 4 * count))
    ground = rt.terrain_elevation(scene, east, north)
    frame = rt.scene_frame(scene)
    footprints = measurement.building_footprints(rt.scene_path(scene), frame)
    import shapely

    outside = ~shapely.contains_xy(footprints, east, north)
    return np.column_stack([east, north, ground + RX_HEIGHT_M])[outside][:count]


@pytest.mark.parametrize("pattern", ["iso", "tr38901"])
def test_the_evaluator_equals_sionnas_path_solver_at_points(monaco_1km, pattern):
    """Sionna's PathSolver, line of sight only, at 200 points of Monaco 1 km. Its receivers project
    the field on their antenna; a dual-polarized (VH) isotropic receiver takes all of it, as the radio
    map's ideal receiver does, so the two powers add up to the map's |h|^2."""
    import sionna.rt

    scene = rt.load_scene(monaco_1km)
    tilt = {"azimuth_deg": 200.0, "downtilt_deg": 6.0} if pattern == "tr38901" else {}
    tx = rt.add_transmitter(scene, "tx", **CENTRE, height_agl=TX_HEIGHT_M, pattern=pattern, **tilt)
    points = receivers_on_the_ground(scene, 200)
    scene.rx_array = sionna.rt.PlanarArray(num_rows=1, num_cols=1, pattern="iso", polarization="VH")
    for i, point in enumerate(points):
        scene.add(sionna.rt.Receiver(f"rx{i}", position=[float(c) for c in point]))
    scene.frequency = FREQUENCY_HZ
    paths = sionna.rt.PathSolver()(scene, max_depth=0, los=True, specular_reflection=False, refraction=False)
    real, imag = (np.asarray(part.numpy()) for part in paths.a)  # [rx, rx antenna, tx, tx antenna, path]
    sionna_gain = (real**2 + imag**2).sum(axis=(1, 2, 3, 4))
    ours, visible = rt.los.point_gain(scene, tx, points)
    assert 0.2 < visible.mean() < 0.95  # a real mix of seen and shadowed points
    np.testing.assert_array_equal(visible, sionna_gain > 0)
    difference = np.abs(10 * np.log10(ours[visible] / sionna_gain[visible]))
    assert difference.max() <= 0.05, difference.max()


def test_a_cells_value_is_the_mean_over_its_area_shadow_edges_included(monaco_1km):
    """A cell's line of sight against the mean of the same evaluator over 96 x 96 = 9,216 points per
    triangle, area-weighted over the cell's two triangles as the raster is: on 60 cells a shadow edge
    crosses (measured with FINE = 32: median 0.0039, p95 0.088, max 0.20 dB; bounds 1.5 x that; FINE
    = 48 gives 0.0025, 0.061, 0.083 for twice the time, 24 a max of 0.33) and on 30 open cells. A
    32 x 32 grid in plan is no oracle here: on Monaco's slopes plan and surface area weigh a cell's
    parts differently, and at an edge it is itself 0.1 dB off."""
    from owrt import measurement

    request = radio.make_request(
        [{**CENTRE, "height_agl": TX_HEIGHT_M}], frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, max_depth=0
    )
    scene, radio_map = radio.solve(request, monaco_1km)  # depth 0: the map is the direct path alone
    layout, mesh = measurement.load(monaco_1km, rt.surface_name(radio_map))
    values = radiomap.raster(scene, radio_map).values_db[0].ravel()
    corners = mesh.vertices[mesh.faces]
    area = np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1) / 2
    tx = scene.transmitters["tx0"]
    rng = np.random.default_rng(1)
    errors = {"edge": [], "open": []}
    for cell in rng.permutation(np.flatnonzero(~layout.in_building)):
        pair = slice(2 * cell, 2 * cell + 2)
        _, coarse = rt.los.sampled(scene, tx, corners[pair], 8)
        kind = "edge" if coarse.any() and not coarse.all() else "open" if coarse.all() else None
        if kind is None or len(errors[kind]) >= {"edge": 60, "open": 30}[kind]:
            continue
        dense = rt.los.sampled(scene, tx, corners[pair], 96)[0].mean(axis=1)
        reference = 10 * np.log10((dense * area[pair]).sum() / area[pair].sum())
        errors[kind].append(abs(values[cell] - reference))
        if len(errors["edge"]) == 60 and len(errors["open"]) == 30:
            break
    edge, open_ = np.array(errors["edge"]), np.array(errors["open"])
    assert len(edge) == 60 and len(open_) == 30
    assert np.median(edge) <= 0.006 and np.percentile(edge, 95) <= 0.13 and edge.max() <= 0.3, edge.max()
    assert open_.max() <= 0.01, open_.max()
