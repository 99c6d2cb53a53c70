"""Radio maps against closed forms: free space (Friis) and flat ITU ground (two-ray), asserting the
median, 95th percentile and maximum of |error dB| over every cell, at a 100 m and a 250 m square
(radius; sides 200 m and 500 m), and the lattice-noise law behind those bounds on a 500 m square.

Oracles. Sionna's RadioMapSolver sums ray-tube powers incoherently, so flat ground is
(lambda / 4 pi)^2 (1 / d1^2 + |R|^2 / d2^2), with R the reflection coefficient of the slab owrt
writes: ITU-R P.2040 medium dry ground, THICKNESS_M = 0.2 m thick (P.2040-4 eqs. (43a), (44)), at
the grazing angle. The half-space Fresnel coefficient used here before is within 0.005 dB of it
at 3.5 and 6 GHz but 0.2 dB off under the transmitter at 1.8 GHz, where the back face still
returns about e^-2 of the amplitude. The solver estimates each cell's mean power (hits x tube
solid angle / cos / area; the raster area-weights the two triangles), so the oracle is the mean
over an 8 x 8 sub-grid of the 5 m cell (within 0.001 dB of 16 x 16); the centre value is
0.05 dB high under the transmitter, which was most of the error there.

No cell is left out. An incoherent two-ray sum is the sum of two positive terms and has no nulls
(a coherent one would, and near a null the dB error is unbounded, so it would need an exclusion
rule); both oracles hold at every cell of these squares, so every cell must be covered and enters
the statistics. Nothing here diffracts but the rim of the flat square (with diffraction=True the
medians and p95 agree within 0.001 dB and the max within 0.03 dB, at up to twice the solve time),
so the solves pass diffraction=False.

Error model: Sionna shoots a fixed Fibonacci lattice of ray directions (seeds 1, 2 and 7 give the
same median and p95 to three digits); a cell's value is its hit count times a weight, so its error
is the lattice's count discrepancy over the cell's solid angle. A 5 m cell at distance d expects
n = N A (h_tx - h_rx) / (4 pi d^3) direct rays (N rays, A = 25 m^2), and the median |error dB| is
1.1-2.0 n^-3/4 from n = 1 to n > 4096 (measured on the 500 m square, 1e7 rays, one lattice;
test_lattice_noise_follows_rays_per_cell). The 250 m square's far cells get (250/100)^3 = 16
times fewer rays than the 100 m square's, 16^(3/4) = 8 times the error: medians 0.0071 and
0.061 dB measured. So accuracy is a matter of rays per cell, and a bound holds for one square.

Bounds (BOUNDS) are 1.5 times the worst value measured over the six configurations below and over
seven lattices (N = 0.95e7, 1e7 three seeds, 1.05e7, 1.1e7, 1.2e7; free space and flat V, 3.5 GHz),
rounded up: over the sweep a statistic rises at most 8 % above its value at 1e7 rays.

Lattices. owrt.rt.compute_radio_map may split the rays over several lattices of sizes 5 % apart
(``lattices``, recorded in the run settings). These tests solve with one lattice, the solver
against its oracle; test_default_lattices_within_their_noise holds the default split to the same
bounds widened by its noise. Lattices of nearly the same size are not independent draws where a
cell is a thin sliver of solid angle (far cells: at the worst cell of the 250 m square all four
lattices of a 1.1e7-ray split are 3.5-4.2 dB low), so the mean of L lattices has its median and
p95 about L^(1/4) times one lattice's (each has n / L rays; the mean of L divides by sqrt L) and
a max up to twice that again (sweep worst 3.84 dB at 250 m against one lattice's 1.34).
"""

from __future__ import annotations

import numpy as np
import pytest

from owrt import radiomap, rt
from owrt.compile import compile_scene
from owrt.materials import THICKNESS_M
from owrt.spec import make_spec

