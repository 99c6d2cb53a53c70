"""The sea: faces of the square behind coastlines (land on the left), checked against the DEM.

Coastline pieces that cross the square or close on themselves split it into faces, and each
face is sea or land by the direction of the coastline along its border. A piece that ends
inside the square (the extract was cut) splits nothing, so a face it lies in is not decided by
the coastline: with a DEM it is sea where it is low and connected to the sea side of a
coastline; without one it is land. A sea face (or sea polygon) the DEM puts above
``HIGH_M`` away from the coast is land.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from owrt.geometry.footprints import polygon_parts

HeightSampler = Callable[[np.ndarray, np.ndarray], np.ndarray]  # (east, north) -> metres above sea level

LATTICE_M = 20.0  # DEM sample spacing for the checks; the lattice has at most MAX_LATTICE_CELLS a side
MAX_LATTICE_CELLS = 400
SEA_LEVEL_M = 1.0  # the DEM at or below this is sea level
HIGH_M = 10.0  # the DEM above this is land...
COAST_MARGIN_M = 100.0  # ...farther than this from the coast (an SRTM3 cell blurs the shore)
HIGH_FRACTION = 0.1  # a sea face with more of its area high and far from the coast is land
SEED_STEPS = (1, 2, 3)  # the sea side of a coastline: lattice steps to its right


def sea_area(
    coastlines: list[BaseGeometry], seas: list[BaseGeometry], region: Polygon, height_m: HeightSampler | None = None
) -> tuple[BaseGeometry, dict]:
    """The sea in ``region`` and facts on how it was decided.

    Parameters
    ----------
    coastlines : lines in local metres, land on their left.
    seas : polygons that are sea by their source (Overture ``sea``/``ocean``).
    region : the scene square.
    height_m : DEM height above sea level at (east, north) in metres; None for flat terrain.
    """
    pieces = _coast_pieces(coastlines, region)
    facts = {
        "coastline_count": len(coastlines),
        "coastline_piece_count": len(pieces),
        "coastline_ring_count": sum(p.is_closed for p in pieces),
        "coastline_dangling_count": sum(not p.is_closed and not _crosses(p, region) for p in pieces),
        "sea_dem_checked": height_m is not None,
    }
    lattice = _Lattice(region, pieces, seas, height_m) if height_m is not None and (pieces or seas) else None
    coast_sea, coast_facts = _coast_sea(pieces, region, lattice)
    sea_parts, rejected = [], 0.0
    for part in polygon_parts(shapely.union_all(seas).intersection(region)) if seas else []:
        if lattice is not None and lattice.high([part])[0]:
            rejected += part.area
        else:
            sea_parts.append(part)
    sea = polygon_parts(shapely.union_all([coast_sea, *sea_parts]))
    sea = shapely.union_all(sea) if sea else Polygon()
    facts.update(coast_facts)
    facts["sea_area_from_sea_polygons_m2"] = round(float(sum(p.area for p in sea_parts)), 1)
    facts["sea_area_rejected_sea_polygons_m2"] = round(rejected, 1)
    if lattice is not None:
        facts["sea_area_above_high_m2"] = round(lattice.high_area_m2(sea), 1)
    facts["sea_area_m2"] = round(sea.area, 1)
    return sea, facts


def sea_warnings(facts: dict) -> list[str]:
    """Warnings for a scene whose sea was not decided by the coastline alone."""
    notes = []
    if facts.get("coastline_dangling_count"):
        how = "the DEM decided the sea there" if facts["sea_dem_checked"] else "no sea assumed there (flat terrain)"
        notes.append(f"{facts['coastline_dangling_count']} coastline pieces end inside the square: {how}")
    for key, text in (
        (
            "sea_area_rejected_by_dem_m2",
            f"m2 of sea behind the coastline lie above {HIGH_M:g} m on the DEM: taken as land",
        ),
        ("sea_area_rejected_sea_polygons_m2", f"m2 of sea polygons lie above {HIGH_M:g} m on the DEM: taken as land"),
        ("sea_area_from_dem_m2", "m2 of sea taken from the DEM (low, next to the sea side of a coastline)"),
    ):
        if facts.get(key):
            notes.append(f"{facts[key]:.0f} {text}")
    return notes


def _coast_pieces(coastlines: list[BaseGeometry], region: Polygon) -> list[shapely.LineString]:
    """The coastlines inside ``region``, joined end to start where they meet."""
    clipped = [g for g in (c.intersection(region) for c in coastlines) if not g.is_empty]
    lines = [p for g in clipped for p in shapely.get_parts(g) if p.geom_type == "LineString"]
    if not lines:
        return []
    merged = shapely.line_merge(shapely.MultiLineString(lines), directed=True)
    return [p for p in shapely.get_parts(merged) if p.length > 0]


def _crosses(piece: shapely.LineString, region: Polygon) -> bool:
    """Whether both ends of an open piece lie on the border of ``region``."""
    ends = shapely.points(np.asarray(piece.coords)[[0, -1]])
    return bool((shapely.distance(ends, region.exterior) < 1e-6).all())


def _coast_sea(pieces, region: Polygon, lattice: _Lattice | None) -> tuple[BaseGeometry, dict]:
    """The sea behind the coastline pieces, checked and completed by the DEM, and facts.

    The faces the coastline decides are sea by its vote unless the DEM finds them high. The
    rest (a piece ends inside, no coastline on the border, or the DEM found them high) are cut
    again along the DEM's sea-level line: there a face is sea by the vote of the coastline on
    its border if it has one, else if it lies in ``lattice.low_sea``.
    """
    facts = {"sea_area_from_coastline_m2": 0.0, "sea_area_rejected_by_dem_m2": 0.0, "sea_area_from_dem_m2": 0.0}
    if not pieces:
        return Polygon(), facts
    coast = shapely.MultiLineString(pieces)
    faces, decided, voted_sea = _faces([region.exterior, coast], pieces)
    high = lattice.high(faces) if lattice is not None else np.zeros(len(faces), bool)
    sea = list(faces[voted_sea & ~high])
    facts["sea_area_from_coastline_m2"] = round(float(shapely.area(faces[voted_sea & ~high]).sum()), 1)
    facts["sea_area_rejected_by_dem_m2"] = round(float(shapely.area(faces[voted_sea & high]).sum()), 1)
    left = faces[~decided | voted_sea & high]
    if lattice is not None and len(left):
        fine, fine_decided, fine_voted = _faces([region.exterior, coast, lattice.low_sea.boundary], pieces)
        point = shapely.point_on_surface(fine)
        in_left = np.isin(np.arange(len(fine)), shapely.STRtree(left).query(point, predicate="within")[0])
        low = shapely.contains_xy(lattice.low_sea, *shapely.get_coordinates(point).T)
        from_dem = in_left & np.where(fine_decided, fine_voted & ~lattice.high(fine), low)
        sea += list(fine[from_dem])
        facts["sea_area_from_dem_m2"] = round(float(shapely.area(fine[from_dem]).sum()), 1)
    return shapely.union_all(sea) if sea else Polygon(), facts


def _faces(lines, pieces) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The faces ``lines`` cut, whether the coastline decides each, and whether it votes it sea.

    The coastline decides a face it borders unless a piece ends inside the face; a face that
    runs against the coastline lies on its right, the sea side.
    """
    faces, cuts, dangles, _ = shapely.polygonize_full(shapely.get_parts(shapely.unary_union(lines)))
    faces = shapely.orient_polygons(shapely.get_parts(faces))  # each face lies left of its edges
    loose = np.zeros(len(faces), bool)
    ends = shapely.line_interpolate_point(shapely.get_parts(shapely.union_all([cuts, dangles])), 0.5, normalized=True)
    loose[shapely.STRtree(faces).query(ends, predicate="within")[1]] = True
    votes, on_coast = _votes(faces, pieces)
    decided = on_coast & ~loose
    return faces, decided, decided & (votes < 0)


