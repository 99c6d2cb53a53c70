"""Command line: ``owrt scene compile``."""

from __future__ import annotations

import argparse
import logging
import sys
import time

from owrt.errors import InvalidSpecError, OwrtError, SourceDataError, SourceUnavailableError

EXIT_INVALID, EXIT_SOURCE, EXIT_OTHER = 2, 3, 1


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="owrt", description="Radio digital twins of real places.")
    commands = parser.add_subparsers(dest="command", required=True)
    scene = commands.add_parser("scene", help="scene commands").add_subparsers(dest="scene_command", required=True)
    compile_ = scene.add_parser("compile", help="compile a place into a Sionna RT scene directory")
    compile_.add_argument("--lat", type=float, required=True, help="latitude of the centre, degrees")
    compile_.add_argument("--lon", type=float, required=True, help="longitude of the centre, degrees")
    compile_.add_argument("--radius", type=float, required=True, help="half the side of the square, metres")
    compile_.add_argument("--output", required=True, help="cache root: the scene directory is made inside it")
    compile_.add_argument("--buildings", nargs="+", default=["auto"],
                          help="'auto', 'none', or OSM (.osm.pbf/.osm/.json) / Overture (.parquet) files")
    compile_.add_argument("--surfaces", nargs="+", default=["auto"],
                          help="'auto' (the OSM building files), 'none', or OSM / Overture files")
    compile_.add_argument("--terrain", default="elevation", help="elevation | flat | none")
    compile_.add_argument("--terrain-source", nargs="+", default=["auto"],
                          help="'auto', GeoTIFF / .hgt / .hgt.zip files, or a directory of terrarium tiles")
    compile_.add_argument("--terrain-resolution", type=float, default=None, help="terrain grid spacing, metres")
    compile_.add_argument("--material-profile", default="itu", help="itu | uniform")
    compile_.add_argument("--storey-height", type=float, default=3.0, help="metres per level")
    compile_.add_argument("--max-radius", type=float, default=None, help="largest radius accepted, metres")
    compile_.add_argument("--quiet", action="store_true", help="print only the scene directory")
    return parser


def _layer(values: list[str]):
    return values[0] if len(values) == 1 and values[0] in ("auto", "none") else tuple(values)


def _compile(args) -> int:
    from owrt.compile import compile_scene
    from owrt.spec import DEFAULT_MAX_RADIUS_M, make_spec

    spec = make_spec(
        args.lat, args.lon, args.radius,
        buildings=_layer(args.buildings), surfaces=_layer(args.surfaces), terrain=args.terrain,
        terrain_source=_layer(args.terrain_source), material_profile=args.material_profile,
        terrain_resolution_m=args.terrain_resolution, storey_height_m=args.storey_height,
        max_radius_m=args.max_radius or DEFAULT_MAX_RADIUS_M,
    )
    started = time.perf_counter()

    def progress(stage: str, message: str) -> None:
        if not args.quiet:
            print(f"[{time.perf_counter() - started:7.2f} s] {stage}: {message}", file=sys.stderr, flush=True)

    result = compile_scene(spec, cache_dir=args.output, progress=progress)
    if result.cached and not args.quiet:
        print("scene found in the cache", file=sys.stderr)
    print(result.path)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit code (2 bad input, 3 source problem, 1 other failure)."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        return _compile(args)
    except InvalidSpecError as exc:
        print(f"owrt: invalid input: {exc}", file=sys.stderr)
        return EXIT_INVALID
    except (SourceDataError, SourceUnavailableError) as exc:
        print(f"owrt: source problem: {exc}", file=sys.stderr)
        return EXIT_SOURCE
    except OwrtError as exc:
        print(f"owrt: {exc}", file=sys.stderr)
        return EXIT_OTHER


if __name__ == "__main__":
    sys.exit(main())
