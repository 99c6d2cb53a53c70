"""A single knife edge against ITU-R P.526 (section 4.1), through PathSolver and the radio map; mesh diffraction.

A vertical half-plane screen (x = 0, top edge 22 m, 380 m wide, reaching 400 m down) between a
transmitter 60 m west at 20 m and receivers east of it, 3.5 GHz, no ground. The screen is a
matched (relative permittivity 1) absorber: nothing reflects, nothing passes (refraction off),
as the Kirchhoff knife edge of P.526 assumes. Oracle: P.526 eq. (30), J(nu) from the Fresnel
integrals, on free space over the direct distance; nu from the path difference over the edge.
"""

import numpy as np
import pytest
from scipy.special import fresnel

from owrt import mesh_diffraction, rt
from owrt.compile import compile_scene
from owrt.errors import InvalidSpecError
from owrt.geometry.mesh import Mesh
from owrt.spec import make_spec
from owrt.writer import write_ply

FREQUENCY_HZ = 3.5e9
WAVELENGTH_M = 299_792_458.0 / FREQUENCY_HZ
EDGE_Z_M = 22.0
TX = np.array([-60.0, 0.0, 20.0])


@pytest.fixture(scope="module")
def screened(tmp_path_factory):
    """An owrt scene without ground or buildings, with the screen and the transmitter added."""
    import sionna.rt

    tmp = tmp_path_factory.mktemp("knife")
    spec = make_spec(43.736, 7.419, 200.0, buildings="none", surfaces="none", terrain="none")
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp).path)
    corners = np.array([[0, -190, -400], [0, 190, -400], [0, 190, EDGE_Z_M], [0, -190, EDGE_Z_M]], float)
    write_ply(tmp / "screen.ply", Mesh(corners, np.array([[0, 1, 2], [0, 2, 3]])))
    absorber = sionna.rt.RadioMaterial("matched-absorber", relative_permittivity=1.0, conductivity=0.0)
    scene.edit(add=[sionna.rt.SceneObject(fname=str(tmp / "screen.ply"), name="screen", radio_material=absorber)])
    lon, lat, _ = rt.scene_frame(scene).to_geographic(TX[0], TX[1], 0.0)
    rt.add_transmitter(scene, "tx", latitude=float(lat), longitude=float(lon), height_agl=TX[2])
    scene.frequency = FREQUENCY_HZ
    return scene


