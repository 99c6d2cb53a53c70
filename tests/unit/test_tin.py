"""The terrain TIN on real elevation: within the tolerance at every grid vertex, no larger than the greedy loop's."""

import math
import subprocess
import sys

import numpy as np
import pytest
import shapely

from owrt.geometry import tin
from owrt.sources.dem import read_dem
from tests.conftest import MONACO, data_file

EARTH_RADIUS_M = 6_371_008.8


def heights_m(source: str, latitude: float, longitude: float, radius_m: float) -> np.ndarray:
    """The DEM bilinear on a 1 m grid of (2 radius + 1)^2 vertices (rows south to north), as compile samples it."""
    per_lat = math.degrees(1 / EARTH_RADIUS_M)
    per_lon = per_lat / math.cos(math.radians(latitude))
    reach_lat, reach_lon = 2 * radius_m * per_lat, 2 * radius_m * per_lon
    dem = read_dem(
        (str(data_file(source)),),
        (longitude - reach_lon, latitude - reach_lat, longitude + reach_lon, latitude + reach_lat),
    )
    east, north = np.meshgrid(np.arange(-radius_m, radius_m + 1), np.arange(-radius_m, radius_m + 1))
    return dem.sample(longitude + east * per_lon, latitude + north * per_lat)


def monaco_heights_m() -> np.ndarray:
    """SRTM 3" under La Condamine, Monaco: sea level to about 150 m."""
    return heights_m("monaco/N43E007.hgt.zip", MONACO["latitude"], MONACO["longitude"], MONACO["radius_m"])


def grand_canyon_heights_m() -> np.ndarray:
    """A terrarium tile of the Grand Canyon (about 62 m pixels): a 400 m square, 1138 to 1294 m."""
    return heights_m("grandcanyon", 36.1023, -112.2363, 200.0)


def worst_error_m(heights_m: np.ndarray, faces: np.ndarray) -> float:
    """The largest distance of a grid vertex to a face that covers it, found independently of tin."""
    side = heights_m.shape[0]
    xy = np.column_stack([np.arange(side * side) % side, np.arange(side * side) // side]).astype(float)
    vertex, face = shapely.STRtree(shapely.polygons(xy[faces])).query(shapely.points(xy), predicate="intersects")
    assert np.array_equal(np.unique(vertex), np.arange(side * side)), "every grid vertex is covered"
    a, b, c = (np.column_stack([xy[faces[face, i]], heights_m.ravel()[faces[face, i]]]) for i in range(3))
    normal = np.cross(b - a, c - a)
    assert np.all(normal[:, 2] > 0), "counter-clockwise from above"
    plane = a[:, 2] - ((xy[vertex] - a[:, :2]) * normal[:, :2]).sum(axis=1) / normal[:, 2]
    return float(np.abs(plane - heights_m.ravel()[vertex]).max())


@pytest.mark.parametrize("heights, tolerance_m", [(monaco_heights_m, 0.05), (grand_canyon_heights_m, 0.05)])
def test_within_the_tolerance_everywhere_and_no_more_triangles_than_the_greedy_loop(heights, tolerance_m):
    heights_m = heights()
    faces = tin.simplify(heights_m, tolerance_m)
    assert worst_error_m(heights_m, faces) <= tolerance_m + 1e-9
    greedy = tin.greedy(heights_m, tolerance_m)
    assert worst_error_m(heights_m, greedy) <= tolerance_m + 1e-9
    assert len(faces) <= len(greedy)
    side = heights_m.shape[0]
    assert len(np.unique(faces)) < side * side / 10, "far fewer vertices than the grid"


def test_the_greedy_loop_mends_a_tin_over_the_tolerance(monkeypatch):
    """Where pydelatin's TIN leaves a vertex over the tolerance, the exact check hands it to the greedy loop."""
    import pydelatin

    heights_m = grand_canyon_heights_m()[:101, :101]
    coarse, greedy, mended = pydelatin.Delatin, tin.greedy, []
    monkeypatch.setattr(pydelatin, "Delatin", lambda h, max_error: coarse(h, max_error=10 * max_error))
    monkeypatch.setattr(tin, "greedy", lambda *args: mended.append(args) or greedy(*args))
    faces = tin.simplify(heights_m, 0.05)
    assert mended and worst_error_m(heights_m, faces) <= 0.05 + 1e-9


def test_importing_the_tin_loads_neither_scipy_nor_pydelatin():
    code = "import sys, owrt.geometry.tin; print(sorted({'scipy', 'pydelatin'} & set(sys.modules)))"
    assert (
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip() == "[]"
    )
