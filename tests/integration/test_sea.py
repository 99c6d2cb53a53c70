"""The sea on real data: Monaco's coastline ends inside a 2 km square, Helsinki's is cut by its extract."""

from __future__ import annotations

import dataclasses
import functools
import time

import numpy as np
import osmium
import pytest
import shapely

from owrt.frame import SceneFrame
from owrt.geometry.footprints import square, to_local
from owrt.geometry.sea import COAST_MARGIN_M, HIGH_M, _Lattice, sea_area
from owrt.geometry.surfaces import class_polygons
from owrt.sources import read_layer
from owrt.sources.dem import read_dem
from tests.conftest import data_file

MONACO = (43.7360, 7.4190)
PLACES = {  # (latitude, longitude)
    "casino": (43.7394, 7.4276),  # Monte-Carlo casino, about 50 m up
    "jardin_exotique": (43.7312, 7.4140),  # about 100 m up
    "port_hercule": (43.7350, 7.4240),
    "open_sea": (43.7330, 7.4350),
}


@functools.cache
def monaco(radius_m: float):
    """Frame, local surface records and DEM sampler (east, north) -> m of Monaco at ``radius_m``."""
    frame = SceneFrame(*MONACO, 0.0, radius_m)
    bounds = frame.lonlat_bounds(margin_m=50.0)
    records = read_layer("surfaces", (str(data_file("monaco/monaco-latest.osm.pbf")),), bounds).surfaces
    local = [dataclasses.replace(r, geometry=to_local(r.geometry, frame)) for r in records]
    dem = read_dem((str(data_file("monaco/N43E007.hgt.zip")),), bounds)

    def height_m(east, north):
        lon, lat, _ = frame.to_geographic(east, north)
        return dem.sample(lon, lat)

    return frame, local, height_m


def coastlines(records):
    return [r.geometry for r in records if r.kind == "coastline"]


def at(frame: SceneFrame, place: str) -> shapely.Point:
    latitude, longitude = PLACES[place]
    east, north, _ = frame.to_local(longitude, latitude)
    return shapely.Point(east, north)


def test_monaco_2000m_sea_only_where_dem_and_coastline_say_so():
    frame, records, height_m = monaco(2000.0)
    sea, facts = sea_area(coastlines(records), [], square(2000.0), height_m)
    for place in ("casino", "jardin_exotique"):
        assert not sea.contains(at(frame, place)), place
    for place in ("port_hercule", "open_sea"):
        assert sea.contains(at(frame, place)), place
    # the whole coastline is one chain ending inside the square, plus one closed ring
    assert facts["coastline_dangling_count"] == 1 and facts["coastline_ring_count"] == 1
    assert facts["sea_area_from_dem_m2"] == pytest.approx(facts["sea_area_m2"])
    # the sea covers the DEM's sea-level area, not the 16 km2 square
    east, north = np.meshgrid(np.arange(-1995.0, 2000.0, 10.0), np.arange(-1995.0, 2000.0, 10.0))
    east, north = east.ravel(), north.ravel()
    h = height_m(east, north)
    at_sea = shapely.contains_xy(sea, east, north)
    assert 4.5e6 < sea.area < 7.0e6
    assert np.mean(h[at_sea] <= 1.0) > 0.9
    assert np.mean(at_sea[h <= 0.5]) > 0.95  # the sea-level cells are sea
    # sea above 10 m is only the DEM's blur at the shore, and the facts give its area
    high = at_sea & (h > HIGH_M)
    coast = shapely.union_all(coastlines(records))
    assert shapely.distance(shapely.points(east[high], north[high]), coast).max() < COAST_MARGIN_M + 30.0
    assert high.sum() * 100.0 == pytest.approx(facts["sea_area_above_high_m2"], rel=0.25)


def test_monaco_2000m_flat_terrain_assumes_no_sea():
    frame, records, _ = monaco(2000.0)
    sea, facts = sea_area(coastlines(records), [], square(2000.0))
    assert sea.is_empty and facts["sea_area_m2"] == 0 and not facts["sea_dem_checked"]
    assert facts["coastline_dangling_count"] == 1


@pytest.mark.parametrize("with_dem", [False, True])
def test_monaco_250m_sea_stays_as_before(with_dem):
    frame, records, height_m = monaco(250.0)
    polygons, counts, sea = class_polygons(records, square(250.0), height_m if with_dem else None)
    assert counts["sea_area_m2"] == pytest.approx(1385.2, abs=1.0)  # measured before the DEM check
    assert counts["coastline_dangling_count"] == 0 and counts["sea_area_rejected_by_dem_m2"] == 0
    assert polygons["water"].contains(sea)
    # the west edge of Port Hercule: a strip along the east side of the square, where the DEM blurs
    assert sea.bounds[0] > 200 and sea.bounds[2] == pytest.approx(250.0) and sea.contains(shapely.Point(245, 0))


