"""Measurements against predictions: the join, the error statistics a planner reads, and a report.

A measurement file is a CSV with the columns ``latitude``, ``longitude`` and one of ``rss_dbm`` or
``rsrp_dbm`` (what was measured, dBm); optionally ``cell`` (the serving cell: a transmitter's or
sector's name), ``name`` and ``height_agl`` (read as :func:`owrt.points.read_points` reads them,
so the same file gives the points of ``owrt points``). Errors name the file, the line and the column.

The join (:func:`join`) takes each measurement's prediction:

- from a radio-map GeoTIFF (``owrt radiomap --metric rss``): the cell that holds the point, in the
  band of its ``cell`` (else the strongest band); from a plan's ``plan.tif``: its ``rss`` band, the
  best server's (the site: the ``cell``, else the sector serving the cell). A point beyond the
  raster is ``outside``; a cell without a value is ``in_building`` where an ``in_building.tif``
  beside the map says so, else ``no_value``.
- from the ``points.csv`` of ``owrt points``: the point of the same name (its row number where the
  file has no ``name`` column), the row of its ``cell`` (else its strongest transmitter). A point not
  in the file is ``outside``; one that no path reaches is ``no_value``.

Only ``joined`` rows enter the statistics; every other status is counted. The error is predicted
less measured (positive: the model is too strong). :func:`statistics` gives the count, the mean
error (bias), its standard deviation (population: RMSE^2 = mean^2 + std^2), the RMSE, the mean
absolute error, the median, p95 and max of |error|, Pearson's correlation of predicted and measured,
and CloudRF's grade of the RMSE (below 3 dB excellent, 3-6 very good, 6-9 good; above that, poor).
RSRP measurements are compared with the prediction's RSS per resource element
(:func:`owrt.linkbudget.rsrp_dbm`), which needs the channel's bandwidth and subcarrier spacing.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from owrt.errors import InvalidSpecError, SourceDataError
from owrt.frame import SceneFrame
from owrt.points import DEFAULT_HEIGHT_M

QUANTITIES = ("rss_dbm", "rsrp_dbm")
STATUSES = ("joined", "outside", "in_building", "no_value")
MEASURED_RANGE_DBM = (-200.0, 60.0)
GRADES = ((3.0, "excellent"), (6.0, "very good"), (9.0, "good"), (math.inf, "poor"))  # CloudRF's, RMSE dB
REPORT_FILES = ("compare.json", "compare.csv", "scatter.png", "error_cdf.png", "error_map.png")


@dataclasses.dataclass(frozen=True)
class Measurements:
    """A measurement file's rows: ``quantity`` is ``rss_dbm`` or ``rsrp_dbm``; ``cells`` None where not given."""

    path: str
    quantity: str
    lines: np.ndarray
    names: tuple[str, ...]
    latitude: np.ndarray
    longitude: np.ndarray
    height_agl: np.ndarray
    measured_dbm: np.ndarray
    cells: tuple[str | None, ...]

    def points(self) -> list[dict]:
        """The rows as arguments of :func:`owrt.points.make_points` (the names ``owrt points`` gives them)."""
        return [
            {"name": n, "latitude": float(a), "longitude": float(b), "height_agl": float(h)}
            for n, a, b, h in zip(self.names, self.latitude, self.longitude, self.height_agl)
        ]


