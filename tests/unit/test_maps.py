"""The map page's tile geometry against pyproj's Web Mercator, and the scene square against the frame."""

import numpy as np
import pytest
from pyproj import Transformer

from owrt.errors import InvalidSpecError
from owrt.frame import SceneFrame
from service import maps

MERCATOR_HALF_WIDTH_M = 20037508.342789244  # EPSG:3857's x at 180 degrees


@pytest.mark.parametrize("z, x, y", [(0, 0, 0), (5, 16, 11), (17, 68773, 47807), (22, 2201096, 1529840)])
def test_tile_pixel_centres_are_web_mercator(z, x, y):
    lon, lat = maps.tile_lonlat(z, x, y)
    size = 2 * MERCATOR_HALF_WIDTH_M / 2**z
    centres = (np.arange(maps.TILE_PX) + 0.5) * size / maps.TILE_PX
    east, north = np.meshgrid(-MERCATOR_HALF_WIDTH_M + x * size + centres, MERCATOR_HALF_WIDTH_M - y * size - centres)
    want_lon, want_lat = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True).transform(east, north)
    assert np.abs(lon - want_lon).max() < 1e-9 and np.abs(lat - want_lat).max() < 1e-9


def test_tiles_outside_the_zoom_are_refused_by_field():
    for (z, x, y), field in (((25, 0, 0), "z"), ((3, 8, 0), "x"), ((3, 0, -1), "y")):
        with pytest.raises(InvalidSpecError) as raised:
            maps.tile_lonlat(z, x, y)
        assert raised.value.field == field


def test_scene_square_follows_the_frame():
    frame = SceneFrame(latitude=60.17, longitude=24.94, height_m=10.0, radius_m=1000.0)
    ring = np.array(maps.square_lonlat(frame))
    assert ring.shape == (4 * (maps.EDGE_POINTS - 1) + 1, 2) and (ring[0] == ring[-1]).all()
    east, north, _ = frame.to_local(ring[:, 0], ring[:, 1])
    # every point on the square's outline, and all four sides walked; read back on the ellipsoid rather
    # than on the frame's plane (a map outline has no height), each point is within 2 mm of it at 1 km
    assert np.abs(np.maximum(np.abs(east), np.abs(north)) - 1000.0).max() < 2e-3
    assert {(round(a), round(b)) for a, b in zip(east, north)} >= {(-1000, -1000), (1000, -1000), (1000, 1000), (-1000, 1000)}


def test_colour_table_runs_through_the_legend_stops():
    stops = [[int(c[i:i + 2], 16) for i in (1, 3, 5)] for c in maps.COLORMAP]
    assert maps.LUT.shape == (256, 3)
    assert maps.LUT[0].tolist() == stops[0] and maps.LUT[-1].tolist() == stops[-1]
    assert maps.LUT[128].tolist() == pytest.approx(stops[4], abs=3)  # the middle stop, at the legend's middle label
