"""The measurement grid: its layout, which cells lie inside buildings, and its sidecar JSON."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import shapely

from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.geometry.footprints import to_local
from owrt.geometry.grid import Grid
from owrt.geometry.mesh import Mesh
from owrt.writer import read_ply, replace_atomically, write_ply

LAYOUT = (
    "rows run south to north, columns west to east; cell k = row * columns + column owns "
    "triangles 2k and 2k+1; columns = rows = ceil(2 * radius_m / cell_size_m); the south-west "
    "corner of cell 0 is at (origin_m, origin_m) in the scene frame"
)
MAX_CELLS = 4_000_000


@dataclasses.dataclass
class SurfaceLayout:
    """What the sidecar states: the grid, the receiver height and the cells inside buildings."""

    radius_m: float
    cell_size_m: float
    height_agl_m: float
    in_building: np.ndarray  # bool per cell, in cell order

    @property
    def cells(self) -> int:
        """Cells along each side (rows = columns)."""
        return Grid.covering(self.radius_m, self.cell_size_m).cells

    @property
    def name(self) -> str:
        return f"surface_c{self.cell_size_m:g}m_h{self.height_agl_m:g}m".replace(".", "p")  # an id without dots

    def grid(self) -> Grid:
        return Grid.covering(self.radius_m, self.cell_size_m)

    def sidecar(self) -> dict:
        mask = np.concatenate([[False], self.in_building, [False]])
        edges = np.flatnonzero(mask[1:] != mask[:-1])
        runs = [[int(a), int(b - a)] for a, b in zip(edges[::2], edges[1::2])]
        return {
            "layout": LAYOUT, "rows": self.cells, "columns": self.cells, "cell_size_m": self.cell_size_m,
            "origin_m": -self.radius_m, "radius_m": self.radius_m, "height_agl_m": self.height_agl_m,
            "triangles": 2 * self.cells**2, "in_building_cell_count": int(self.in_building.sum()),
            "in_building_cell_runs": runs,
        }

    @classmethod
    def from_sidecar(cls, data: dict) -> "SurfaceLayout":
        mask = np.zeros(data["rows"] * data["columns"], dtype=bool)
        for start, length in data["in_building_cell_runs"]:
            mask[start:start + length] = True
        return cls(data["radius_m"], data["cell_size_m"], data["height_agl_m"], mask)


def validate(radius_m: float, cell_size_m, height_agl_m) -> tuple[float, float]:
    """Check the measurement grid arguments; errors name the field and its range."""
    try:
        cell, height = float(cell_size_m), float(height_agl_m)
    except (TypeError, ValueError):
        raise InvalidSpecError("cell_size", "cell_size and height must be numbers") from None
    finest = 2 * radius_m / np.sqrt(MAX_CELLS)
    if not np.isfinite(cell) or not finest <= cell <= 2 * radius_m:
        raise InvalidSpecError("cell_size", f"must be in [{finest:.3g}, {2 * radius_m:g}] m for radius {radius_m:g} m, got {cell_size_m!r}")
    if not np.isfinite(height) or not 0.0 <= height <= 1000.0:
        raise InvalidSpecError("height", f"must be in [0, 1000] m above ground, got {height_agl_m!r}")
    return cell, height


def building_footprints(directory: Path, frame: SceneFrame):
    """The union of the exported footprints in the scene frame (empty when there are none)."""
    features = json.loads((directory / "buildings.geojson").read_text())["features"]
    shapes = [to_local(shapely.geometry.shape(f["geometry"]), frame) for f in features]
    return shapely.union_all(shapes) if shapes else shapely.Polygon()


def in_building_cells(grid: Grid, footprints) -> np.ndarray:
    """True for each cell whose centre lies inside a building footprint."""
    if footprints.is_empty:
        return np.zeros(grid.cells**2, dtype=bool)
    shapely.prepare(footprints)
    return shapely.contains_xy(footprints, *grid.cell_centres())


def store(directory: Path, layout: SurfaceLayout, mesh: Mesh) -> Path:
    """Write ``measurement/<name>.ply`` and its ``.json`` sidecar into a scene directory."""
    folder = directory / "measurement"
    folder.mkdir(exist_ok=True)
    ply = folder / f"{layout.name}.ply"
    replace_atomically(ply, lambda p: write_ply(p, mesh))
    replace_atomically(folder / f"{layout.name}.json",
                        lambda p: p.write_text(json.dumps(layout.sidecar(), indent=1) + "\n"))
    return ply


def load(directory: Path, name: str) -> tuple[SurfaceLayout, Mesh]:
    """The layout and mesh of a stored measurement surface."""
    folder = directory / "measurement"
    data = json.loads((folder / f"{name}.json").read_text())
    return SurfaceLayout.from_sidecar(data), read_ply(folder / f"{name}.ply")
