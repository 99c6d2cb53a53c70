"""Calibration on measurements: per transmitter an RSS offset and its antenna's azimuth and downtilt error.

What usually dominates a model's error against a drive test is where the antennas point and what
they radiate. The paths to every measured point are traced once by Sionna's PathSolver with each
antenna replaced by an isotropic one of the same polarization (:func:`owrt.points.solve`); the
pattern is then applied to each path's departure direction for any candidate orientation. For the
total power the receiver takes (dual-polarized, as points are) this is exact at the nominal
orientation: the rays do not depend on the pattern. At another orientation it leaves out the turn
of the transmitted polarization, which changes reflections a little (on a Monaco route against
tr38901 solves: a 50 degree turn in azimuth p95 0.03 dB, max 0.10; with 6 degrees more downtilt
p95 0.19, max 0.92).

The fit, per transmitter, on its measurements (the ``cell`` column, else its best server at the
nominal orientation): a grid search over the azimuth error (all 360 degrees, 3 degrees apart, then
refined to 0.1) and the downtilt error (+-10 degrees, 2 apart, then 0.1) that minimises the RMSE
left after the offset, the offset being the mean of measured less predicted (least squares).
An antenna that is omnidirectional in azimuth gets no azimuth fit. Material parameters are not
fitted. The points are split in space, not at random: a checkerboard of ``block_m`` squares in the
scene's frame, one colour fitted and the other held out (a drive test's route is cut into
stretches), and the statistics of :func:`owrt.comparison.statistics` are stated before and after
on both halves. The calibrated transmitters come out as a sites CSV (:data:`SITES_FILE`, one site
per transmitter, the offset added to its power) that ``owrt plan``, ``owrt radiomap --transmitters``
and ``owrt points --transmitters`` read (:func:`owrt.plan.site_transmitters`).
"""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np

from owrt.comparison import Measurements, rsrp_offset_db, statistics
from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.radio import RadioRequest
from owrt.spec import number_in

FIT_TERMS = ("offset", "azimuth", "downtilt")
BLOCK_M = 200.0
MIN_FIT_POINTS = 10
COARSE_AZIMUTH_DEG, COARSE_DOWNTILT_DEG, DOWNTILT_SPAN_DEG = 3.0, 2.0, 10.0
REFINE_STEPS_DEG = ((1.0, 3.0), (0.1, 0.5))  # (step, half span) around the best so far
DIRECTIONS_PER_CALL = 2_000_000  # path directions per pattern evaluation (memory: about 100 MB)
SITES_FILE, CALIBRATION_FILE = "calibrated_sites.csv", "calibration.json"
SITES_COLUMNS = ("site", "latitude", "longitude", "height_agl", "azimuth_deg", "downtilt_deg", "power_dbm",
                 "pattern", "frequency_hz")  # fmt: skip


def fit_half(east_m: np.ndarray, north_m: np.ndarray, block_m: float = BLOCK_M) -> np.ndarray:
    """True for the points fitted, False for those held out: the checkerboard of ``block_m`` squares."""
    return (np.floor(east_m / block_m) + np.floor(north_m / block_m)) % 2 == 0


def _local(pattern_directions: np.ndarray, azimuth_deg, downtilt_deg) -> np.ndarray:
    """Unit world ``pattern_directions`` [n, 3] (east, north, up) in the frame of antennas turned to each
    (azimuth, downtilt) [m]: [m, n, 3], as Sionna's orientation (yaw 90 - azimuth, pitch downtilt) turns them."""
    yaw, pitch = np.radians(90.0 - np.asarray(azimuth_deg)), np.radians(np.asarray(downtilt_deg))
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    zero = np.zeros_like(cy)
    rotation = np.stack(  # R = Rz(yaw) Ry(pitch), [m, 3, 3]
        [np.stack([cy * cp, -sy, cy * sp], -1), np.stack([sy * cp, cy, sy * sp], -1), np.stack([-sp, zero, cp], -1)],
        axis=-2,
    )
    return np.einsum("mji,nj->mni", rotation, pattern_directions)  # R^T k


