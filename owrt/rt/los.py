"""Exact line of sight: the direct path from each transmitter to every triangle of a measurement surface.

Sionna defines a radio-map cell's value as the mean over its area of |h|^2 for an ideal isotropic
receiver. For the direct path that is the mean of (lambda / 4 pi d)^2 |f|^2 over the visible part
of the triangle, with f the transmitter's field in the world frame: Sionna's own antenna patterns,
turned by the transmitter's orientation (``antenna_pattern_to_world_implicit``, as its path solver
does) and summed over the array's antennas with Sionna's default precoding 1 / sqrt(N). Visibility
is one Mitsuba ``ray_test`` through the scene's meshes per point; the pattern is evaluated only
toward the points that see, and the points and their means stay in Dr.Jit.

The mean over a triangle is taken at the centroids of its subdivision into m x m equal triangles
(exact for an affine triangle's area): m = COARSE everywhere, then m = FINE for the triangles whose
coarse samples disagree on visibility (a shadow edge crosses them) or whose gain varies by more
than REFINE_DB (near the transmitter, in a pattern's null). A single-element array is supported
(the arrays owrt makes); a planar array of several elements would need its phase shifts, and
:func:`supported` says so.
"""

from __future__ import annotations

import numpy as np

COARSE, FINE = 4, 32  # samples per triangle: 16, and 1,024 where a shadow edge or a steep gain is near
REFINE_DB = 0.5  # coarse samples spanning more than this (near the transmitter, a pattern null) go FINE
CHUNK_POINTS = 1 << 21  # points per batch of rays (memory: about 200 B a point)


def supported(scene) -> bool:
    """Whether the transmit array is one element (one position, any number of polarized patterns)."""
    array = scene.tx_array
    return array is not None and array.array_size == 1


def centroids(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Barycentric (a, b) of the centroids of the m x m equal triangles a triangle divides into:
    the point is v0 + a (v1 - v0) + b (v2 - v0)."""
    i, j = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    up, down = i + j <= m - 1, i + j <= m - 2
    a = np.concatenate([3 * i[up] + 1, 3 * i[down] + 2]) / (3 * m)
    b = np.concatenate([3 * j[up] + 1, 3 * j[down] + 2]) / (3 * m)
    return a, b


def transmitter_position(transmitter) -> np.ndarray:
    """[x, y, z] of a Sionna transmitter in the scene frame."""
    return np.array([float(np.asarray(c).ravel()[0]) for c in (transmitter.position.x, transmitter.position.y,
                                                              transmitter.position.z)])  # fmt: skip


def orientation(azimuth_deg: float, downtilt_deg: float):
    """Sionna's orientation (``mi.Point3f``: yaw about z from east anticlockwise, then pitch about y,
    down positive) of an antenna whose boresight is ``azimuth_deg`` from north clockwise and
    ``downtilt_deg`` below the horizon."""
    import mitsuba as mi

    return mi.Point3f(float(np.radians(90.0 - float(azimuth_deg))), float(np.radians(float(downtilt_deg))), 0.0)


def _field(scene, transmitter, k_world):
    """Dr.Jit arrays |f_theta|^2 and |f_phi|^2 of the transmitter's field toward unit ``k_world``
    (``mi.Vector3f``), in the world's spherical basis (theta from the zenith)."""
    return _array_field(scene.tx_array.antenna_pattern.patterns, transmitter.orientation, k_world)


def _array_field(patterns, turned, k_world):
    """|f_theta|^2 and |f_phi|^2 toward ``k_world`` of Sionna's ``patterns`` turned by the orientation
    ``turned``, the array's antennas adding with weights 1 / sqrt(N)."""
    import drjit as dr
    import mitsuba as mi
    from sionna.rt.antenna_pattern import antenna_pattern_to_world_implicit
    from sionna.rt.utils import rotation_matrix

    to_world = rotation_matrix(turned)
    field = [mi.Float(0.0)] * 4  # Re theta, Re phi, Im theta, Im phi
    for pattern in patterns:
        f = antenna_pattern_to_world_implicit(pattern, to_world, k_world, direction="out")
        field = [total + component / np.sqrt(len(patterns)) for total, component in zip(field, (f.x, f.y, f.z, f.w))]
    return dr.square(field[0]) + dr.square(field[2]), dr.square(field[1]) + dr.square(field[3])


