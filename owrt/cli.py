"""Command line: ``owrt scene compile``, ``owrt radiomap``, ``owrt plan``, ``owrt serve`` and ``owrt worker``."""

from __future__ import annotations

import argparse
import logging
import sys
import time

from owrt.errors import InvalidSpecError, OwrtError, outcome
from owrt.sources.network import NetworkSources
from owrt.spec import DEFAULTS, MATERIAL_PROFILES, TERRAIN_MODES


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="owrt", description="Radio digital twins of real places.")
    commands = parser.add_subparsers(dest="command", required=True)
    scene = commands.add_parser("scene", help="scene commands").add_subparsers(dest="scene_command", required=True)
    compile_ = scene.add_parser("compile", help="compile a place into a Sionna RT scene directory")
    compile_.add_argument("--lat", type=float, required=True, help="latitude of the centre, degrees")
    compile_.add_argument("--lon", type=float, required=True, help="longitude of the centre, degrees")
    compile_.add_argument("--radius", type=float, required=True, help="half the side of the square, metres")
    compile_.add_argument("--output", required=True, help="cache root: the scene directory is made inside it")
    _scene_arguments(compile_)
    compile_.add_argument("--max-radius", type=float, default=None, help="largest radius accepted, metres")
    compile_.add_argument("--quiet", action="store_true", help="print only the scene directory")
    _network_arguments(compile_)

    for name, text in (("serve", "run the HTTP service and one worker"), ("worker", "run one more worker")):
        sub = commands.add_parser(name, help=text)
        sub.add_argument(
            "--data-dir", default=None, help="scene cache, artifacts and the SQLite queue (default .cache/service)"
        )
        sub.add_argument("--source-dir", default=None, help="the directory request-named local source files come from")
        sub.add_argument("--redis-url", default=None, help="share the queue through Redis (default: embedded SQLite)")
        sub.add_argument("--device", default="auto", help="auto | cuda | cpu: the worker's Mitsuba variant")
        if name == "worker":
            sub.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
        if name == "serve":
            sub.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
            sub.add_argument("--port", type=int, default=None)
            sub.add_argument(
                "--api-key-file",
                default=None,
                help="require a bearer key from this file, one per line (or set OWRT_SERVICE_API_KEYS); "
                "needed to bind beyond loopback",
            )
            sub.add_argument("--workers", type=int, default=1, help="worker processes to start beside the API")

    transmitters = argparse.ArgumentParser(add_help=False)  # the transmitters and solver: radiomap and points
    transmitters.add_argument(
        "--transmitters",
        default=None,
        help="the transmitters as a sites CSV or GeoJSON (as owrt plan reads, e.g. owrt calibrate's "
        "calibrated_sites.csv), instead of --tx-lat, --tx-lon, --tx-height-agl",
    )
    transmitters.add_argument(
        "--tx-lat", type=float, action="append", default=None, help="transmitter latitude (repeat per transmitter)"
    )
    transmitters.add_argument("--tx-lon", type=float, action="append", default=None, help="transmitter longitude")
    transmitters.add_argument(
        "--tx-height-agl", type=float, action="append", default=None, help="transmitter height above ground, m"
    )
    transmitters.add_argument(
        "--power-dbm",
        type=float,
        action="append",
        default=None,
        help="transmit power, dBm (one, or one per transmitter)",
    )
    transmitters.add_argument("--frequency", type=float, required=True, help="carrier frequency, Hz (e.g. 3.5e9)")
    transmitters.add_argument(
        "--tx-pattern",
        action="append",
        default=None,
        help="a transmitter's own antenna pattern (one per transmitter; default --pattern): several are solved apart",
    )
    transmitters.add_argument(
        "--tx-frequency",
        type=float,
        action="append",
        default=None,
        help="a transmitter's own carrier, Hz (one per transmitter; default --frequency)",
    )
    transmitters.add_argument(
        "--samples-per-tx",
        "--samples",
        type=_rays,
        default=1e6,
        help="rays per transmitter, or 'auto' (the farthest cell expects 4 direct rays; at most 1e7) "
        "(--samples: former name)",
    )
    transmitters.add_argument("--max-depth", type=int, default=3, help="interactions per path")
    transmitters.add_argument("--seed", type=int, default=42)
    transmitters.add_argument(
        "--no-diffraction",
        action="store_true",
        help="leave out first-order diffraction (about 3x faster; street shadows stay empty)",
    )
    _thread_arguments(transmitters)
    transmitters.add_argument("--polarization", default="V", help="V | H | VH | cross: the antennas' polarization")
    transmitters.add_argument(
        "--pattern",
        default="iso",
        help="iso | dipole | hw_dipole | tr38901 | FILE.msi | FILE.pln (a Planet/MSI pattern file): every "
        "transmitter's antenna",
    )
    transmitters.add_argument(
        "--azimuth",
        type=float,
        action="append",
        default=None,
        help="boresight, degrees from north, clockwise (one, or one per transmitter)",
    )
    transmitters.add_argument(
        "--downtilt",
        type=float,
        action="append",
        default=None,
        help="boresight below the horizon, degrees (one, or one per transmitter)",
    )
    transmitters.add_argument("--device", default="auto", help="auto | cuda | cpu")
    radio = commands.add_parser(
        "radiomap", parents=[transmitters], help="a terrain-following radio map of a compiled scene as a GeoTIFF"
    )
    radio.add_argument("--scene", required=True, help="a compiled scene directory")
    radio.add_argument("--cell-size", type=float, default=5.0, help="measurement cell size, m")
    radio.add_argument("--rx-height", type=float, default=1.5, help="receiver height above ground, m")
    radio.add_argument(
        "--lattices",
        type=int,
        default=4,
        help="split the rays over this many ray lattices: the per-cell uncertainty band (1: none)",
    )
    radio.add_argument("--metric", default="path_gain", help="path_gain | rss | sinr")
    radio.add_argument(
        "--line-of-sight",
        default="exact",
        help="exact (the direct path computed for every cell, the default) | sampled (left to the rays)",
    )
    radio.add_argument(
        "--coverage-threshold",
        type=float,
        default=None,
        help="a cell is covered at or above this, in the metric's unit (default -150 dB path gain, -120 dBm, -6 dB)",
    )
    radio.add_argument(
        "--crs", default=None, help="reproject the GeoTIFF, e.g. EPSG:4326 (default: the scene's own CRS)"
    )
    radio.add_argument("--output", required=True, help="the GeoTIFF to write")
    radio.add_argument("--png", default=None, help="also write a PNG map here")
    radio.add_argument("--stats", default=None, help="also write statistics JSON here")

    points = commands.add_parser(
        "points", parents=[transmitters], help="the exact paths to given points (PathSolver): gains, RSS, LOS, spreads"
    )
    points.add_argument(
        "points",
        help="the points: a CSV (name, latitude, longitude, height_agl) or a GeoJSON of Points; with --spacing a "
        "route: a GPX track or a GeoJSON LineString",
    )
    points.add_argument("--spacing", type=float, default=None, help="sample the route every this many metres")
    points.add_argument("--rx-height", type=float, default=1.5, help="a route's receivers above the ground, m")
    points.add_argument("--scene", required=True, help="a compiled scene directory")
    points.add_argument(
        "--output", required=True, help="directory for points.geojson, .csv, .parquet, paths.npz (and route.png)"
    )

    channel = argparse.ArgumentParser(add_help=False)  # what turns RSS into RSRP: compare and calibrate
    channel.add_argument("--bandwidth", type=float, default=None, help="channel bandwidth, Hz (for RSRP measurements)")
    channel.add_argument(
        "--subcarrier-spacing", type=float, default=None, help="subcarrier spacing, Hz (for RSRP measurements)"
    )
    compare = commands.add_parser(
        "compare",
        parents=[channel],
        help="measurements (a drive test) against a radio map or points: statistics and a report",
    )
    compare.add_argument(
        "--measurements", required=True, help="CSV: latitude, longitude, rss_dbm or rsrp_dbm (optionally cell, name)"
    )
    against = compare.add_mutually_exclusive_group(required=True)
    against.add_argument("--map", default=None, help="a radio-map GeoTIFF (--metric rss) or a plan.tif")
    against.add_argument("--points", default=None, help="the points.csv of owrt points on the measurements' file")
    compare.add_argument("--output", required=True, help="directory for compare.json, compare.csv and the PNGs")
    calibrate = commands.add_parser(
        "calibrate",
        parents=[transmitters, channel],
        help="fit each transmitter's offset, azimuth and downtilt to measurements in a compiled scene",
    )
    calibrate.add_argument("--measurements", required=True, help="CSV: latitude, longitude, rss_dbm or rsrp_dbm, ...")
    calibrate.add_argument("--scene", required=True, help="a compiled scene directory")
    calibrate.add_argument("--output", required=True, help="directory for calibration.json and calibrated_sites.csv")
    calibrate.add_argument(
        "--fit", default="offset,azimuth,downtilt", help="what to fit: some of offset, azimuth, downtilt"
    )
    calibrate.add_argument(
        "--block",
        type=float,
        default=200.0,
        help="side of the checkerboard squares that split the measurements into fitted and held-out, m",
    )
    plan = commands.add_parser("plan", help="a network plan: best server, RSS and SINR over many sites' radio maps")
    plan.add_argument("sites", help="the sites: a GeoJSON of Points or a CSV, one row per sector (see README)")
    plan.add_argument("--output", required=True, help="directory for plan.tif, plan.json, the PNGs and sites/")
    plan.add_argument("--cache", default=None, help="scene cache root (default <output>/scenes)")
    plan.add_argument("--frequency", type=float, required=True, help="carrier frequency, Hz")
    plan.add_argument(
        "--bandwidth", type=float, default=20e6, help="channel bandwidth, Hz (thermal noise, RSRP's resource blocks)"
    )
    plan.add_argument(
        "--subcarrier-spacing", type=float, default=30e3, help="NR subcarrier spacing, Hz: 15e3, 30e3 or 60e3"
    )
    plan.add_argument("--noise-figure", type=float, default=7.0, help="receiver noise figure, dB")
    plan.add_argument("--rx-gain", type=float, default=0.0, help="receiver antenna gain, dBi")
    plan.add_argument(
        "--shadowing-sigma", type=float, default=8.0, help="lognormal shadowing, dB: the coverage probability's"
    )
    plan.add_argument(
        "--site-radius",
        type=float,
        default=500.0,
        help="each site's scene (ray-traced) is the square of this half side around it; beyond it, its far field",
    )
    plan.add_argument(
        "--far-field",
        choices=("itm", "none"),
        default="itm",
        help="beyond each site's square: ITM on the terrain (free space with --terrain none), or none: nothing",
    )
    plan.add_argument(
        "--clutter",
        choices=("ray-traced", "p2108", "none"),
        default="ray-traced",
        help="what the far field adds for buildings: ray-traced (each sector's far field meets its own map at its "
        "square's edge), p2108 (ITU-R P.2108 3.2 among buildings) or none",
    )
    plan.add_argument(
        "--area-lat", type=float, default=None, help="centre of the plan area (default: around the sites)"
    )
    plan.add_argument("--area-lon", type=float, default=None)
    plan.add_argument("--area-radius", type=float, default=None, help="half the side of the plan area, metres")
    plan.add_argument(
        "--bbox",
        type=float,
        nargs=4,
        default=None,
        metavar=("WEST", "SOUTH", "EAST", "NORTH"),
        help="the plan area as the square around this box, degrees",
    )
    plan.add_argument("--min-rss", type=float, default=-100.0, help="coverage threshold on the best server's RSS, dBm")
    plan.add_argument("--min-sinr", type=float, default=0.0, help="coverage threshold on the SINR, dB")
    plan.add_argument("--cell-size", type=float, default=10.0, help="cell size of the site maps and the plan grid, m")
    plan.add_argument("--rx-height", type=float, default=1.5, help="receiver height above ground, m")
    plan.add_argument(
        "--pattern",
        default="tr38901",
        help="iso | dipole | hw_dipole | tr38901 | FILE.msi | FILE.pln: every sector's antenna (a sites file's "
        "pattern column or property: a sector's own)",
    )
    plan.add_argument("--polarization", default="V", help="V | H | VH | cross")
    plan.add_argument(
        "--samples-per-tx",
        "--samples",
        type=_rays,
        default=1e6,
        help="rays per sector, or 'auto' (--samples: former name)",
    )
    plan.add_argument("--max-depth", type=int, default=3, help="interactions per path")
    plan.add_argument("--lattices", type=int, default=4, help="ray lattices the rays are split over")
    plan.add_argument("--seed", type=int, default=42)
    plan.add_argument("--no-diffraction", action="store_true", help="leave out first-order diffraction")
    plan.add_argument("--device", default="auto", help="auto | cuda | cpu")
    _thread_arguments(plan)
    _scene_arguments(plan)
    _network_arguments(plan)
    return parser


