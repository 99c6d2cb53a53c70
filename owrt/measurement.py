"""The measurement grid: its layout, which cells lie inside buildings, and its sidecar JSON."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import shapely

from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from owrt.geometry.footprints import to_local
from owrt.geometry.grid import Grid, points_in_boxes
from owrt.geometry.mesh import Mesh
from owrt.writer import publish, read_ply, staging_directory, write_ply

LAYOUT = (
    "rows run south to north, columns west to east; cell k = row * columns + column owns "
    "triangles 2k and 2k+1; columns = rows = ceil(2 * radius_m / cell_size_m); the south-west "
    "corner of cell 0 is at (origin_m, origin_m) in the scene frame"
)
MAX_CELLS = 4_000_000
CELL_TOLERANCE = 1e-6  # relative: a cell size this close to side / cells is taken as that
RAY_OFFSET = 1500 * 2.0**-24  # Mitsuba starts a ray leaving a surface (1 + max |coordinate|) times this off it
UNDERGROUND_CELLS = 0.01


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
        """``surface_c<cell>m_h<height>m`` with the exact floats (repr, dots as p): 1.5 and 1.5000001 differ."""
        return f"surface_c{float(self.cell_size_m)!r}m_h{float(self.height_agl_m)!r}m".replace(".", "p")

    def grid(self) -> Grid:
        return Grid.covering(self.radius_m, self.cell_size_m)

    def sidecar(self) -> dict:
        mask = np.concatenate([[False], self.in_building, [False]])
        edges = np.flatnonzero(mask[1:] != mask[:-1])
        runs = [[int(a), int(b - a)] for a, b in zip(edges[::2], edges[1::2])]
        return {
            "layout": LAYOUT,
            "rows": self.cells,
            "columns": self.cells,
            "cell_size_m": self.cell_size_m,
            "origin_m": -self.radius_m,
            "radius_m": self.radius_m,
            "height_agl_m": self.height_agl_m,
            "triangles": 2 * self.cells**2,
            "in_building_cell_count": int(self.in_building.sum()),
            "in_building_cell_runs": runs,
        }

    @classmethod
    def from_sidecar(cls, data: dict) -> SurfaceLayout:
        mask = np.zeros(data["rows"] * data["columns"], dtype=bool)
        for start, length in data["in_building_cell_runs"]:
            mask[start : start + length] = True
        return cls(data["radius_m"], data["cell_size_m"], data["height_agl_m"], mask)


def validate(radius_m: float, cell_size_m, height_agl_m) -> tuple[float, float]:
    """Check the measurement grid arguments; errors name the field and its range.

    The cell size must divide the square's side into whole cells (to ``CELL_TOLERANCE``
    relative), so that the raster covers the scene exactly; it is returned as side / cells.
    """
    try:
        cell, height = float(cell_size_m), float(height_agl_m)
    except (TypeError, ValueError):
        raise InvalidSpecError("cell_size_m", "cell_size_m and rx_height_m must be numbers") from None
    side = 2 * radius_m
    finest = side / np.sqrt(MAX_CELLS)
    if not np.isfinite(cell) or not finest <= cell <= side:
        raise InvalidSpecError(
            "cell_size_m", f"must be in [{finest:.3g}, {side:g}] m for radius {radius_m:g} m, got {cell_size_m!r}"
        )
    cells = side / cell
    if abs(cells - round(cells)) > CELL_TOLERANCE * round(cells):
        nearest = " or ".join(f"{side / k:.9g} m ({k} cells)" for k in (math.floor(cells), math.ceil(cells)))
        raise InvalidSpecError(
            "cell_size_m",
            f"must divide the square's side of {side:g} m into whole cells, so that the raster covers "
            f"the scene exactly; the nearest such sizes are {nearest}, got {cell_size_m!r}",
        )
    if not np.isfinite(height) or not 0 < height <= 1000.0:
        raise InvalidSpecError("rx_height_m", f"must be in (0, 1000] m above ground, got {height_agl_m!r}")
    return side / round(cells), height


def lowest_height(extent_m: float, rise_m: np.ndarray) -> float:
    """The lowest receiver height of a surface draped over the ground sampled at the cell vertices, in whole cm.

    Twice Mitsuba's ray offset at the scene's largest coordinate ``extent_m``: rays reflected off
    the ground start that far from it, so a surface nearer to it misses them (on flat ground, at
    radius 250 m, 1 cm is 0.7 dB below two-ray). And at least the height by which the ground
    between the vertices rises above the surface's own ground (``rise_m``, at the cell centres
    outside buildings) in ``UNDERGROUND_CELLS`` of the cells: lower, more receivers lie underground.
    """
    rise = float(np.quantile(rise_m, 1 - UNDERGROUND_CELLS)) if rise_m.size else 0.0
    return math.ceil(100 * max(2 * RAY_OFFSET * (1 + extent_m), rise)) / 100


TERRAIN_OBJECTS = ("terrain-ground", "terrain-vegetation", "terrain-pavement", "terrain-water")


def ground_files(directory: Path) -> list[Path]:
    """The meshes of a scene's modelled ground: every terrain object, and the ground cut out under
    buildings (not traced, but heights are asked for there too)."""
    info = json.loads((directory / "scene_info.json").read_text())
    under = json.loads((directory / "terrain" / "scene_info.json").read_text()).get("under_buildings")
    files = [obj["file"] for name, obj in info["objects"].items() if name in TERRAIN_OBJECTS]
    return [directory / f for f in files + ([under["file"]] if under else [])]


def building_volumes(directory: Path, frame: SceneFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(footprints in the scene frame, base_z_m, top_z_m) of the exported buildings, one entry each."""
    features = json.loads((directory / "buildings.geojson").read_text())["features"]
    footprints = np.array([to_local(shapely.geometry.shape(f["geometry"]), frame) for f in features], dtype=object)
    base, top = (np.array([f["properties"][k] for f in features], dtype=float) for k in ("base_z_m", "top_z_m"))
    return footprints, base, top