def pattern_gain(pattern: str, polarization: str, azimuth_deg: float, downtilt_deg: float, directions) -> np.ndarray:
    """The linear gain |f_theta|^2 + |f_phi|^2 of an antenna (a pattern of :mod:`owrt.antennas`, one
    element of ``polarization``) turned to ``azimuth_deg`` and ``downtilt_deg``, toward unit
    ``directions`` [n, 3] (east, north, up), as the ray tracer's transmitters radiate."""
    import mitsuba as mi
    import sionna.rt

    from owrt import antennas

    array = sionna.rt.PlanarArray(
        num_rows=1, num_cols=1, pattern=antennas.sionna_name(pattern), polarization=polarization
    )
    k_world = mi.Vector3f(*(np.asarray(directions[:, k], dtype=np.float32) for k in range(3)))
    theta, phi = _array_field(array.antenna_pattern.patterns, orientation(azimuth_deg, downtilt_deg), k_world)
    return np.broadcast_to(np.asarray(theta, dtype=float) + np.asarray(phi, dtype=float), len(directions)).copy()


def field_power(scene, transmitter, directions: np.ndarray) -> np.ndarray:
    """|f_theta|^2 and |f_phi|^2 [n, 2] of the transmitter's field toward unit ``directions`` [n, 3]
    (:func:`_field`)."""
    import mitsuba as mi

    k_world = mi.Vector3f(*(np.asarray(directions[:, k], dtype=np.float32) for k in range(3)))
    theta, phi = _field(scene, transmitter, k_world)
    n = len(directions)
    return np.column_stack(
        [np.broadcast_to(np.asarray(theta, dtype=float), n), np.broadcast_to(np.asarray(phi, dtype=float), n)]
    )


def wavelength_m(scene) -> float:
    """The wavelength of the scene's frequency."""
    return float(np.asarray(scene.wavelength).ravel()[0])


def friis(scene, distance_m: np.ndarray) -> np.ndarray:
    """(lambda / 4 pi d)^2 at the scene's frequency."""
    return (wavelength_m(scene) / (4 * np.pi * np.asarray(distance_m, dtype=float))) ** 2


def _gain(scene, transmitter, points):
    """Dr.Jit (path gain of the direct path, visible) at ``points`` (``mi.Point3f``) from ``transmitter``;
    0 where blocked. The ray test runs first and the pattern only toward the points that see."""
    import drjit as dr
    import mitsuba as mi

    origin = mi.Point3f(*(float(c) for c in transmitter_position(transmitter)))
    offset = points - origin
    distance = dr.norm(offset)
    ray = mi.Ray3f(origin, offset / distance)
    ray.maxt = distance * (1 - 1e-5)  # the receiver point itself is no mesh
    visible = ~scene.mi_scene.ray_test(ray)
    gain, seen = dr.zeros(mi.Float, dr.width(visible)), dr.compress(visible)
    if dr.width(seen):
        theta, phi = _field(scene, transmitter, dr.gather(mi.Vector3f, ray.d, seen))
        free_space = dr.square(wavelength_m(scene) / (4 * dr.pi * dr.gather(mi.Float, distance, seen)))
        dr.scatter(gain, free_space * (theta + phi), seen)
    return gain, visible