def _scene_arguments(parser: argparse.ArgumentParser) -> None:
    """The scene options of ``scene compile`` (and of each site's scene in ``plan``)."""
    parser.add_argument(
        "--buildings",
        nargs="+",
        default=[DEFAULTS["buildings"]],
        help="'auto', 'none', or OSM (.osm.pbf/.osm/.json) / Overture (.parquet) files",
    )
    parser.add_argument(
        "--surfaces",
        nargs="+",
        default=[DEFAULTS["surfaces"]],
        help="'auto' (the OSM building files), 'none', or OSM / Overture files",
    )
    parser.add_argument("--terrain", default=DEFAULTS["terrain"], help=" | ".join(TERRAIN_MODES))
    parser.add_argument(
        "--terrain-source",
        nargs="+",
        default=[DEFAULTS["terrain_source"]],
        help="'auto', GeoTIFF / .hgt / .hgt.zip files, terrarium tiles "
        "(z_x_y.png files or a directory), or a PMTiles archive of them",
    )
    parser.add_argument(
        "--terrain-resolution",
        type=float,
        default=DEFAULTS["terrain_resolution_m"],
        help="terrain grid spacing, metres",
    )
    parser.add_argument(
        "--terrain-tolerance",
        type=_tolerance,
        default=DEFAULTS["terrain_tolerance_m"],
        help="largest vertical error of the ground against the grid, metres, or 'full' for "
        f"the full grid (default {DEFAULTS['terrain_tolerance_m']:g})",
    )
    parser.add_argument("--material-profile", default=DEFAULTS["material_profile"], help=" | ".join(MATERIAL_PROFILES))
    parser.add_argument("--storey-height", type=float, default=DEFAULTS["storey_height_m"], help="metres per level")