def _votes(faces: np.ndarray, pieces) -> tuple[np.ndarray, np.ndarray]:
    """Per face, the length of its border along the coastline minus that against it, and whether it has any."""
    coords = [np.asarray(p.coords) for p in pieces]
    segments = shapely.linestrings(np.concatenate([np.stack([c[:-1], c[1:]], 1) for c in coords]))
    direction = np.concatenate([c[1:] - c[:-1] for c in coords])
    rings, face_of_ring = shapely.get_rings(faces, return_index=True)
    xy, ring_of = shapely.get_coordinates(rings, return_index=True)
    same = ring_of[1:] == ring_of[:-1]
    start, end, face = xy[:-1][same], xy[1:][same], face_of_ring[ring_of[:-1][same]]
    edge, segment = shapely.STRtree(segments).query_nearest(
        shapely.points((start + end) / 2), max_distance=1e-4, all_matches=False
    )
    step = end[edge] - start[edge]
    weight = np.sign(np.einsum("ij,ij->i", step, direction[segment])) * np.linalg.norm(step, axis=1)
    votes = np.bincount(face[edge], weight, minlength=len(faces))
    return votes, np.bincount(face[edge], minlength=len(faces)) > 0


class _Lattice:
    """DEM heights at the centres of a lattice of cells over the square, row 0 at the north."""

    def __init__(self, region: Polygon, pieces, seas, height_m: HeightSampler):
        west, south, east, north = region.bounds
        self.shape = tuple(
            min(max(int(np.ceil(d / LATTICE_M)), 1), MAX_LATTICE_CELLS) for d in (north - south, east - west)
        )
        self.x_edges = np.linspace(west, east, self.shape[1] + 1)
        self.y_edges = np.linspace(north, south, self.shape[0] + 1)
        self.step_m = min(self.y_edges[0] - self.y_edges[1], self.x_edges[1] - self.x_edges[0])
        x, y = np.meshgrid((self.x_edges[:-1] + self.x_edges[1:]) / 2, (self.y_edges[:-1] + self.y_edges[1:]) / 2)
        self.x, self.y = x.ravel(), y.ravel()
        self.centres = shapely.STRtree(shapely.points(self.x, self.y))
        self.cell_area_m2 = region.area / x.size
        self.heights_m = np.asarray(height_m(self.x, self.y), float)
        self.far_high = ~self._near(pieces, seas, region) & (self.heights_m > HIGH_M)
        self.low_sea = self._low_sea(pieces)

    def _near(self, pieces, seas, region: Polygon) -> np.ndarray:
        """Whether each cell centre lies within ``COAST_MARGIN_M`` of a coastline or a sea polygon's shore.

        The shores are cut into segments no longer than a cell, and each segment is measured
        against the centres of the window of cells around it that the margin can reach.
        """
        near = np.zeros(self.x.size, bool)
        shores = [*pieces, *(s.boundary.intersection(region) for s in seas)]
        if not shores:
            return near
        dx, dy = self.x_edges[1] - self.x_edges[0], self.y_edges[0] - self.y_edges[1]
        parts = shapely.segmentize(shapely.get_parts(shapely.get_parts(shores)), max(dx, dy))
        xy, part = shapely.get_coordinates(parts, return_index=True)
        if not len(xy):
            return near
        same = part[1:] == part[:-1]
        single = np.bincount(part, minlength=len(parts))[part] == 1  # a point: a segment of no length
        a = np.concatenate([xy[:-1][same], xy[single]])
        b = np.concatenate([xy[1:][same], xy[single]])
        col = np.floor(((a[:, 0] + b[:, 0]) / 2 - self.x_edges[0]) / dx).astype(int)[:, None]  # the cell of the middle
        row = np.floor((self.y_edges[0] - (a[:, 1] + b[:, 1]) / 2) / dy).astype(int)[:, None]
        reach = max(dx, dy) / 2 + COAST_MARGIN_M + np.hypot(dx, dy) / 2  # from that cell's centre
        dr, dc = np.mgrid[-int(reach // dy) - 1 : int(reach // dy) + 2, -int(reach // dx) - 1 : int(reach // dx) + 2]
        disc = np.hypot(dr * dy, dc * dx) <= reach
        rows, cols = row + dr[disc], col + dc[disc]  # (segment, window cell)
        px = self.x_edges[0] + (cols + 0.5) * dx - a[:, :1]
        py = self.y_edges[0] - (rows + 0.5) * dy - a[:, 1:]
        ux, uy = (b - a).T[:, :, None]
        t = np.clip((px * ux + py * uy) / np.maximum(ux * ux + uy * uy, 1e-12), 0.0, 1.0)
        hit = (px - t * ux) ** 2 + (py - t * uy) ** 2 <= COAST_MARGIN_M**2
        hit &= (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        near[rows[hit] * self.shape[1] + cols[hit]] = True
        return near

    def _low_sea(self, pieces) -> BaseGeometry:
        """The cells at sea level connected to a cell just right of a coastline, as a polygon.

        The low cells' row runs unite into polygons, one per 4-connected group of cells (runs
        that meet only at a corner stay apart); those holding a seed cell are kept. Land they
        enclose (cells not 4-connected to the lattice's border) that stays below ``HIGH_M``
        (a blurred harbour) is filled in.
        """
        low = self.heights_m <= SEA_LEVEL_M
        seeds = [np.empty((0, 2))]
        for piece in pieces:
            c = np.asarray(shapely.segmentize(piece, self.step_m).coords)
            d = c[1:] - c[:-1]
            right = np.column_stack([d[:, 1], -d[:, 0]]) / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
            seeds += [(c[:-1] + c[1:]) / 2 + k * self.step_m * right for k in SEED_STEPS]
        row, col = self._cell(np.concatenate(seeds))
        seed = np.unique(row * self.shape[1] + col)
        seed = seed[low[seed]]
        if not len(seed):
            return Polygon()
        parts = np.array(polygon_parts(self._cells_polygon(low.reshape(self.shape))), dtype=object)
        kept = parts[np.unique(shapely.STRtree(shapely.points(self.x[seed], self.y[seed])).query(parts, "contains")[0])]
        if not len(kept):
            return Polygon()
        sea = kept[0] if len(kept) == 1 else shapely.MultiPolygon(list(kept))  # parts of one union: already apart
        frame = shapely.box(self.x_edges[0], self.y_edges[-1], self.x_edges[-1], self.y_edges[0])
        rest = np.array(polygon_parts(frame.difference(sea)), dtype=object)
        holes = rest[~shapely.intersects(rest, frame.exterior)] if len(rest) else rest  # enclosed by the sea
        if not len(holes):
            return sea
        hole, cell = self.centres.query(holes, "contains")
        peak_m = np.full(len(holes), -np.inf)
        np.maximum.at(peak_m, hole, self.heights_m[cell])
        return shapely.union_all([sea, *holes[peak_m <= HIGH_M]])

    def _cells_polygon(self, mask: np.ndarray) -> BaseGeometry:
        """The cells of ``mask`` as the union of their row runs."""
        runs = np.diff(np.pad(mask, ((0, 0), (1, 1))).astype(np.int8), axis=1)  # +1 where a run starts, -1 after it
        (rows, first), (_, after) = np.nonzero(runs == 1), np.nonzero(runs == -1)
        boxes = shapely.box(self.x_edges[first], self.y_edges[rows + 1], self.x_edges[after], self.y_edges[rows])
        return shapely.union_all(boxes) if len(boxes) else Polygon()

    def _cell(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of the cells holding the points ``xy`` that lie in the lattice."""
        col = np.searchsorted(self.x_edges, xy[:, 0]) - 1
        row = np.searchsorted(-self.y_edges, -xy[:, 1]) - 1
        inside = (row >= 0) & (row < self.shape[0]) & (col >= 0) & (col < self.shape[1])
        return row[inside], col[inside]

    def high(self, polygons) -> np.ndarray:
        """Whether more than ``HIGH_FRACTION`` of each polygon's cells are high and far from the coast."""
        polygon, cell = self.centres.query(polygons, "contains")
        cells = np.bincount(polygon, minlength=len(polygons))
        bad = np.bincount(polygon[self.far_high[cell]], minlength=len(polygons))
        return bad > HIGH_FRACTION * np.maximum(cells, 1)

    def high_area_m2(self, sea: BaseGeometry) -> float:
        """The area of ``sea`` where the DEM is above ``HIGH_M`` (near the coast: an SRTM cell blurs it)."""
        shapely.prepare(sea)
        return float((shapely.contains_xy(sea, self.x, self.y) & (self.heights_m > HIGH_M)).sum() * self.cell_area_m2)
