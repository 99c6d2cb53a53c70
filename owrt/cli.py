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

    radio = commands.add_parser("radiomap", help="a terrain-following radio map of a compiled scene as a GeoTIFF")
    radio.add_argument("--scene", required=True, help="a compiled scene directory")
    radio.add_argument(
        "--tx-lat", type=float, action="append", required=True, help="transmitter latitude (repeat per transmitter)"
    )
    radio.add_argument("--tx-lon", type=float, action="append", required=True, help="transmitter longitude")
    radio.add_argument(
        "--tx-height-agl", type=float, action="append", required=True, help="transmitter height above ground, m"
    )
    radio.add_argument(
        "--power-dbm",
        type=float,
        action="append",
        default=None,
        help="transmit power, dBm (one, or one per transmitter)",
    )
    radio.add_argument("--frequency", type=float, required=True, help="carrier frequency, Hz (e.g. 3.5e9)")
    radio.add_argument("--cell-size", type=float, default=5.0, help="measurement cell size, m")
    radio.add_argument("--rx-height", type=float, default=1.5, help="receiver height above ground, m")
    radio.add_argument("--samples", type=float, default=1e6, help="rays per transmitter")
    radio.add_argument("--max-depth", type=int, default=3, help="interactions per path")
    radio.add_argument("--seed", type=int, default=42)
    radio.add_argument(
        "--no-diffraction",
        action="store_true",
        help="leave out first-order diffraction (about 3x faster; street shadows stay empty)",
    )
    radio.add_argument(
        "--lattices",
        type=int,
        default=4,
        help="split the rays over this many ray lattices: the per-cell uncertainty band (1: none)",
    )
    radio.add_argument(
        "--fast", action="store_true", help="solve on all CPU threads: faster, but the last bits vary from run to run"
    )
    radio.add_argument("--metric", default="path_gain", help="path_gain | rss | sinr")
    radio.add_argument("--polarization", default="V", help="V | H | VH | cross: the antennas' polarization")
    radio.add_argument(
        "--pattern", default="iso", help="iso | dipole | hw_dipole | tr38901: every transmitter's antenna"
    )
    radio.add_argument(
        "--azimuth",
        type=float,
        action="append",
        default=None,
        help="boresight, degrees from north, clockwise (one, or one per transmitter)",
    )
    radio.add_argument(
        "--downtilt",
        type=float,
        action="append",
        default=None,
        help="boresight below the horizon, degrees (one, or one per transmitter)",
    )
    radio.add_argument("--device", default="auto", help="auto | cuda | cpu")
    radio.add_argument(
        "--crs", default=None, help="reproject the GeoTIFF, e.g. EPSG:4326 (default: the scene's own CRS)"
    )
    radio.add_argument("--output", required=True, help="the GeoTIFF to write")
    radio.add_argument("--png", default=None, help="also write a PNG map here")
    radio.add_argument("--stats", default=None, help="also write statistics JSON here")

    plan = commands.add_parser("plan", help="a network plan: best server, RSS and SINR over many sites' radio maps")
    plan.add_argument("sites", help="the sites: a GeoJSON of Points or a CSV, one row per sector (see README)")
    plan.add_argument("--output", required=True, help="directory for plan.tif, plan.json, the PNGs and sites/")
    plan.add_argument("--cache", default=None, help="scene cache root (default <output>/scenes)")
    plan.add_argument("--frequency", type=float, required=True, help="carrier frequency, Hz")
    plan.add_argument("--bandwidth", type=float, default=20e6, help="carrier bandwidth, Hz (thermal noise)")
    plan.add_argument("--noise-figure", type=float, default=7.0, help="receiver noise figure, dB")
    plan.add_argument(
        "--site-radius",
        type=float,
        default=500.0,
        help="each site's scene is the square of this half side around it; beyond it the site adds nothing",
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
    plan.add_argument("--pattern", default="tr38901", help="iso | dipole | hw_dipole | tr38901: every sector's antenna")
    plan.add_argument("--polarization", default="V", help="V | H | VH | cross")
    plan.add_argument("--samples", type=float, default=1e6, help="rays per sector")
    plan.add_argument("--max-depth", type=int, default=3, help="interactions per path")
    plan.add_argument("--lattices", type=int, default=4, help="ray lattices the rays are split over")
    plan.add_argument("--seed", type=int, default=42)
    plan.add_argument("--no-diffraction", action="store_true", help="leave out first-order diffraction")
    plan.add_argument("--device", default="auto", help="auto | cuda | cpu")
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


def _tolerance(value: str) -> float | None:
    return None if value == "full" else float(value)


def _layer(values: list[str]):
    return values[0] if len(values) == 1 and values[0] in ("auto", "none") else tuple(values)


def _samples(args) -> int:
    """--samples (given as 1e6 and the like) as a whole number of rays."""
    if not float(args.samples).is_integer():
        raise InvalidSpecError("samples", f"must be a whole number, got {args.samples}")
    return int(args.samples)


def _scene_options(args) -> dict:
    """The keyword arguments of :func:`owrt.spec.make_spec` that the scene options give."""
    return {
        "buildings": _layer(args.buildings),
        "surfaces": _layer(args.surfaces),
        "terrain": args.terrain,
        "terrain_source": _layer(args.terrain_source),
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
    started = time.perf_counter()

    def progress(stage: str, message: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - started:7.2f} s] {stage}: {message}", file=sys.stderr, flush=True)

    result = compile_scene(spec, cache_dir=args.output, progress=progress, network=_network(args))
    if result.cached and not args.quiet:
        print("scene found in the cache", file=sys.stderr)
    print(result.path)
    return 0


def _radiomap(args) -> int:
    from owrt import radiomap, rt

    count = len(args.tx_lat)
    if not len(args.tx_lon) == len(args.tx_height_agl) == count:
        raise InvalidSpecError("tx-lon", "give --tx-lat, --tx-lon and --tx-height-agl once per transmitter")
    per_tx = {}
    for field, given, default in (
        ("power-dbm", args.power_dbm, 30.0),
        ("azimuth", args.azimuth, 0.0),
        ("downtilt", args.downtilt, 0.0),
    ):
        values = given or [default]
        if len(values) not in (1, count):
            raise InvalidSpecError(field, f"give one value or {count}, got {len(values)}")
        per_tx[field] = values * count if len(values) == 1 else values
    samples = _samples(args)
    started = time.perf_counter()

    def step(message: str) -> None:
        print(f"[{time.perf_counter() - started:7.2f} s] {message}", file=sys.stderr, flush=True)

    step(f"loading {args.scene}")
    scene = rt.load_scene(args.scene, device=args.device)
    for i in range(count):
        rt.add_transmitter(
            scene,
            f"tx{i}",
            latitude=args.tx_lat[i],
            longitude=args.tx_lon[i],
            height_agl=args.tx_height_agl[i],
            power_dbm=per_tx["power-dbm"][i],
            polarization=args.polarization,
            pattern=args.pattern,
            azimuth_deg=per_tx["azimuth"][i],
            downtilt_deg=per_tx["downtilt"][i],
        )
    step(
        f"solving: {count} transmitter(s), {samples:,} rays each over {args.lattices} lattice(s), depth "
        f"{args.max_depth}, diffraction {'off' if args.no_diffraction else 'on'}"
    )
    radio_map = rt.compute_radio_map(
        scene,
        frequency_hz=args.frequency,
        cell_size=args.cell_size,
        height=args.rx_height,
        samples_per_tx=samples,
        max_depth=args.max_depth,
        seed=args.seed,
        deterministic=not args.fast,
        diffraction=not args.no_diffraction,
        lattices=args.lattices,
        progress=lambda stage, message: step(message),
    )
    step(f"writing {args.output}")
    stats = radiomap.export(
        scene, radio_map, args.output, png=args.png, stats=args.stats, metric=args.metric, crs=args.crs
    )
    strongest = stats["bands"]["strongest"]
    step(
        f"covered {strongest['covered_fraction']:.1%}"
        + (f", median {strongest['median']:.1f} {stats['units']}" if "median" in strongest else "")
    )
    print(args.output)
    return 0


def _plan(args) -> int:
    from pathlib import Path

    from owrt import plan, rt

    area = None
    if any(v is not None for v in (args.area_lat, args.area_lon, args.area_radius)):
        area = {"latitude": args.area_lat, "longitude": args.area_lon, "radius_m": args.area_radius}
    network_plan = plan.make_plan(
        plan.read_sites(args.sites),
        frequency_hz=args.frequency,
        area=area,
        bbox=args.bbox,
        site_radius_m=args.site_radius,
        bandwidth_hz=args.bandwidth,
        noise_figure_db=args.noise_figure,
        min_rss_dbm=args.min_rss,
        min_sinr_db=args.min_sinr,
        cell_size_m=args.cell_size,
        rx_height_m=args.rx_height,
        pattern=args.pattern,
        polarization=args.polarization,
        samples_per_tx=_samples(args),
        max_depth=args.max_depth,
        diffraction=not args.no_diffraction,
        lattices=args.lattices,
        seed=args.seed,
    )
    started = time.perf_counter()

    def progress(stage: str, message: str) -> None:
        print(f"[{time.perf_counter() - started:7.2f} s] {stage}: {message}", file=sys.stderr, flush=True)

    if network_plan.skipped:
        progress(
            "plan",
            f"left out {len(network_plan.skipped)} site(s) whose square misses the area: "
            f"{', '.join(network_plan.skipped)}",
        )
    progress(
        "plan",
        f"{len(network_plan.sites)} sites, area +-{network_plan.radius_m:.0f} m around "
        f"{network_plan.latitude:.5f}, {network_plan.longitude:.5f}, noise {network_plan.noise_dbm:.1f} dBm",
    )
    rt.select_device(args.device)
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
    """``owrt serve`` / ``owrt worker``: the service is the edge, so only here does owrt start it."""
    import os
    from pathlib import Path

    from service.settings import Settings, is_loopback, read_keys

    overrides = {
        k: v
        for k, v in {
            "data_dir": Path(args.data_dir) if args.data_dir else None,
            "source_dir": Path(args.source_dir) if args.source_dir else None,
            "redis_url": args.redis_url,
            "host": getattr(args, "host", None),
            "port": getattr(args, "port", None),
            "api_keys": read_keys(Path(args.api_key_file)) if getattr(args, "api_key_file", None) else None,
        }.items()
        if v is not None
    }
    settings = Settings.from_env(**overrides)
    if args.command == "serve" and not settings.api_keys and not is_loopback(settings.host):
        raise InvalidSpecError(
            "host",
            f"binding {settings.host} beyond loopback needs an API key (--api-key-file or OWRT_SERVICE_API_KEYS)",
        )
    if args.command == "worker":
        from service.worker import main as worker_main

        worker_main(settings, device=args.device, parent_pid=args.parent_pid)
        return 0
    import gc
    import subprocess
    import threading

    import uvicorn

    from service.app import create_app

    # uvicorn re-raises SIGTERM after shutting down, which skips our clean-up: the workers watch this pid
    command = [
        sys.executable,
        "-m",
        "owrt.cli",
        "worker",
        "--data-dir",
        str(settings.data_dir),
        "--device",
        args.device,
        "--parent-pid",
        str(os.getpid()),
    ]
    if settings.source_dir:
        command += ["--source-dir", str(settings.source_dir)]
    if settings.redis_url:
        command += ["--redis-url", settings.redis_url]
    workers = [subprocess.Popen(command) for _ in range(args.workers)]
    stopping = threading.Event()

    def restart_dead_workers() -> None:  # poll() also reaps: no zombie stays behind
        started = [time.monotonic()] * len(workers)
        while not stopping.wait(1.0):
            for i, worker in enumerate(workers):
                if worker.poll() is not None and not stopping.is_set() and time.monotonic() - started[i] > 5.0:
                    print(
                        f"owrt serve: worker {worker.pid} exited ({worker.returncode}); starting another",
                        file=sys.stderr,
                    )
                    workers[i], started[i] = subprocess.Popen(command), time.monotonic()  # at most one start per 5 s

    monitor = threading.Thread(target=restart_dead_workers, daemon=True)
    monitor.start()
    try:
        app = create_app(settings)
        gc.freeze()  # the app's import-time objects leave the collector's view: no long full-collection pauses
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="warning")
    finally:
        stopping.set()
        monitor.join()
        for worker in workers:
            worker.terminate()
        for worker in workers:
            worker.wait(timeout=30)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (2 bad input, 3 source problem, 1 other failure)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.command in ("serve", "worker"):
            return _service(args)
        return {"scene": _compile, "radiomap": _radiomap, "plan": _plan}[args.command](args)
    except OwrtError as exc:
        code, _, label = outcome(exc)
        print(f"owrt: {label}: {exc}", file=sys.stderr)
        return code


if __name__ == "__main__":
    sys.exit(main())