class _Paths:
    """One transmitter's paths to its points: power (antenna-free) and departure direction of each."""

    def __init__(self, arrays: dict, column: int, rows: np.ndarray):
        power = (np.abs(arrays["gain"][:, column]) ** 2).sum(axis=-1)  # [point, path]
        valid = np.isfinite(arrays["delay_s"][:, column]) & (power > 0)
        valid[~rows] = False
        self.point, path = np.nonzero(valid)
        self.power = power[self.point, path]
        azimuth = np.radians(arrays["aod_azimuth_deg"][:, column][self.point, path])
        elevation = np.radians(arrays["aod_elevation_deg"][:, column][self.point, path])
        self.directions = np.column_stack(
            [np.cos(elevation) * np.sin(azimuth), np.cos(elevation) * np.cos(azimuth), np.sin(elevation)]
        )
        self.points = len(arrays["delay_s"])

    def gain_db(self, pattern: str, polarization: str, orientations: np.ndarray) -> np.ndarray:
        """Path gain in dB [orientation, point] (-inf where no path) for antennas at (azimuth, downtilt) [m, 2]."""
        from owrt.rt import los

        out = np.zeros((len(orientations), self.points))
        chunk = max(1, DIRECTIONS_PER_CALL // max(len(self.directions), 1))
        for first in range(0, len(orientations), chunk):
            turned = orientations[first : first + chunk]
            local = _local(self.directions, turned[:, 0], turned[:, 1]).reshape(-1, 3)
            unturned = los.pattern_gain(pattern, polarization, 90.0, 0.0, local)  # boresight east: no turn
            for k, gain in enumerate(unturned.reshape(len(turned), -1)):
                out[first + k] = np.bincount(self.point, self.power * gain, minlength=self.points)
        with np.errstate(divide="ignore"):
            return 10 * np.log10(out)


def _search(objective, azimuth: bool, downtilt: bool) -> tuple[float, float]:
    """The (azimuth, downtilt) error minimising ``objective`` ([m, 2] errors -> [m] RMSE): a coarse grid,
    then finer ones around its best; ties go to the smaller error."""

    def best_of(azimuths: np.ndarray, downtilts: np.ndarray) -> np.ndarray:
        candidates = np.array(
            [(a, t) for a in (azimuths if azimuth else [0.0]) for t in (downtilts if downtilt else [0.0])]
        )
        scores = np.round(objective(candidates), 9)
        return candidates[np.lexsort((np.abs(candidates).sum(axis=1), scores))[0]]

    span = np.arange(-DOWNTILT_SPAN_DEG, DOWNTILT_SPAN_DEG + 1e-9, COARSE_DOWNTILT_DEG)
    best = best_of(np.arange(-180.0, 180.0, COARSE_AZIMUTH_DEG), span)
    for step, half_span in REFINE_STEPS_DEG:
        around = np.arange(-half_span, half_span + 1e-9, step)
        best = best_of(best[0] + around, best[1] + around)
    return float((best[0] + 180.0) % 360.0 - 180.0), float(best[1])


def _select(objective, count: int, azimuth: bool, downtilt: bool) -> tuple[tuple[float, float], list[str]]:
    """The best (azimuth, downtilt) error of the models with and without each of them, chosen by the
    Bayesian information criterion n ln(RMSE^2) + k ln(n): a term the data cannot tell from noise
    (a downtilt under a broad vertical beam) stays at zero instead of trading off with the offset."""
    best = None
    for use_azimuth, use_downtilt in dict.fromkeys(
        [(False, False), (azimuth, False), (False, downtilt), (azimuth, downtilt)]
    ):
        errors = _search(objective, use_azimuth, use_downtilt)
        rmse = float(objective(np.array([errors]))[0])
        bic = count * np.log(max(rmse, 1e-9) ** 2) + (use_azimuth + use_downtilt) * np.log(count)
        terms = ["azimuth"] * use_azimuth + ["downtilt"] * use_downtilt
        if best is None or (bic, len(terms)) < (best[0], len(best[2])):
            best = (bic, errors, terms)
    return best[1], best[2]


def _omnidirectional(pattern: str, polarization: str) -> bool:
    """Whether the pattern's gain on the horizon varies by less than 0.1 dB with azimuth."""
    from owrt.rt import los

    azimuth = np.radians(np.arange(0.0, 360.0, 5.0))
    horizon = np.column_stack([np.sin(azimuth), np.cos(azimuth), np.zeros_like(azimuth)])
    gain_db = 10 * np.log10(los.pattern_gain(pattern, polarization, 0.0, 0.0, horizon))
    return float(gain_db.max() - gain_db.min()) < 0.1


def _fit_one(paths: _Paths, antenna: tuple[str, str], tx, measured_dbm: np.ndarray, train: np.ndarray, fit):
    """(the fitted values, the calibrated transmitter) of ``tx`` with its ``antenna`` (pattern, polarization)
    on the ``train`` points of ``measured_dbm`` (as RSS) that ``paths`` reach."""
    base = np.array([tx.azimuth_deg, tx.downtilt_deg])

    def residual(errors: np.ndarray) -> np.ndarray:
        return measured_dbm[train] - paths.gain_db(*antenna, base + errors)[:, train] - tx.power_dbm

    def objective(errors: np.ndarray) -> np.ndarray:
        left = residual(errors)
        return np.sqrt(np.mean((left - left.mean(axis=1, keepdims=True) * ("offset" in fit)) ** 2, axis=1))

    azimuth = "azimuth" in fit and not _omnidirectional(*antenna)
    (azimuth_error, downtilt_error), terms = _select(objective, int(train.sum()), azimuth, "downtilt" in fit)
    offset = float(residual(np.array([[azimuth_error, downtilt_error]])).mean()) if "offset" in fit else 0.0
    turned = dataclasses.replace(
        tx, azimuth_deg=float((tx.azimuth_deg + azimuth_error) % 360.0),
        downtilt_deg=float(tx.downtilt_deg + downtilt_error), power_dbm=float(tx.power_dbm + offset),
    )  # fmt: skip
    fitted = {"fitted": True, "terms": ["offset"] * ("offset" in fit) + terms, "offset_db": offset,
              "azimuth_error_deg": azimuth_error, "downtilt_error_deg": downtilt_error}  # fmt: skip
    return fitted, turned


def calibrate(request: RadioRequest, scene, measurements: Measurements, *, fit=FIT_TERMS, block_m: float = BLOCK_M,
              bandwidth_hz=None, subcarrier_spacing_hz=None, device: str = "auto", progress=None) -> dict:  # fmt: skip
    """Fit ``fit`` (of FIT_TERMS) per transmitter of ``request`` on the fitted half of ``measurements`` in
    ``scene`` (a compiled directory); the result: the fitted values, the calibrated transmitters and
    the statistics before and after on each half."""
    from owrt import points

    block_m = number_in("block_m", block_m, 1.0, 100_000.0)
    unknown = set(fit) - set(FIT_TERMS)
    if not fit or unknown:
        raise InvalidSpecError("fit", f"must be some of {', '.join(FIT_TERMS)}, got {sorted(unknown or fit)}")
    antennas = [(t.pattern or request.pattern, t.polarization or request.polarization) for t in request.transmitters]
    for i, (_, polarization) in enumerate(antennas):
        if polarization not in ("V", "H"):
            raise InvalidSpecError(f"transmitters.{i}.polarization", "calibration fits one-port antennas: V or H")
    names = [t.name for t in request.transmitters]
    for k, cell in enumerate(measurements.cells):
        if cell is not None and cell not in names:
            raise InvalidSpecError(
                f"measurements line {measurements.lines[k]}.cell", f"{cell!r} is not a transmitter ({', '.join(names)})"
            )
    reference_db = rsrp_offset_db(measurements.quantity, bandwidth_hz, subcarrier_spacing_hz)
    if not (Path(scene) / "scene_info.json").is_file():
        raise InvalidSpecError("scene", f"{str(scene)!r} is not a compiled owrt scene directory")
    frame = SceneFrame.of_directory(Path(scene))
    east, north, _ = frame.to_local(measurements.longitude, measurements.latitude)
    east, north = np.asarray(east), np.asarray(north)
    outside = (np.abs(east) > frame.radius_m) | (np.abs(north) > frame.radius_m)
    if outside.any():
        line = measurements.lines[int(np.argmax(outside))]
        raise InvalidSpecError(f"measurements line {line}", f"lies outside the scene square (+-{frame.radius_m:g} m)")
    isotropic = dataclasses.replace(
        request, pattern="iso", transmitters=tuple(dataclasses.replace(t, pattern=None) for t in request.transmitters)
    )
    _, arrays = points.solve(isotropic, scene, points.make_points(measurements.points()), device=device,
                             progress=progress)  # fmt: skip
    fitted = fit_half(east, north, block_m)
    every = [_Paths(arrays, j, np.ones(len(fitted), bool)) for j in range(len(names))]

    def rss_dbm(j: int, tx) -> np.ndarray:  # transmitter j's RSS at every point, turned and powered as ``tx``
        return every[j].gain_db(*antennas[j], np.array([[tx.azimuth_deg, tx.downtilt_deg]]))[0] + tx.power_dbm

    nominal = np.array([rss_dbm(j, tx) for j, tx in enumerate(request.transmitters)]) + reference_db
    serving = np.array(
        [names.index(c) if c else int(np.argmax(nominal[:, k])) for k, c in enumerate(measurements.cells)]
    )
    before = nominal[serving, np.arange(len(serving))]
    after, results, calibrated = before.copy(), {}, []
    measured = measurements.measured_dbm
    for j, tx in enumerate(request.transmitters):
        mine = serving == j
        train = mine & fitted & np.isfinite(before)
        if train.sum() < MIN_FIT_POINTS:
            results[tx.name] = {"fitted": False, "why": f"{int(train.sum())} fitted measurements (< {MIN_FIT_POINTS})"}
            calibrated.append(tx)
            continue
        if progress:
            progress(
                "fit", f"{tx.name}: {int(train.sum())} measurements fitted, {int((mine & ~fitted).sum())} held out"
            )
        results[tx.name], turned = _fit_one(
            _Paths(arrays, j, train), antennas[j], tx, measured - reference_db, train, fit
        )
        calibrated.append(turned)
        after[mine] = rss_dbm(j, turned)[mine] + reference_db
    halves = {"fitted": fitted, "held_out": ~fitted}
    return {
        "measurements": measurements.path,
        "quantity": measurements.quantity,
        "fit": list(fit),
        "block_m": block_m,
        "error": "predicted - measured, dB",
        "transmitters": results,
        "calibrated": [dataclasses.asdict(t) for t in calibrated],
        **{
            half: {
                "count": int(rows.sum()),
                "before": statistics(np.where(rows, before, np.nan), measured),
                "after": statistics(np.where(rows, after, np.nan), measured),
            }
            for half, rows in halves.items()
        },
        "predicted_dbm": {"before": before, "after": after},
    }


def write(result: dict, directory) -> Path:
    """CALIBRATION_FILE (the result, without its per-point arrays) and SITES_FILE (one site per calibrated
    transmitter) into ``directory``, each written atomically."""
    from owrt.writer import replace_atomically

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    text = json.dumps({k: v for k, v in result.items() if k != "predicted_dbm"}, indent=2) + "\n"
    replace_atomically(directory / CALIBRATION_FILE, lambda target: target.write_text(text))

    def sites(target: Path) -> None:
        with target.open("w", newline="") as handle:
            writer = csv.DictWriter(handle, SITES_COLUMNS)
            writer.writeheader()
            for tx in result["calibrated"]:
                row = {**{k: tx.get(k) for k in SITES_COLUMNS}, "site": tx["name"]}
                writer.writerow({k: "" if v is None else v for k, v in row.items()})

    replace_atomically(directory / SITES_FILE, sites)
    return directory