def _network_arguments(parser: argparse.ArgumentParser) -> None:
    network = parser.add_argument_group("network sources (for 'auto')")
    defaults = NetworkSources()
    network.add_argument(
        "--overture-root",
        default=defaults.overture_root,
        help="Overture release bucket (s3://...) or a local mirror in its release/<R>/theme=/type= layout",
    )
    network.add_argument(
        "--overture-release", default=None, help="pin an Overture release (default: newest in the STAC catalogue)"
    )
    network.add_argument("--overture-stac-url", default=defaults.overture_stac_url)
    network.add_argument(
        "--overpass-url", default=defaults.overpass_url, help="Overpass API interpreter URL (fallback for buildings)"
    )
    network.add_argument(
        "--terrain-tiles-url", default=defaults.terrain_tiles_url, help="terrarium PNG URL template with {z} {x} {y}"
    )
    network.add_argument("--terrain-tiles-max-zoom", type=int, default=defaults.terrain_tiles_max_zoom)
    network.add_argument(
        "--terrain-source-resolution",
        type=float,
        default=defaults.terrain_source_resolution_m,
        help="resolution of the data behind the tiles, metres: no finer zoom is fetched",
    )
    network.add_argument("--http-cache", default=None, help="raw-response cache directory (default <output>/.http)")
    network.add_argument("--offline", action="store_true", help="use only cached responses; name what is missing")