FREQUENCY_HZ = 3.5e9
TX_HEIGHT_M, RX_HEIGHT_M = 20.0, 1.5
CELL_M = 5.0  # divides every square's side 2 r
SAMPLES = 10**7
SEED = 7
EPSILON_0 = 8.854187817e-12
C = 299_792_458.0
SUB_CELLS = 8  # the oracle is the mean over SUB_CELLS x SUB_CELLS points of each cell

# |error dB| bounds (median, p95, max) per square radius, 1e7 rays, one lattice. Measured worst over
# six configurations (free space 3.5 / 28 GHz, flat V 3.5 / 6 GHz, H 3.5 / 1.8 GHz) and the lattice
# sweep of the module docstring, on this 2-core machine:
#   100 m: 0.0176 (H 1.8 GHz; free space 0.0071) / 0.080 / 0.212
#   250 m: 0.070 (H 1.8 GHz; free space 0.061)   / 0.433 / 1.344
# Bound = 1.5 x measured, rounded up. The 100 m median bound still catches a 0.03 dB (0.7 %) bias;
# the half-space coefficient's 0.037 dB median at 1.8 GHz (H, 100 m) fails it.
BOUNDS = {100.0: (0.027, 0.12, 0.32), 250.0: (0.11, 0.65, 2.1)}
SQUARES_M = (100.0, 250.0)


def solve(
    tmp_path,
    terrain: str,
    polarization: str,
    frequency_hz: float = FREQUENCY_HZ,
    radius_m: float = 100.0,
    samples: int = SAMPLES,
    lattices: int | None = None,
):
    """Path gain in dB per cell, the cell centres (east, north) and the number of ray lattices used;
    ``lattices=None`` takes compute_radio_map's default."""
    spec = make_spec(
        43.736, 7.419, radius_m, buildings="none", surfaces="none", terrain=terrain, terrain_resolution_m=CELL_M
    )
    scene = rt.load_scene(compile_scene(spec, cache_dir=tmp_path).path)
    rt.add_transmitter(scene, "tx", latitude=43.736, longitude=7.419, height_agl=TX_HEIGHT_M, polarization=polarization)
    radio_map = rt.compute_radio_map(
        scene,
        frequency_hz=frequency_hz,
        cell_size_m=CELL_M,
        rx_height_m=RX_HEIGHT_M,
        samples_per_tx=samples,
        max_depth=3,
        seed=SEED,
        diffraction=False,
        **({} if lattices is None else {"lattices": lattices}),
        line_of_sight="sampled",
    )
    data = radiomap.raster(scene, radio_map)
    east, north = data.layout.grid().cell_centres()
    lattices = int(rt.radio_map_run(radio_map).get("lattices", 1))
    return data.values_db[0].ravel().astype(float), east.ravel(), north.ravel(), lattices


def medium_dry_ground_permittivity(frequency_hz):
    """ITU-R P.2040 medium dry ground: eta' = 15 f^-0.1, sigma = 0.035 f^1.63 S/m (f in GHz)."""
    f_ghz = frequency_hz / 1e9
    return 15.0 * f_ghz**-0.1 - 1j * 0.035 * f_ghz**1.63 / (2 * np.pi * frequency_hz * EPSILON_0)


def medium_dry_ground_fresnel(grazing_rad, polarization, frequency_hz=FREQUENCY_HZ):
    """Half-space Fresnel reflection coefficient of medium dry ground (P.2040-4 eqs. (37))."""
    epsilon = medium_dry_ground_permittivity(frequency_hz)
    root = np.sqrt(epsilon - np.cos(grazing_rad) ** 2)
    s = np.sin(grazing_rad)
    return (epsilon * s - root) / (epsilon * s + root) if polarization == "V" else (s - root) / (s + root)