def read_measurements(path) -> Measurements:
    """A measurement CSV (see the module); errors name the file, the line and the column."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise SourceDataError(str(path), f"cannot be read: {exc}") from None
    reader = csv.DictReader(text.splitlines())
    columns = set(reader.fieldnames or ())
    quantity = [q for q in QUANTITIES if q in columns]
    if not {"latitude", "longitude"} <= columns or len(quantity) != 1:
        raise SourceDataError(
            str(path),
            "needs the columns latitude, longitude and one of rss_dbm or rsrp_dbm (optionally cell, name, "
            f"height_agl); has {sorted(columns)}",
        )
    quantity = quantity[0]
    ranges = {"latitude": (-90.0, 90.0), "longitude": (-180.0, 180.0), quantity: MEASURED_RANGE_DBM}
    ranges["height_agl"] = (0.0, 10_000.0)
    values: dict[str, list[float]] = {k: [] for k in ranges}
    lines, names, cells = [], [], []
    for line, row in enumerate(reader, start=2):
        for column, (low, high) in ranges.items():
            given = (row.get(column) or "").strip()
            if column == "height_agl" and not given:
                given = str(DEFAULT_HEIGHT_M)
            try:
                number = float(given)
            except ValueError:
                number = math.nan
            if not (math.isfinite(number) and low <= number <= high):
                raise SourceDataError(
                    str(path), f"line {line}: {column} must be a number in [{low:g}, {high:g}], got {given!r}"
                )
            values[column].append(number)
        lines.append(line)
        names.append((row.get("name") or "").strip() or str(len(lines)))
        cells.append((row.get("cell") or "").strip() or None)
    if not lines:
        raise SourceDataError(str(path), "has no measurements")
    if len(set(names)) < len(names):
        raise SourceDataError(str(path), "two rows have the same name")
    return Measurements(
        str(path), quantity, np.array(lines), tuple(names),
        *(np.array(values[k]) for k in ("latitude", "longitude", "height_agl", quantity)), tuple(cells),
    )  # fmt: skip


def rsrp_offset_db(quantity: str, bandwidth_hz: float | None, subcarrier_spacing_hz: float | None) -> float:
    """What turns a predicted RSS into the measured ``quantity``: 0 for RSS, -10 log10(12 N_RB) for RSRP."""
    from owrt import linkbudget

    if quantity == "rss_dbm":
        return 0.0
    if bandwidth_hz is None or subcarrier_spacing_hz is None:
        raise InvalidSpecError("bandwidth_hz", "RSRP measurements need the channel's bandwidth and subcarrier spacing")
    return float(linkbudget.rsrp_dbm(0.0, linkbudget.resource_blocks(bandwidth_hz, subcarrier_spacing_hz)))


def join(measurements: Measurements, *, map_path=None, points_path=None, offset_db: float = 0.0) -> dict:
    """Each measurement's prediction from a map or a points file (exactly one): arrays ``predicted_dbm``
    (NaN where not joined, ``offset_db`` added), ``status`` (of STATUSES) and ``site``."""
    if (map_path is None) == (points_path is None):
        raise InvalidSpecError("map", "compare with one map (GeoTIFF) or one points file (points.csv)")
    if map_path is not None:
        predicted, status, site = _from_map(Path(map_path), measurements)
    else:
        predicted, status, site = _from_points(Path(points_path), measurements)
    return {"predicted_dbm": predicted + offset_db, "status": status, "site": site}


def _from_map(path: Path, measurements: Measurements):
    import rasterio
    from pyproj import CRS, Transformer

    try:
        dataset = rasterio.open(path)
    except rasterio.errors.RasterioIOError as exc:
        raise SourceDataError(str(path), f"is not a GeoTIFF: {exc}") from None
    with dataset:
        names, units = list(dataset.descriptions), list(dataset.units)
        sectors = [s["name"] for s in json.loads(dataset.tags().get("sectors", "[]"))]
        if "rss" in names:  # a plan: its best server's RSS, and which sector that is
            bands = {"rss": names.index("rss"), "server": names.index("server")}
        else:
            bands = {n: k for k, n in enumerate(names) if n and not n.endswith(" sigma") and n != "source"}
            if "strongest" not in bands or units[bands["strongest"]] != "dBm":
                raise SourceDataError(
                    str(path), "is not an RSS radio map (owrt radiomap --metric rss) or a plan (plan.tif)"
                )
        to_map = Transformer.from_crs("EPSG:4326", CRS.from_wkt(dataset.crs.to_wkt()), always_xy=True)
        x, y = to_map.transform(measurements.longitude, measurements.latitude)
        column, row = (np.floor(v).astype(int) for v in ~dataset.transform * (np.asarray(x), np.asarray(y)))
        inside = (row >= 0) & (row < dataset.height) & (column >= 0) & (column < dataset.width)
        r, c = np.where(inside, row, 0), np.where(inside, column, 0)
        values = dataset.read().astype(float)[:, r, c]  # [band, measurement]
    transmitters = [n for n in bands if n not in ("strongest", "rss", "server")]
    predicted, site = np.full(len(r), np.nan), []
    for k, cell in enumerate(measurements.cells):
        if "rss" in bands:
            predicted[k], server = values[bands["rss"], k], values[bands["server"], k]
            site.append(cell or (sectors[int(server)] if np.isfinite(server) and server >= 0 else "all"))
            continue
        if cell is not None:
            if cell not in bands:
                raise SourceDataError(
                    measurements.path, f"line {measurements.lines[k]}: cell {cell!r} is not a band of {path.name}"
                )
            band = cell
        else:
            band = "strongest"
        predicted[k] = values[bands[band], k]
        if cell is None:
            strongest = values[[bands[t] for t in transmitters], k] if transmitters else np.array([np.nan])
            cell = transmitters[int(np.nanargmax(strongest))] if np.isfinite(strongest).any() else "all"
        site.append(cell)
    in_building = np.zeros(len(r), bool)
    beside = path.parent / "in_building.tif"
    if beside.exists():
        with rasterio.open(beside) as flags:
            in_building = flags.read(1)[r, c] == 1
    status = np.where(~inside, "outside", np.where(np.isfinite(predicted), "joined", "no_value"))
    status = np.where((status == "no_value") & in_building, "in_building", status)
    return np.where(status == "joined", predicted, np.nan), status, np.array(site)


def _from_points(path: Path, measurements: Measurements):
    try:
        rows = list(csv.DictReader(path.read_text().splitlines()))
    except OSError as exc:
        raise SourceDataError(str(path), f"cannot be read: {exc}") from None
    if not rows or not {"point", "transmitter", "rss_dbm"} <= set(rows[0]):
        raise SourceDataError(str(path), "is not the points.csv of owrt points (point, transmitter, rss_dbm)")
    rss: dict[str, dict[str, float]] = {}
    for row in rows:
        value = float(row["rss_dbm"]) if row["rss_dbm"] else math.nan
        rss.setdefault(row["point"], {})[row["transmitter"]] = value
    predicted, status, site = np.full(len(measurements.names), np.nan), [], []
    for k, (name, cell) in enumerate(zip(measurements.names, measurements.cells)):
        found = rss.get(name, {})
        if cell is not None and found and cell not in found:
            raise SourceDataError(
                measurements.path, f"line {measurements.lines[k]}: cell {cell!r} is not a transmitter of {path}"
            )
        valued = {t: v for t, v in found.items() if math.isfinite(v)}
        own = cell or (max(valued, key=valued.get) if valued else None)
        predicted[k] = valued.get(own, np.nan)
        site.append(own or "all")
        status.append("outside" if not found else "joined" if np.isfinite(predicted[k]) else "no_value")
    return predicted, np.array(status), np.array(site)


def statistics(predicted_dbm, measured_dbm) -> dict:
    """The error statistics (see the module) of predicted less measured, over the finite pairs."""
    predicted, measured = np.asarray(predicted_dbm, float), np.asarray(measured_dbm, float)
    both = np.isfinite(predicted) & np.isfinite(measured)
    error = predicted[both] - measured[both]
    if not len(error):
        return {"count": 0}
    rmse = float(np.sqrt(np.mean(error**2)))
    varies = np.std(predicted[both]) * np.std(measured[both]) > 0
    return {
        "count": int(len(error)),
        "mean_error_db": float(error.mean()),
        "std_error_db": float(error.std()),
        "rmse_db": rmse,
        "mae_db": float(np.abs(error).mean()),
        "abs_error_db": {
            "p50": float(np.median(np.abs(error))),
            "p95": float(np.percentile(np.abs(error), 95)),
            "max": float(np.abs(error).max()),
        },
        "correlation": float(np.corrcoef(predicted[both], measured[both])[0, 1]) if varies else None,
        "grade": next(grade for limit, grade in GRADES if rmse < limit),
    }


def summary(measurements: Measurements, joined: dict) -> dict:
    """The statistics overall and per site, with the count of each status."""
    status, site = joined["status"], joined["site"]
    ok = status == "joined"
    predicted = np.where(ok, joined["predicted_dbm"], np.nan)
    return {
        "measurements": measurements.path,
        "quantity": measurements.quantity,
        "error": "predicted - measured, dB",
        "rows": int(len(status)),
        "status": {s: int((status == s).sum()) for s in STATUSES},
        "overall": statistics(predicted, measurements.measured_dbm),
        "per_site": {
            name: statistics(np.where(site == name, predicted, np.nan), measurements.measured_dbm)
            for name in sorted(set(site[ok]))
        },
    }


def compare(measurements: Measurements, *, map_path=None, points_path=None, bandwidth_hz=None,
            subcarrier_spacing_hz=None) -> tuple[dict, dict]:  # fmt: skip
    """(the :func:`summary`, the :func:`join`) of ``measurements`` against a map or a points file."""
    offset_db = rsrp_offset_db(measurements.quantity, bandwidth_hz, subcarrier_spacing_hz)
    joined = join(measurements, map_path=map_path, points_path=points_path, offset_db=offset_db)
    result = summary(measurements, joined)
    result["prediction"] = str(map_path or points_path)
    return result, joined


def write_report(result: dict, measurements: Measurements, joined: dict, directory) -> Path:
    """REPORT_FILES into ``directory`` (made if need be), each written atomically."""
    from owrt.writer import replace_atomically

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    text = json.dumps(result, indent=2) + "\n"
    replace_atomically(directory / "compare.json", lambda target: target.write_text(text))
    error = joined["predicted_dbm"] - measurements.measured_dbm
    fields = ("line", "name", "latitude", "longitude", "cell", "site", "status", "measured_dbm", "predicted_dbm")

    def table(target: Path) -> None:
        with target.open("w", newline="") as handle:
            writer = csv.writer(handle)
            writer.writerow((*fields, "error_db"))
            for k in range(len(error)):
                writer.writerow((
                    measurements.lines[k], measurements.names[k], measurements.latitude[k],
                    measurements.longitude[k], measurements.cells[k] or "", joined["site"][k], joined["status"][k],
                    measurements.measured_dbm[k], *("" if math.isnan(v) else v for v in (joined["predicted_dbm"][k],
                                                                                       error[k])),
                ))  # fmt: skip

    replace_atomically(directory / "compare.csv", table)
    pictures(measurements, joined, result, directory)
    return directory


def pictures(measurements: Measurements, joined: dict, result: dict, directory: Path) -> None:
    """scatter.png (predicted against measured), error_cdf.png and error_map.png (the error at each point)."""
    from owrt import figures

    ok = joined["status"] == "joined"
    measured, predicted = measurements.measured_dbm[ok], joined["predicted_dbm"][ok]
    error = predicted - measured
    overall = result["overall"]
    caption = (
        f"n {overall['count']}, bias {overall['mean_error_db']:+.1f} dB, RMSE {overall['rmse_db']:.1f} dB"
        if overall["count"]
        else "no measurement joined"
    )
    fig, ax = figures.map_figure()
    for name in sorted(set(joined["site"][ok])):
        mine = joined["site"][ok] == name
        ax.plot(measured[mine], predicted[mine], ".", markersize=3, alpha=0.6, label=name)
    low, high = (min(measured.min(), predicted.min()), max(measured.max(), predicted.max())) if ok.any() else (-1, 0)
    ax.plot([low, high], [low, high], "k-", linewidth=0.8, label="predicted = measured")
    ax.set(xlabel=f"measured {measurements.quantity} [dBm]", ylabel="predicted [dBm]", title=caption)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    figures.save_png(fig, directory / "scatter.png")

    fig, ax = figures.map_figure()
    ax.plot(np.sort(error), np.arange(1, len(error) + 1) / max(len(error), 1), "-")
    ax.set(xlabel="error, predicted - measured [dB]", ylabel="fraction of measurements", title=caption)
    ax.grid(alpha=0.3)
    figures.save_png(fig, directory / "error_cdf.png")

    centre = SceneFrame(float(np.mean(measurements.latitude)), float(np.mean(measurements.longitude)), 0.0, 1.0)
    east, north, _ = centre.to_local(measurements.longitude, measurements.latitude)
    east, north = np.asarray(east), np.asarray(north)
    fig, ax = figures.map_figure()
    limit = max(float(np.percentile(np.abs(error), 95)), 1.0) if len(error) else 1.0
    shown = ax.scatter(east[ok], north[ok], c=error, s=6, cmap="RdBu_r", vmin=-limit, vmax=limit)
    ax.plot(east[~ok], north[~ok], "x", color="0.6", markersize=3, label="not joined")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(
        xlabel=f"east of {centre.latitude:.5f}, {centre.longitude:.5f} [m]", ylabel="north [m]",
        title="error at each measurement",
    )  # fmt: skip
    fig.colorbar(shown, ax=ax, label="predicted - measured [dB]")
    if (~ok).any():
        ax.legend(fontsize=7)
    figures.save_png(fig, directory / "error_map.png")