def _rays(value: str) -> float | str:
    """--samples-per-tx: a number of rays (1e6 and 1000000 alike), or 'auto'."""
    return value if value == "auto" else float(value)


def _tolerance(value: str) -> float | None:
    return None if value == "full" else float(value)


def _layer_value(values: list[str]):
    return values[0] if len(values) == 1 and values[0] in ("auto", "none") else tuple(values)


def _scene_options(args) -> dict:
    """The keyword arguments of :func:`owrt.spec.make_spec` that the scene options give."""
    return {
        "buildings": _layer_value(args.buildings),
        "surfaces": _layer_value(args.surfaces),
        "terrain": args.terrain,
        "terrain_source": _layer_value(args.terrain_source),
        "material_profile": args.material_profile,
        "terrain_resolution_m": args.terrain_resolution,
        "terrain_tolerance_m": args.terrain_tolerance,
        "storey_height_m": args.storey_height,
    }


def _network(args) -> NetworkSources:
    return NetworkSources(
        overture_root=args.overture_root,
        overture_release=args.overture_release,
        overture_stac_url=args.overture_stac_url,
        overpass_url=args.overpass_url,
        terrain_tiles_url=args.terrain_tiles_url,
        terrain_tiles_max_zoom=args.terrain_tiles_max_zoom,
        terrain_source_resolution_m=args.terrain_source_resolution,
        http_cache_dir=args.http_cache,
        offline=args.offline,
    )


