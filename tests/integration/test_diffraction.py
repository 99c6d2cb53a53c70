"""A single knife edge against ITU-R P.526 (section 4.1), and what diffraction radio maps lack.

A vertical half-plane screen (x = 0, top edge 22 m, 380 m wide, reaching 400 m down) between a
transmitter 60 m west at 20 m and receivers east of it, 3.5 GHz, no ground. The screen is a
matched (relative permittivity 1) absorber: nothing reflects, nothing passes (refraction off),
as the Kirchhoff knife edge of P.526 assumes. Oracle: P.526 eq. (30), J(nu) from the Fresnel
integrals, on free space over the direct distance; nu from the path difference over the edge.
"""

import numpy as np
import pytest
from scipy.special import fresnel

from owrt import rt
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
    paths = sionna.rt.PathSolver()(screened, max_depth=1, los=True, specular_reflection=False,
                                   diffuse_reflection=False, refraction=False, diffraction=True, edge_diffraction=True)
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
    assert np.all(np.abs(gain_db - 20 * np.log10(WAVELENGTH_M / (4 * np.pi * np.linalg.norm(rx - TX, axis=1))))[nu > 1] > 13)


def test_diffraction_maps_are_refused_because_mesh_surfaces_get_none(screened):
    """Sionna RT 2.2 adds diffraction to planar maps only; when this fails, lift owrt's refusal."""
    import sionna.rt

    with pytest.raises(InvalidSpecError) as caught:
        rt.compute_radio_map(screened, frequency_hz=FREQUENCY_HZ, cell_size=5.0, samples_per_tx=1000, diffraction=True)
    assert caught.value.field == "diffraction"
    options = dict(samples_per_tx=10**6, max_depth=1, los=True, specular_reflection=False, refraction=False,
                   diffraction=True, edge_diffraction=True)
    planar = sionna.rt.RadioMapSolver()(screened, center=[100, 0, 15], size=[160, 160], cell_size=[5, 5],
                                        orientation=[0, 0, 0], **options)
    surface = rt.measurement_surface(screened, cell_size=5.0, height=15.0)
    mesh = sionna.rt.RadioMapSolver()(screened, measurement_surface=surface, **options)
    east = np.asarray(surface.vertex_positions_buffer()).reshape(-1, 3)[:, 0]
    cell_east = east[np.asarray(surface.faces_buffer()).reshape(-1, 3)].mean(axis=1)
    shadow = cell_east > 20
    assert (np.asarray(planar.path_gain.numpy())[0] > 0).mean() > 0.9, "planar maps see the diffracted field"
    assert not (np.asarray(mesh.path_gain.numpy())[0][shadow] > 0).any(), "mesh maps get none behind the screen"
