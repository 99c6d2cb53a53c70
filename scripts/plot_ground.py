"""Pictures of the default error-bounded ground on Monaco: docs/ground.png (250 m) and docs/ground-2000m.png.

Faces coloured by ground class, buildings left white (the ground is cut out under them); at 250 m
with their edges and a close-up of the centre, at 2000 m the classes alone (the sea decided by the
coastline and the DEM). Run: .venv/bin/python scripts/plot_ground.py
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "monaco"
COLOURS = {"ground": "#c8b48c", "vegetation": "#6aa84f", "pavement": "#999999", "water": "#3d85c6"}


def main() -> None:
    sys.path.insert(0, str(ROOT))
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from owrt.compile import compile_scene
    from owrt.spec import make_spec

    spec = make_spec(
        43.7360,
        7.4190,
        250.0,
        buildings=DATA / "monaco-latest.osm.pbf",
        terrain_source=DATA / "N43E007.hgt.zip",
        terrain_resolution_m=1.0,
    )
    fig, axes = plt.subplots(1, 2, figsize=(13, 6.5))
    total = _draw(compile_scene(spec, cache_dir=tempfile.mkdtemp()).path, axes, (250.0, 50.0), 0.08)
    axes[0].set_title(
        f"Monaco 250 m, tolerance {spec.terrain_tolerance_m:g} m: {total:,} ground triangles (full grid: 500,000)",
        fontsize=10,
    )
    axes[1].set_title("the centre, 100 m x 100 m (white: buildings, the ground cut out)", fontsize=10)
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "ground.png", dpi=110)

    spec = make_spec(
        43.7360, 7.4190, 2000.0, buildings=DATA / "monaco-latest.osm.pbf", terrain_source=DATA / "N43E007.hgt.zip"
    )
    fig, axis = plt.subplots(figsize=(7, 7))
    total = _draw(compile_scene(spec, cache_dir=tempfile.mkdtemp()).path, [axis], (2000.0,), 0.0)
    axis.set_title(
        f"Monaco 2000 m ({spec.terrain_resolution_m:g} m grid): {total:,} ground triangles; the OSM extract's\n"
        "coastline ends inside the square, the DEM decides the sea there",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(ROOT / "docs" / "ground-2000m.png", dpi=100)


def _draw(directory: Path, axes, halves_m, edge_width: float) -> int:
    """Each ground class's faces on every axis (half widths ``halves_m``); returns the face count."""
    import matplotlib.pyplot as plt  # noqa: F401  (Agg is selected by main)
    from matplotlib.collections import PolyCollection

    from owrt.writer import read_ply

    total = 0
    for name, colour in COLOURS.items():
        path = directory / "meshes" / f"terrain-{name}.ply"
        if not path.exists():
            continue
        mesh = read_ply(path)
        total += len(mesh.faces)
        for ax in axes:
            ax.add_collection(
                PolyCollection(
                    mesh.vertices[mesh.faces][:, :, :2],
                    facecolors=colour,
                    edgecolors="black" if edge_width else colour,
                    linewidths=edge_width or 0.2,
                    label=f"{name} ({len(mesh.faces):,})",
                )
            )
    for ax, half in zip(axes, halves_m):
        ax.set_xlim(-half, half)
        ax.set_ylim(-half, half)
        ax.set_aspect("equal")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
    axes[0].legend(loc="lower left", fontsize=8)
    return total


if __name__ == "__main__":
    main()