def building_footprints(directory: Path, frame: SceneFrame):
    """The union of the exported footprints in the scene frame (empty when there are none)."""
    footprints, _, _ = building_volumes(directory, frame)
    return shapely.union_all(footprints) if len(footprints) else shapely.Polygon()


def in_building_cells(grid: Grid, receiver_z_m: np.ndarray, buildings) -> np.ndarray:
    """True for each cell whose receiver point (its centre, at ``receiver_z_m``) lies inside a building.

    ``buildings`` is :func:`building_volumes`: inside means within a footprint and between its
    base_z_m and top_z_m. Each footprint is tested only at the centres in its bounding box.
    """
    footprints, base, top = buildings
    n = grid.cells
    axis = grid.axis_m()[:-1] + grid.spacing_m / 2
    owner, rows, cols = points_in_boxes(axis, shapely.bounds(footprints).reshape(-1, 4))
    z = receiver_z_m[rows * n + cols]
    between = (base[owner] < z) & (z < top[owner])
    owner, rows, cols = owner[between], rows[between], cols[between]
    shapely.prepare(footprints)
    inside = shapely.contains_xy(footprints[owner], axis[cols], axis[rows])
    result = np.zeros(n * n, dtype=bool)
    result[rows[inside] * n + cols[inside]] = True
    return result


SURFACE_FILE, LAYOUT_FILE = "surface.ply", "layout.json"


def surface_directory(directory: Path, name: str) -> Path:
    """Where a scene keeps the measurement surface ``name``: ``measurement/<name>/``."""
    return directory / "measurement" / name


def store(directory: Path, layout: SurfaceLayout, mesh: Mesh) -> Path:
    """Publish ``measurement/<name>/`` (the mesh and its layout sidecar) into a scene directory at once.

    A surface is published once per (scene, layout): a directory another process published first is kept.
    """
    final = surface_directory(directory, layout.name)
    if final.is_dir():
        return final
    with staging_directory(final.parent) as staging:
        write_ply(staging / SURFACE_FILE, mesh)
        (staging / LAYOUT_FILE).write_text(json.dumps(layout.sidecar(), indent=1) + "\n")
        publish(staging, final)
    return final


def load_layout(directory: Path, name: str) -> SurfaceLayout:
    """The layout of a stored measurement surface (its sidecar only)."""
    return SurfaceLayout.from_sidecar(json.loads((surface_directory(directory, name) / LAYOUT_FILE).read_text()))


def load(directory: Path, name: str) -> tuple[SurfaceLayout, Mesh]:
    """The layout and mesh of a stored measurement surface."""
    return load_layout(directory, name), read_ply(surface_directory(directory, name) / SURFACE_FILE)