def _compile(args) -> int:
    from owrt.compile import compile_scene
    from owrt.spec import DEFAULT_MAX_RADIUS_M, make_spec

    spec = make_spec(
        args.lat, args.lon, args.radius, **_scene_options(args), max_radius_m=args.max_radius or DEFAULT_MAX_RADIUS_M
    )
    progress = _progress(quiet=args.quiet)

    result = compile_scene(spec, cache_dir=args.output, progress=progress, network=_network(args))
    if result.cached and not args.quiet:
        print("scene found in the cache", file=sys.stderr)
    print(result.path)
    return 0


def _thread_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--reproducible",
        action="store_true",
        help="solve on one thread: bit-identical maps for one seed (default: every core; the last bits and, with "
        "diffraction, some cells vary from run to run)",
    )
    parser.add_argument("--fast", action="store_true", help=argparse.SUPPRESS)  # owrt 0.1's: every core is the default


def _solver_threads(args) -> None:
    """The process's solver threads, set once before any solve (``--reproducible``: one)."""
    from owrt import rt

    rt.select_device(args.device)
    rt.set_threads(1 if args.reproducible else None)


def _radio_options(args) -> dict:
    """The keyword arguments of :func:`owrt.radio.make_request` (and of a plan) that ``radiomap`` and ``plan`` share."""
    return {
        "frequency_hz": args.frequency,
        "pattern": args.pattern,
        "polarization": args.polarization,
        "cell_size_m": args.cell_size,
        "rx_height_m": args.rx_height,
        "samples_per_tx": args.samples_per_tx,
        "max_depth": args.max_depth,
        "seed": args.seed,
        "diffraction": not args.no_diffraction,
        "lattices": args.lattices,
    }


def _progress(quiet: bool = False):
    """A progress callback (stage, message) printing to stderr with the seconds since it was made."""
    started = time.perf_counter()

    def progress(stage: str, message: str) -> None:
        if not quiet:
            print(f"[{time.perf_counter() - started:7.2f} s] {stage}: {message}", file=sys.stderr, flush=True)

    return progress


def _writable(field: str, path) -> None:
    """A file the command will write: its directory must exist (checked before any work)."""
    from pathlib import Path

    if path is not None and not Path(path).resolve().parent.is_dir():
        raise InvalidSpecError(field, f"the directory of {str(path)!r} does not exist")


