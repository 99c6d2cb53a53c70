"""The frame against an independent oracle: geocentric coordinates rotated into east-north-up."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Transformer

from owrt.frame import SceneFrame

GEOCENTRIC = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)


def enu_oracle(frame: SceneFrame, lon, lat, h):
    """ENU by the textbook rotation of ECEF differences (not the PROJ topocentric step)."""
    x0 = np.array(GEOCENTRIC.transform(frame.longitude, frame.latitude, frame.height_m))
    x = np.array(GEOCENTRIC.transform(lon, lat, h))
    phi, lam = np.radians(frame.latitude), np.radians(frame.longitude)
    rotation = np.array(
        [
            [-np.sin(lam), np.cos(lam), 0],
            [-np.sin(phi) * np.cos(lam), -np.sin(phi) * np.sin(lam), np.cos(phi)],
            [np.cos(phi) * np.cos(lam), np.cos(phi) * np.sin(lam), np.sin(phi)],
        ]
    )
    return rotation @ (x - x0)


centres = st.tuples(st.floats(-89, 89), st.floats(-180, 180), st.floats(-100, 3000))
offsets = st.tuples(st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-500, 500))


@settings(max_examples=200, deadline=None)
@given(centres, offsets)
def test_round_trip_within_a_millimetre(centre, offset):
    frame = SceneFrame(*centre, radius_m=5000.0)
    lon, lat, h = frame.to_geographic(*offset)
    back = np.array(frame.to_local(lon, lat, h))
    assert np.all(np.abs(back - np.array(offset)) < 1e-3)


@settings(max_examples=100, deadline=None)
@given(centres, offsets)
def test_local_coordinates_match_the_rotation_oracle(centre, offset):
    frame = SceneFrame(*centre, radius_m=5000.0)
    lon, lat, h = frame.to_geographic(*offset)
    assert np.allclose(enu_oracle(frame, lon, lat, h), offset, atol=1e-3)


@settings(max_examples=200, deadline=None)
@given(centres, offsets)
def test_numpy_transform_is_the_proj_pipeline_it_records(centre, offset):
    """The frame's own geodesy against PROJ running the pipeline that provenance records: within 1e-6 m."""
    frame = SceneFrame(*centre, radius_m=5000.0)
    proj = Transformer.from_pipeline(frame.proj_pipeline)
    lon, lat, h = frame.to_geographic(*offset)
    proj_lon, proj_lat, proj_h = proj.transform(*offset, direction="INVERSE")
    metres = np.radians(1.0) * 6_378_137.0
    assert abs((lon - proj_lon + 180) % 360 - 180) * metres * np.cos(np.radians(proj_lat)) < 1e-6
    assert abs(lat - proj_lat) * metres < 1e-6 and abs(h - proj_h) < 1e-6
    assert np.allclose(
        frame.to_local(proj_lon, proj_lat, proj_h), proj.transform(proj_lon, proj_lat, proj_h), rtol=0, atol=1e-6
    )


def test_scalars_broadcast_against_arrays_as_in_proj():
    frame = SceneFrame(43.736, 7.419, 49.6, 250.0)
    proj = Transformer.from_pipeline(frame.proj_pipeline)
    latitudes, heights = np.array([43.735, 43.736, 43.737]), np.array([0.0, 10.0, 20.0])
    expected = proj.transform(np.full(3, 7.42), latitudes, np.zeros(3))
    assert np.allclose(frame.to_local(7.42, latitudes), expected, rtol=0, atol=1e-6)
    expected = proj.transform(np.full(3, 7.42), np.full(3, 43.736), heights)
    assert np.allclose(frame.to_local(7.42, 43.736, heights), expected, rtol=0, atol=1e-6)
    lon, lat, h = frame.to_geographic(np.zeros(3), 10.0, heights)
    proj_lon, proj_lat, proj_h = proj.transform(np.zeros(3), np.full(3, 10.0), heights, direction="INVERSE")
    assert np.allclose([lon, lat], [proj_lon, proj_lat], rtol=0, atol=1e-11) and np.allclose(
        h, proj_h, rtol=0, atol=1e-6
    )


def test_centre_is_origin_and_bounds_enclose_the_square():
    frame = SceneFrame(43.736, 7.419, 49.6, 250.0)
    assert np.allclose(frame.to_local(7.419, 43.736, 49.6), 0, atol=1e-9)
    west, south, east, north = frame.lonlat_bounds()
    corners = frame.to_geographic([-250, 250, 250, -250], [-250, -250, 250, 250])
    assert west <= corners[0].min() and east >= corners[0].max()
    assert south <= corners[1].min() and north >= corners[1].max()
    # one degree of latitude is about 111.1 km here: 500 m is about 0.0045 degrees
    assert abs((north - south) - 500 / 111_100) < 1e-4


@settings(max_examples=30, deadline=None)
@given(centres, st.sampled_from([(250.0, 1.0), (1000.0, 1.0), (2000.0, 2.0), (5000.0, 5.0)]))
def test_lattice_transform_matches_the_transform_at_every_vertex(centre, size):
    """The interpolated lattice against the transform at every vertex: within 1 mm, and up exactly linear in height."""
    radius_m, spacing_m = size
    frame = SceneFrame(*centre, radius_m=radius_m)
    axis = np.linspace(-radius_m, radius_m, int(2 * radius_m / spacing_m) + 1)[
        ::7
    ]  # a sparser lattice, same shape of error
    lon, lat, up_0, up_per_m = frame.lattice_to_geographic(axis, step=3)
    east, north = (a.ravel() for a in np.meshgrid(axis, axis))
    exact_lon, exact_lat, _ = frame.to_geographic(east, north)
    metres = np.radians(1.0) * 6_371_000.0
    assert np.abs((lon - exact_lon + 180) % 360 - 180).max() * metres * np.cos(np.radians(lat)).max() < 1e-3
    assert np.abs(lat - exact_lat).max() * metres < 1e-3
    h = np.random.default_rng(0).uniform(-100, 3000, len(east))
    assert np.abs(up_0 + up_per_m * h - frame.to_local(exact_lon, exact_lat, h)[2]).max() < 1e-3