def medium_dry_ground_slab(grazing_rad, polarization, frequency_hz=FREQUENCY_HZ, thickness_m=THICKNESS_M):
    """Reflection coefficient of a medium-dry-ground slab, P.2040-4 eqs. (43a) and (44)."""
    epsilon = medium_dry_ground_permittivity(frequency_hz)
    r = medium_dry_ground_fresnel(grazing_rad, polarization, frequency_hz)
    q = 2 * np.pi * thickness_m * frequency_hz / C * np.sqrt(epsilon - np.cos(grazing_rad) ** 2)
    phase = np.exp(-2j * q)
    return r * (1 - phase) / (1 - r**2 * phase)


def friis_gain(east, north, frequency_hz=FREQUENCY_HZ):
    d1_sq = east**2 + north**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2
    return (C / frequency_hz / (4 * np.pi)) ** 2 / d1_sq


def two_ray_gain(east, north, polarization, frequency_hz=FREQUENCY_HZ):
    """Incoherent two-ray path gain over the flat slab ground: direct plus |R|^2 times the image path."""
    d2 = np.sqrt(east**2 + north**2 + (TX_HEIGHT_M + RX_HEIGHT_M) ** 2)
    reflection = medium_dry_ground_slab(np.arcsin((TX_HEIGHT_M + RX_HEIGHT_M) / d2), polarization, frequency_hz)
    image = (C / frequency_hz / (4 * np.pi)) ** 2 * np.abs(reflection) ** 2 / d2**2
    return friis_gain(east, north, frequency_hz) + image


def cell_mean_db(gain, east, north, cell_m=CELL_M, sub=SUB_CELLS):
    """10 log10 of ``gain(east, north)`` averaged over a sub x sub grid of each cell, as the solver averages."""
    offsets = ((np.arange(sub) + 0.5) / sub - 0.5) * cell_m
    total = sum(gain(east + dx, north + dy) for dx in offsets for dy in offsets)
    return 10 * np.log10(total / sub**2)


def expected_direct_rays(east, north, samples=SAMPLES, cell_m=CELL_M):
    """Direct rays the lattice puts into each cell: N / (4 pi) x solid angle A (h_tx - h_rx) / d^3."""
    d = np.sqrt(east**2 + north**2 + (TX_HEIGHT_M - RX_HEIGHT_M) ** 2)
    return samples / (4 * np.pi) * cell_m**2 * (TX_HEIGHT_M - RX_HEIGHT_M) / d**3


def error_statistics(error) -> dict:
    return {"median": float(np.median(error)), "p95": float(np.percentile(error, 95)), "max": float(np.max(error))}


def check(values_db, oracle_db, bounds, label=""):
    """Every cell covered, and median / p95 / max of |error dB| below ``bounds``."""
    uncovered = int((~np.isfinite(values_db)).sum())
    assert uncovered == 0, f"{label}: {uncovered} of {values_db.size} cells uncovered (no cell is excluded)"
    stats = error_statistics(np.abs(values_db - oracle_db))
    bounds = dict(zip(("median", "p95", "max"), bounds))
    over = {k: (round(stats[k], 4), bounds[k]) for k in stats if not stats[k] < bounds[k]}
    assert not over, f"{label}: {stats} exceed {bounds}: {over}"


@pytest.mark.parametrize("radius_m", SQUARES_M)
@pytest.mark.parametrize("frequency_hz", [3.5e9, 28e9])  # mid-band and millimetre wave
def test_free_space_matches_friis(tmp_path, frequency_hz, radius_m):
    values_db, east, north, _ = solve(tmp_path, "none", "V", frequency_hz, radius_m, lattices=1)
    check(
        values_db,
        cell_mean_db(lambda e, n: friis_gain(e, n, frequency_hz), east, north),
        BOUNDS[radius_m],
        f"{radius_m:g} m",
    )


