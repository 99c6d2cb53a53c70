"""The far field's models against their reference implementations' published test vectors (tests/data/ntia)."""

import csv
from pathlib import Path

import numpy as np
import pytest

from owrt import farfield
from owrt.errors import InvalidSpecError

NTIA = Path(__file__).resolve().parents[1] / "data" / "ntia"


def _profiles() -> list[np.ndarray]:
    return [
        np.array(line.strip().strip(",").split(","), float) for line in (NTIA / "pfls.csv").read_text().splitlines()
    ]


def test_itm_reproduces_ntia_point_to_point_vectors():
    """NTIA's ITM v1.4 p2p.csv (5 paths, 7.8-368 km, 230 MHz-5.6 GHz, both polarizations, four climates,
    time/location/situation variability): within 0.05 dB (the file gives 0.01 dB)."""
    rows = list(csv.DictReader((NTIA / "p2p.csv").open()))
    profiles = _profiles()
    assert len(rows) == len(profiles) == 5
    for row, pfl in zip(rows, profiles):
        points, spacing_m, heights = int(pfl[0]), pfl[1], pfl[2:]
        assert len(heights) == points + 1
        loss = farfield.itm_loss_db(
            heights,
            spacing_m,
            float(row["h_tx__meter"]),
            float(row["h_rx__meter"]),
            float(row["f__mhz"]) * 1e6,
            "V" if row["pol"] == "1" else "H",
            epsilon=float(row["epsilon"]),
            sigma_s_per_m=float(row["sigma"]),
            climate=int(row["climate"]),
            n0_n_units=float(row["N_0"]),
            mdvar=int(row["mdvar"]),
            time_percent=float(row["time"]),
            location_percent=float(row["location"]),
            situation_percent=float(row["situation"]),
        )
        assert loss == pytest.approx(float(row["A__db"]), abs=0.05)


def test_itm_command_line_example():
    """NTIA's own example (cmd_examples/o_p2ptls.txt): 114.5 dB over pfl.txt at 3.5 GHz, 15 m and 3 m,
    vertical, mdvar 1, 50 % each; the output gives 0.1 dB."""
    pfl = np.array((NTIA / "pfl.txt").read_text().strip().strip(",").split(","), float)
    loss = farfield.itm_loss_db(pfl[2:], pfl[1], 15.0, 3.0, 3.5e9, "V", mdvar=1)
    assert loss == pytest.approx(114.5, abs=0.05)


def test_p2108_reproduces_ntia_vectors():
    """NTIA's P.2108 section 3.2 test data, the valid rows (return code 0), within their 0.1 dB."""
    rows = [r for r in csv.DictReader((NTIA / "p2108_terrestrial.csv").open()) if r["rtn"] == "0"]
    assert len(rows) == 7
    for row in rows:
        loss = farfield.clutter_loss_db(float(row["f__ghz"]) * 1e9, float(row["d__km"]) * 1e3, float(row["p"]))
        assert float(loss) == pytest.approx(float(row["L_ctt__db"]), abs=0.1)


def test_flat_profile_without_obstacles_is_near_free_space_and_loss_grows_with_distance():
    """Over a flat profile at line of sight ITM's loss is free space within a few dB (two-ray and
    the median variability), and the site's polar grid interpolates between its nodes."""
    ground = lambda lon, lat: np.zeros(np.shape(lon))  # noqa: E731
    east = np.linspace(600.0, 3000.0, 25)
    loss, directions = farfield.site_loss_db(
        ground, 0.0, 0.0, 30.0, 1.5, 3.5e9, east, np.zeros_like(east), lambda e, n: (e, n)
    )
    free = farfield.free_space_loss_db(np.hypot(east, 28.5), 3.5e9)
    assert np.all(np.isfinite(loss))
    assert np.all(np.abs(loss - free) < 12.0)
    assert np.all(np.diff(loss) > -1.0)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    assert np.all(directions[:, 2] < 0)  # the receivers lie below the antenna


def test_no_ground_is_free_space():
    east = np.array([500.0, 1500.0])
    loss, _ = farfield.site_loss_db(None, 0.0, 0.0, 25.0, 1.5, 3.5e9, east, np.zeros(2), lambda e, n: (e, n))
    np.testing.assert_allclose(loss, farfield.free_space_loss_db(np.hypot(east, 23.5), 3.5e9))


def test_frequency_outside_the_models_names_the_field():
    with pytest.raises(InvalidSpecError, match="frequency_hz.*ITM covers 0.02-20 GHz"):
        farfield.check_frequency("frequency_hz", 28e9, clutter=False)
    with pytest.raises(InvalidSpecError, match="P.2108 covers 0.5-67 GHz"):
        farfield.check_frequency("sites.0.sectors.1.frequency_hz", 0.3e9, clutter=True)
    farfield.check_frequency("frequency_hz", 0.3e9, clutter=False)