def p526_gain_db(rx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Free space over the direct path minus J(nu) (P.526 eq. 30), and nu (eq. 28 via the path difference)."""
    d = np.linalg.norm(rx - TX, axis=1)
    d1 = np.hypot(TX[0], EDGE_Z_M - TX[2])
    d2 = np.hypot(rx[:, 0], EDGE_Z_M - rx[:, 2])
    line_z = TX[2] + (rx[:, 2] - TX[2]) * (0 - TX[0]) / (rx[:, 0] - TX[0])
    nu = np.sign(EDGE_Z_M - line_z) * np.sqrt(4 * (d1 + d2 - d) / WAVELENGTH_M)
    s, c = fresnel(nu)  # scipy returns (S, C)
    j_db = -20 * np.log10(np.sqrt((1 - c - s) ** 2 + (c - s) ** 2) / 2)
    return 20 * np.log10(WAVELENGTH_M / (4 * np.pi * d)) - j_db, nu


def test_knife_edge_matches_p526(screened):
    import sionna.rt

    rx = np.array([[x, 0.0, z] for x in (60.0, 120.0) for z in np.linspace(8, 36, 15)])
    for i, position in enumerate(rx):
        screened.add(sionna.rt.Receiver(f"rx{i}", position=position.tolist()))
    paths = sionna.rt.PathSolver()(
        screened,
        max_depth=1,
        los=True,
        specular_reflection=False,
        diffuse_reflection=False,
        refraction=False,
        diffraction=True,
        edge_diffraction=True,
    )
    a = np.asarray(paths.a[0].numpy()) + 1j * np.asarray(paths.a[1].numpy())
    tau = np.asarray(paths.tau.numpy())
    field = np.sum(a[:, 0, 0, 0, :] * np.exp(-2j * np.pi * FREQUENCY_HZ * tau[:, 0, :]), axis=-1)  # coherent
    gain_db = 20 * np.log10(np.abs(field))
    oracle_db, nu = p526_gain_db(rx)
    error = np.abs(gain_db - oracle_db)
    assert nu.min() < -2 and nu.max() > 6, "lit region, shadow boundary and deep shadow are all sampled"
    # Sionna's UTD edge against Kirchhoff's: measured <= 0.07 dB for nu <= 1 (the lit-region ripple
    # included), growing with the diffraction angle to 0.8 dB at nu = 7
    assert error[nu <= 1].max() < 0.15, error[nu <= 1].max()
    assert error[nu > 1].max() < 1.0, error[nu > 1].max()
    # the oracle discriminates: without the edge (free space) the shadow is off by J(nu) > 13 dB
    assert np.all(
        np.abs(gain_db - 20 * np.log10(WAVELENGTH_M / (4 * np.pi * np.linalg.norm(rx - TX, axis=1))))[nu > 1] > 13
    )


def knife_edge_oracle_db(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P.526 eq. (30) at 3D points: the edge point is where the path over the edge (x = 0, z = 22 m)
    is shortest (it divides y in the ratio of the x distances); nu from the path difference."""
    edge_y = TX[1] + (points[:, 1] - TX[1]) * -TX[0] / (points[:, 0] - TX[0])
    edge = np.column_stack([np.zeros(len(points)), edge_y, np.full(len(points), EDGE_Z_M)])
    d = np.linalg.norm(points - TX, axis=1)
    excess = np.linalg.norm(edge - TX, axis=1) + np.linalg.norm(points - edge, axis=1) - d
    nu = np.sqrt(4 * excess / WAVELENGTH_M)  # every cell east of the screen below the edge line: shadow
    s, c = fresnel(nu)
    j_db = -20 * np.log10(np.sqrt((1 - c - s) ** 2 + (c - s) ** 2) / 2)
    return 20 * np.log10(WAVELENGTH_M / (4 * np.pi * d)) - j_db, nu


def test_knife_edge_through_the_radio_map(screened):
    """The radio map's diffracted field in the screen's shadow against P.526, every shadow cell
    within 1.5 dB. Only the diffracted path reaches a shadow cell, so the incoherent map and the
    oracle measure the same power.

    Sionna's diffraction estimator is Monte Carlo (points on the edges, directions on the Keller
    cone), so its noise is the larger error: one lattice on 20 m cells, median / p90 / max 0.57 /
    1.17 / 2.2 dB at 1e7 rays (Sionna's planar map the same), 0.40 / 0.80 / 1.26 dB at 3e7.
    """
    from owrt import radiomap

    radio_map = rt.compute_radio_map(
        screened,
        frequency_hz=FREQUENCY_HZ,
        cell_size_m=20.0,
        rx_height_m=15.0,
        samples_per_tx=3 * 10**7,
        lattices=1,
        max_depth=1,
        diffraction=True,
        edge_diffraction=True,
        specular_reflection=False,
        refraction=False,
    )
    data = radiomap.raster(screened, radio_map)
    x, y = data.layout.grid().cell_centres()
    shadow = (x > 20) & (np.abs(y) < 100)  # away from the screen's side edges at y = +-190 m
    points = np.column_stack([x, y, np.full(len(x), 15.0)])[shadow]
    oracle_db, nu = knife_edge_oracle_db(points)
    got_db = data.values_db[0].ravel()[shadow]
    assert nu.min() > 0.5 and nu.max() > 2.5, "the shadow from near the boundary to deep"
    error = np.abs(got_db - oracle_db)
    assert error.max() < 1.5 and np.median(error) < 0.6, (np.median(error), error.max())
    bias_db = 10 * np.log10(np.mean(10 ** (got_db / 10)) / np.mean(10 ** (oracle_db / 10)))
    assert abs(bias_db) < 0.5, bias_db
    # the oracle discriminates: free space over the direct path is J(nu) >= 8 dB above every shadow cell
    d = np.linalg.norm(points - TX, axis=1)
    assert np.all(20 * np.log10(WAVELENGTH_M / (4 * np.pi * d)) - got_db > 8)


def test_stock_sionna_still_loses_mesh_diffraction(screened):
    """Upstream watch: sionna-rt's own RadioMapSolver adds no diffracted field behind the screen on a
    mesh surface (docs/sionna-mesh-diffraction-bug.md). When this fails, upstream has fixed it:
    drop owrt.mesh_diffraction."""
    import sionna.rt

    options = dict(
        samples_per_tx=10**6,
        max_depth=1,
        los=True,
        specular_reflection=False,
        refraction=False,
        diffraction=True,
        edge_diffraction=True,
    )
    planar = sionna.rt.RadioMapSolver()(
        screened, center=[100, 0, 15], size=[160, 160], cell_size=[5, 5], orientation=[0, 0, 0], **options
    )
    surface = rt.measurement_surface(screened, cell_size_m=5.0, rx_height_m=15.0)
    east = np.asarray(surface.vertex_positions_buffer()).reshape(-1, 3)[:, 0]
    shadow = east[np.asarray(surface.faces_buffer()).reshape(-1, 3)].mean(axis=1) > 20
    stock = sionna.rt.RadioMapSolver()(screened, measurement_surface=surface, **options)
    fixed = mesh_diffraction.solver()(screened, measurement_surface=surface, **options)
    assert (np.asarray(planar.path_gain.numpy())[0] > 0).mean() > 0.9, "planar maps see the diffracted field"
    assert not (np.asarray(stock.path_gain.numpy())[0][shadow] > 0).any(), "stock mesh maps get none behind the screen"
    assert (np.asarray(fixed.path_gain.numpy())[0][shadow] > 0).mean() > 0.75  # measured 84 % of the triangles


def test_other_sionna_sources_are_refused(screened, monkeypatch):
    """The correction applies only to the source it was checked on; anything else refuses diffraction."""
    monkeypatch.setattr(mesh_diffraction, "CHECKED_SOURCES", {"2.2.0": "0" * 64})
    monkeypatch.setattr(mesh_diffraction, "_fixed", {})
    assert mesh_diffraction.solver() is None
    with pytest.raises(InvalidSpecError) as caught:
        rt.compute_radio_map(
            screened, frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, samples_per_tx=1000, diffraction=True
        )
    assert caught.value.field == "diffraction"
    rt.compute_radio_map(screened, frequency_hz=FREQUENCY_HZ, cell_size_m=10.0, samples_per_tx=1000, diffraction=False)


@pytest.fixture(scope="module")
def flat_monaco(tmp_path_factory):
    """Monaco's real buildings on flat ground, a transmitter 20 m up: Sionna's planar map applies."""
    from tests.conftest import MONACO, data_file

    spec = make_spec(**MONACO, buildings=data_file("monaco/monaco-latest.osm.pbf"), terrain="flat")
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path_factory.mktemp("flat")).path)
    rt.add_transmitter(scene, "tx", latitude=43.7365, longitude=7.4200, height_agl=20.0)
    return scene