@pytest.mark.parametrize("radius_m", SQUARES_M)
@pytest.mark.parametrize(("polarization", "frequency_hz"), [("V", 3.5e9), ("H", 3.5e9), ("V", 6e9), ("H", 1.8e9)])
def test_flat_ground_matches_two_ray(tmp_path, polarization, frequency_hz, radius_m):
    values_db, east, north, _ = solve(tmp_path, "flat", polarization, frequency_hz, radius_m, lattices=1)

    def two_ray_db(pol):
        return cell_mean_db(lambda e, n: two_ray_gain(e, n, pol, frequency_hz), east, north)

    check(values_db, two_ray_db(polarization), BOUNDS[radius_m], f"{radius_m:g} m")
    # the other polarization's coefficient misses by far more (median 2.3-2.4 dB at 100 m, 2.0 at
    # 250 m, 1.5 at 500 m, where grazing angles bring both towards -1): the oracle discriminates
    other = "H" if polarization == "V" else "V"
    assert np.median(np.abs(values_db - two_ray_db(other))) > 1.0


# The default lattice split (free space, 3.5 GHz, 1e7 rays) against BOUNDS widened by its noise:
# median and p95 x L^(1/4), max x 2 L^(1/4). Measured (median / p95 / max dB):
#   four lattices,  100 m: 0.0108 / 0.074 / 0.246;  250 m: 0.086 / 0.474 / 1.715
#                   (lattice sweep worst 0.0113 / 0.074 / 0.274 and 0.091 / 0.607 / 3.84, at N = 1.1e7)
#   eight lattices, 100 m: 0.014 / 0.07 / 0.19;     250 m: 0.105 / 0.60 / 2.76
# Widened bounds: four 0.038 / 0.17 / 0.90 and 0.16 / 0.92 / 5.9; eight 0.045 / 0.20 / 1.08 and
# 0.19 / 1.09 / 7.1. The 500 m square at 1e7 rays is left out here: a split leaves its far cells
# (about one direct ray each) uncovered (304 of 40000 with four lattices, 1207 with eight).
@pytest.mark.parametrize("radius_m", SQUARES_M)
def test_default_lattices_within_their_noise(tmp_path, radius_m):
    values_db, east, north, lattices = solve(tmp_path, "none", "V", FREQUENCY_HZ, radius_m)
    widen = lattices**0.25
    median, p95, most = BOUNDS[radius_m]
    check(
        values_db,
        cell_mean_db(friis_gain, east, north),
        (median * widen, p95 * widen, most * 2 * widen),
        f"{radius_m:g} m, {lattices} lattice(s)",
    )


# 500 m square, free space, 3.5 GHz, 1e7 rays, one lattice: the far corners expect about one direct
# ray per cell. Measured median / p95 / max 0.32 / 2.13 / 5.47 dB, no cell uncovered; bounds 1.5 x.
# Per octave of expected rays n (1-2, 2-4, ..., 2048-4096, then above; every bin holds 150 cells or
# more) the median of |error dB| x n^(3/4) measured 1.10-1.99 (four lattices: 1.59-2.27, about
# 4^(1/4) = 1.4 times); asserted within 0.7-3.0, i.e. the n^-3/4 law within a factor two over more
# than three decades of n. The top bin (n > 4096, within 40 m of the transmitter) catches a systematic
# error: 0.005 dB added to the oracle measured 4.7 there, the cell-centre oracle 5.5.
BOUNDS_500M = (0.49, 3.2, 8.3)


def test_lattice_noise_follows_rays_per_cell(tmp_path):
    values_db, east, north, _ = solve(tmp_path, "none", "V", FREQUENCY_HZ, 500.0, lattices=1)
    check(values_db, cell_mean_db(friis_gain, east, north), BOUNDS_500M, "500 m")
    rays = expected_direct_rays(east, north)
    scaled = np.abs(values_db - cell_mean_db(friis_gain, east, north)) * rays**0.75
    edges = [*2.0 ** np.arange(13), np.inf]  # octaves of n from 1 to 4096, then the rest
    medians = {}
    for low, high in zip(edges[:-1], edges[1:]):
        in_bin = (rays >= low) & (rays < high)
        assert in_bin.sum() >= 100, (low, int(in_bin.sum()))
        medians[low] = round(float(np.median(scaled[in_bin])), 2)
    assert all(0.7 < m < 3.0 for m in medians.values()), medians