def _transmitters(args) -> list[dict]:
    """The transmitters of ``radiomap``, ``points`` and ``calibrate``: those of a --transmitters file, or one
    per --tx-lat with their other values one or one each."""
    placed = [args.tx_lat, args.tx_lon, args.tx_height_agl]
    if args.transmitters is not None:
        from owrt import plan

        if any(placed):
            raise InvalidSpecError("transmitters", "give a --transmitters file or --tx-lat/--tx-lon, not both")
        return plan.site_transmitters(plan.read_sites(args.transmitters))
    if not all(placed) or not len(args.tx_lon) == len(args.tx_height_agl) == len(args.tx_lat):
        raise InvalidSpecError(
            "tx-lat", "give --tx-lat, --tx-lon and --tx-height-agl once per transmitter (or a --transmitters file)"
        )
    count = len(args.tx_lat)
    per_tx = {}
    for field, given, default in (
        ("power-dbm", args.power_dbm, 30.0),
        ("azimuth", args.azimuth, 0.0),
        ("downtilt", args.downtilt, 0.0),
        ("tx-pattern", args.tx_pattern, None),
        ("tx-frequency", args.tx_frequency, None),
    ):
        values = given or [default]
        if len(values) not in (1, count):
            raise InvalidSpecError(field, f"give one value or {count}, got {len(values)}")
        per_tx[field] = values * count if len(values) == 1 else values
    return [
        {
            "latitude": args.tx_lat[i],
            "longitude": args.tx_lon[i],
            "height_agl": args.tx_height_agl[i],
            "power_dbm": per_tx["power-dbm"][i],
            "azimuth_deg": per_tx["azimuth"][i],
            "downtilt_deg": per_tx["downtilt"][i],
            "pattern": per_tx["tx-pattern"][i],
            "frequency_hz": per_tx["tx-frequency"][i],
        }
        for i in range(count)
    ]


def _paths_request(args):
    """The radio request of ``points`` and ``calibrate``: the transmitters and the PathSolver's settings."""
    from owrt import radio

    return radio.make_request(
        _transmitters(args),
        frequency_hz=args.frequency,
        pattern=args.pattern,
        polarization=args.polarization,
        samples_per_tx=args.samples_per_tx,
        max_depth=args.max_depth,
        seed=args.seed,
        diffraction=not args.no_diffraction,
    )


def _points(args) -> int:
    from pathlib import Path

    from owrt import points

    request = _paths_request(args)
    if args.spacing is None:
        made, distances = points.make_points(points.read_points(args.points)), None
    else:
        given, distances = points.read_route(args.points, args.spacing, args.rx_height)
        made = points.make_points(given)
    _writable("output", args.output)
    step = _progress()

    _solver_threads(args)
    step("load", f"{args.scene}: {len(made)} point(s)")
    rows, arrays = points.solve(request, args.scene, made, device=args.device, progress=step)
    directory = points.write(rows, arrays, Path(args.output))
    if distances is not None:
        points.route_picture(rows, distances, directory / "route.png")
    step("done", f"{len(rows)} point-transmitter pairs, {int(arrays['los'].any(axis=2).sum())} with line of sight")
    print(directory)
    return 0


def _compare(args) -> int:
    from owrt import comparison

    measurements = comparison.read_measurements(args.measurements)
    result, joined = comparison.compare(
        measurements, map_path=args.map, points_path=args.points, bandwidth_hz=args.bandwidth,
        subcarrier_spacing_hz=args.subcarrier_spacing,
    )  # fmt: skip
    directory = comparison.write_report(result, measurements, joined, args.output)
    overall, counts = result["overall"], result["status"]
    _progress()(
        "compare",
        f"{counts['joined']} of {result['rows']} measurements joined ({counts['outside']} outside, "
        f"{counts['in_building']} in buildings, {counts['no_value']} without a value)"
        + (
            f"; bias {overall['mean_error_db']:+.2f} dB, RMSE {overall['rmse_db']:.2f} dB ({overall['grade']})"
            if overall["count"]
            else ""
        ),
    )
    print(directory)
    return 0


def _calibrate(args) -> int:
    from owrt import calibration, comparison

    request = _paths_request(args)
    measurements = comparison.read_measurements(args.measurements)
    fit = tuple(t.strip() for t in args.fit.split(",") if t.strip())
    _writable("output", args.output)
    step = _progress()

    _solver_threads(args)
    step("load", f"{args.scene}: {len(measurements.names)} measurement(s)")
    result = calibration.calibrate(
        request, args.scene, measurements, fit=fit, block_m=args.block, bandwidth_hz=args.bandwidth,
        subcarrier_spacing_hz=args.subcarrier_spacing, device=args.device, progress=step,
    )  # fmt: skip
    directory = calibration.write(result, args.output)
    held_out = result["held_out"]
    if held_out["after"]["count"]:
        step(
            "done",
            f"held-out RMSE {held_out['before']['rmse_db']:.2f} -> {held_out['after']['rmse_db']:.2f} dB "
            f"over {held_out['after']['count']} measurements",
        )
    print(directory / calibration.SITES_FILE)
    return 0