def test_mesh_diffraction_matches_planar_on_flat_monaco(flat_monaco):
    """On flat ground the terrain-following surface is a plane, where Sionna's planar map already
    diffracts: owrt's map must cover the cells the planar map reaches, with the same values."""
    import drjit as dr
    import sionna.rt

    from owrt import radiomap

    options = dict(samples_per_tx=10**6, max_depth=1, seed=1, diffraction=True)
    threads = dr.thread_count()
    dr.set_thread_count(1)  # both maps on one thread: which wedge Sionna's diffraction keeps depends on it
    try:
        radio_map = rt.compute_radio_map(
            flat_monaco, frequency_hz=3.5e9, cell_size_m=5.0, lattices=1, line_of_sight="sampled", **options
        )
        data = radiomap.raster(flat_monaco, radio_map)
        mesh, outdoor = data.values_db[0].ravel(), ~data.layout.in_building
        planar = sionna.rt.RadioMapSolver()(
            flat_monaco, center=[0, 0, 1.5], size=[500, 500], cell_size=[5, 5], orientation=[0, 0, 0], **options
        )
        planar_gain = np.asarray(planar.path_gain.numpy())[0].ravel()  # evaluated here, on one thread
    finally:
        dr.set_thread_count(threads)
    with np.errstate(divide="ignore"):
        planar_db = 10 * np.log10(planar_gain)  # rows south to north, as owrt
    reached = outdoor & (planar_db > -120)
    # measured: 99.8 % of those cells covered, median 0.0007 dB; Sionna's own mesh map 74 %, the
    # visibility-ray fix alone 97.5 % (p95 6.8 dB)
    assert np.isfinite(mesh[reached]).mean() >= 0.99, np.isfinite(mesh[reached]).mean()
    both = np.isfinite(mesh) & np.isfinite(planar_db)
    assert np.median(np.abs(mesh[both] - planar_db[both])) <= 0.2