def point_gain(scene, transmitter, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(path gain of the direct path, visible) at ``points`` [n, 3] from ``transmitter``; 0 where blocked."""
    import mitsuba as mi

    gain, visible = _gain(scene, transmitter, mi.Point3f(*(np.asarray(points[:, k], np.float32) for k in range(3))))
    return np.asarray(gain, dtype=float), np.asarray(visible, dtype=bool)


def _subdivided(corners: np.ndarray, m: int):
    """``mi.Point3f`` of the centroids of each triangle's m x m subdivision (``corners``: [triangles, 3, 3]),
    triangle by triangle."""
    import drjit as dr
    import mitsuba as mi

    a, b = (mi.Float(np.asarray(weights, np.float32)) for weights in centroids(m))
    index = dr.arange(mi.UInt32, len(corners) * m * m)
    triangle, sub = index // (m * m), index % (m * m)
    a, b = dr.gather(mi.Float, a, sub), dr.gather(mi.Float, b, sub)
    vertex = [mi.Point3f(*(mi.Float(np.ascontiguousarray(corners[:, i, k], np.float32)) for k in range(3)))
              for i in range(3)]  # fmt: skip
    v0, v1, v2 = (dr.gather(mi.Point3f, v, triangle) for v in vertex)
    return v0 + a * (v1 - v0) + b * (v2 - v0)


def _batches(corners: np.ndarray, m: int):
    """``corners`` in slices of at most CHUNK_POINTS samples."""
    step = max(1, CHUNK_POINTS // (m * m))
    return (corners[start : start + step] for start in range(0, len(corners), step))


def sampled(scene, transmitter, corners: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """[triangles, m^2] gains and visibility at the centroids of each triangle's m x m subdivision
    (``corners``: [triangles, 3, 3]); a row's mean is the triangle's mean gain."""
    gains, visible = [], []
    for batch in _batches(corners, m):
        gain, seen = _gain(scene, transmitter, _subdivided(batch, m))
        gains.append(np.asarray(gain, dtype=float).reshape(-1, m * m))
        visible.append(np.asarray(seen, dtype=bool).reshape(-1, m * m))
    return np.concatenate(gains), np.concatenate(visible)


def mean_gain(scene, transmitter, corners: np.ndarray, m: int) -> np.ndarray:
    """Each triangle's mean gain over the centroids of its m x m subdivision, summed in Dr.Jit."""
    import drjit as dr

    return np.concatenate(
        [
            np.asarray(dr.block_sum(_gain(scene, transmitter, _subdivided(batch, m))[0], m * m), dtype=float) / (m * m)
            for batch in _batches(corners, m)
        ]
    )


def triangle_gain(
    scene, vertices: np.ndarray, faces: np.ndarray, cells: int | None = None, coarse_only: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """The direct path's mean gain over each triangle, per transmitter [tx, triangle], and how many
    triangles were sampled at FINE (over all transmitters). With ``cells`` (per side: the
    measurement layout, cell k owning triangles 2k and 2k + 1) a shadow edge is also looked for
    across cells: a cell whose visibility differs from a neighbour's is sampled at FINE too, so an
    edge that slips between the coarse samples of one cell is caught from the next. Triangles in
    ``coarse_only`` (a mask: those of cells in a building, which have no value) are never refined."""
    corners = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    result, refined = np.zeros((len(scene.transmitters), len(corners))), 0
    for k, transmitter in enumerate(scene.transmitters.values()):
        gains, visible = sampled(scene, transmitter, corners, COARSE)
        result[k] = gains.mean(axis=1)
        seen = np.where(visible, gains, np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            spread_db = 10 * np.log10(np.nanmax(seen, axis=1, initial=0.0) / np.nanmin(seen, axis=1, initial=np.inf))
        edge = visible.any(axis=1) & ~visible.all(axis=1)
        if cells is not None:
            edge = _near_an_edge(visible.reshape(cells, cells, -1)).repeat(2)
        again = edge | (np.nan_to_num(spread_db, nan=0.0, posinf=0.0) > REFINE_DB)
        again = np.nonzero(again if coarse_only is None else again & ~coarse_only)[0]
        if len(again):
            result[k, again] = mean_gain(scene, transmitter, corners[again], FINE)
            refined += len(again)
    return result, refined


def _near_an_edge(visible: np.ndarray) -> np.ndarray:
    """Cells [row, column] (``visible``: their two triangles' coarse samples) that a shadow edge crosses,
    or whose visibility differs from one of their 8 neighbours'."""
    some, every = visible.any(axis=2), visible.all(axis=2)
    state = np.where(every, 1, np.where(some, 2, 0))  # seen, partly, not
    padded = np.pad(state, 1, mode="edge")
    rows, columns = state.shape
    differs = np.zeros(state.shape, bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            differs |= padded[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + columns] != state
    return ((state == 2) | differs).ravel()