def test_sea_polygons_on_high_ground_are_rejected():
    frame, records, height_m = monaco(2000.0)
    casino = at(frame, "casino")
    seas = [shapely.box(1000, -1900, 1900, -200), casino.buffer(300)]  # open sea; the casino hill
    sea, facts = sea_area([], seas, square(2000.0), height_m)
    assert sea.contains(at(frame, "open_sea")) and not sea.contains(casino)
    assert facts["sea_area_rejected_sea_polygons_m2"] == pytest.approx(seas[1].area, rel=0.01)
    assert sea_area([], seas, square(2000.0))[0].contains(casino)  # flat terrain: no DEM to check against


def helsinki_coastline_runs(frame: SceneFrame) -> list[shapely.LineString]:
    """Helsinki's coastline ways as the runs of nodes the extract has (most of their nodes are cut off)."""
    runs, lines = [], []
    path = str(data_file("helsinki/Helsinki.osm.pbf"))
    for way in osmium.FileProcessor(path).with_locations():
        if not isinstance(way, osmium.osm.Way) or way.tags.get("natural") != "coastline":
            continue
        run = []
        for node in way.nodes:
            if node.location.valid():
                run.append((node.location.lon, node.location.lat))
            else:
                runs.append(run)
                run = []
        runs.append(run)
    for run in runs:
        if len(run) > 1:
            lines.append(to_local(shapely.LineString(run), frame))
    return lines


def test_helsinki_dangling_fragments_flood_nothing():
    frame = SceneFrame(60.17165, 24.9443, 0.0, 1000.0)
    lines = helsinki_coastline_runs(frame)
    assert len(lines) == 4
    for radius_m, pieces in ((400.0, 0), (1000.0, 4)):  # at 400 m the fragments lie east of the square
        sea, facts = sea_area(lines, [], square(radius_m))
        assert sea.is_empty and facts["coastline_dangling_count"] == pieces


def test_helsinki_400m_has_no_sea():
    frame = SceneFrame(60.17165, 24.9443, 0.0, 400.0)
    bounds = frame.lonlat_bounds(margin_m=50.0)
    records = read_layer("surfaces", (str(data_file("helsinki/Helsinki.osm.pbf")),), bounds).surfaces
    local = [dataclasses.replace(r, geometry=to_local(r.geometry, frame)) for r in records]
    _, counts, sea = class_polygons(local, square(400.0))
    assert sea.is_empty and counts["sea_area_m2"] == 0  # the harbour lies east of the square


def test_sea_logic_is_fast():
    for radius_m, limit_s in ((250.0, 0.3), (2000.0, 1.0)):  # about 0.01 and 0.05 s unloaded
        frame, records, height_m = monaco(radius_m)
        lines = coastlines(records)
        start = time.perf_counter()
        sea_area(lines, [], square(radius_m), height_m)
        assert time.perf_counter() - start < limit_s, radius_m


def test_lattice_fills_low_harbours_and_keeps_hills():
    """On a 20 m lattice: land west of a coastline running north along x = 0, sea east of it."""

    def height_m(east, north):
        h = np.where(east < 0, 50.0, 0.0)
        h = np.where((abs(east - 250) < 50) & (abs(north) < 50), 5.0, h)  # a low mole: filled
        h = np.where((abs(east - 250) < 50) & (abs(north - 250) < 50), 50.0, h)  # a hill: stays land
        h = np.where((abs(east + 250) < 50) & (abs(north + 250) < 50), 0.0, h)  # a low basin inland: not sea
        h = np.where((east > 400) & (north > 400) & ((east > 460) != (north > 460)), 50.0, h)  # a corner cut off
        return h

    coast = shapely.LineString([(0, -500), (0, 500)])
    lattice = _Lattice(shapely.box(-500, -500, 500, 500), [coast], [], height_m)
    sea = lattice.low_sea
    assert sea.contains(shapely.Point(250, 0)) and not sea.contains(shapely.Point(250, 250))
    assert not sea.contains(shapely.Point(-250, -250))
    assert not sea.contains(shapely.Point(480, 480))  # it meets the sea only at a corner: not connected
    assert sea.area == pytest.approx(500 * 1000 - 100 * 100 - 2 * 40 * 60 - 40 * 40)
    far_high = lattice.far_high.reshape(lattice.shape)
    row = lattice.shape[0] // 2
    west = (lattice.x_edges[:-1] + lattice.x_edges[1:]) / 2 < -COAST_MARGIN_M
    assert (far_high[row] == west).all()  # the land within the margin of the coastline is not far