def _radiomap(args) -> int:
    from owrt import radio, radiomap

    transmitters = _transmitters(args)
    request = radio.make_request(
        transmitters, **_radio_options(args), line_of_sight=args.line_of_sight, metric=args.metric
    )
    for field, path in (("output", args.output), ("png", args.png), ("stats", args.stats)):
        _writable(field, path)
    if args.crs is not None:
        radiomap.check_crs(args.crs)
    step = _progress()

    _solver_threads(args)
    step("load", args.scene)
    stats = radio.run(
        request,
        args.scene,
        geotiff=args.output,
        png=args.png,
        stats=args.stats,
        crs=args.crs,
        coverage_threshold=args.coverage_threshold,
        device=args.device,
        progress=step,
    )
    strongest, units = stats["bands"]["strongest"], stats["units"]
    step(
        "done",
        f"covered {strongest['covered_fraction']:.1%} at >= {stats['coverage_threshold']:g} {units}, "
        f"a value in {strongest['valued_fraction']:.1%}"
        + (f", median {strongest['median']:.1f} {units}" if "median" in strongest else ""),
    )
    print(args.output)
    return 0


def _plan(args) -> int:
    from pathlib import Path

    from owrt import plan

    area = None
    if any(v is not None for v in (args.area_lat, args.area_lon, args.area_radius)):
        area = {"latitude": args.area_lat, "longitude": args.area_lon, "radius_m": args.area_radius}
    network_plan = plan.make_plan(
        plan.read_sites(args.sites),
        area=area,
        bbox=args.bbox,
        site_radius_m=args.site_radius,
        far_field=args.far_field,
        clutter=args.clutter,
        bandwidth_hz=args.bandwidth,
        subcarrier_spacing_hz=args.subcarrier_spacing,
        noise_figure_db=args.noise_figure,
        rx_gain_dbi=args.rx_gain,
        shadowing_sigma_db=args.shadowing_sigma,
        min_rss_dbm=args.min_rss,
        min_sinr_db=args.min_sinr,
        **_radio_options(args),
    )
    progress = _progress()

    if network_plan.skipped:
        progress(
            "plan",
            f"left out {len(network_plan.skipped)} site(s) beyond the plan's reach: {', '.join(network_plan.skipped)}",
        )
    progress(
        "plan",
        f"{len(network_plan.sites)} sites, area +-{network_plan.radius_m:.0f} m around "
        f"{network_plan.latitude:.5f}, {network_plan.longitude:.5f}, noise {network_plan.noise_dbm:.1f} dBm",
    )
    _solver_threads(args)
    output = Path(args.output)
    summary = plan.run(
        network_plan,
        _scene_options(args),
        output,
        cache_dir=args.cache or output / "scenes",
        network=_network(args),
        progress=progress,
    )
    progress(
        "plan",
        f"covered {summary['covered_fraction']:.1%} of the cells outside buildings"
        + (f", median SINR {summary['sinr_db']['p50']:.1f} dB" if summary["sinr_db"] else ""),
    )
    print(output / "plan.tif")
    return 0


def _service(args) -> int:
    """``owrt serve`` / ``owrt worker``: the service is the edge, so only here does owrt import it, to hand over."""
    from service.serve import main as service_main

    return service_main(
        args.command,
        device=args.device,
        workers=getattr(args, "workers", 1),
        parent_pid=getattr(args, "parent_pid", None),
        api_key_file=getattr(args, "api_key_file", None),
        data_dir=args.data_dir,
        source_dir=args.source_dir,
        redis_url=args.redis_url,
        host=getattr(args, "host", None),
        port=getattr(args, "port", None),
    )


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (2 bad input, 3 source problem, 1 other failure)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command in ("serve", "worker"):
            return _service(args)
        commands = {"scene": _compile, "radiomap": _radiomap, "points": _points, "compare": _compare,
                    "calibrate": _calibrate, "plan": _plan}  # fmt: skip
        return commands[args.command](args)
    except OwrtError as exc:
        code, _, label = outcome(exc)
        print(f"owrt: {label}: {exc}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
