"""Independent formulations that the scenes tests compare against (and tests of them).

Each oracle computes the same quantity as the code under test by a different route: complex
numbers instead of rotation matrices, a pure-Python loop over segments instead of the vectorised
segment arrays, scipy's Rotation instead of our quaternion formula, np.interp on raw JSON
instead of the lanes module.
"""

from __future__ import annotations

import cmath
import math

import numpy as np


def to_local(points, origin, heading) -> np.ndarray:
    """City -> target frame by complex multiplication: z' = (z - o) e^{-i theta}."""
    p = np.asarray(points, dtype=np.float64)
    z = (p[..., 0] + 1j * p[..., 1] - complex(origin[0], origin[1])) * cmath.exp(-1j * heading)
    return np.stack([z.real, z.imag], axis=-1)


def to_city(points, origin, heading) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    z = (p[..., 0] + 1j * p[..., 1]) * cmath.exp(1j * heading) + complex(origin[0], origin[1])
    return np.stack([z.real, z.imag], axis=-1)


def rotate(vectors, angle) -> np.ndarray:
    v = np.asarray(vectors, dtype=np.float64)
    z = (v[..., 0] + 1j * v[..., 1]) * cmath.exp(1j * angle)
    return np.stack([z.real, z.imag], axis=-1)


def angle_diff(a, b) -> np.ndarray:
    """Smallest absolute difference of two angles, via the unit circle."""
    return np.abs(np.angle(np.exp(1j * (np.asarray(a) - np.asarray(b)))))


def segment_distance(px, py, ax, ay, bx, by) -> float:
    """Distance from P to segment AB, in plain Python."""
    vx, vy = bx - ax, by - ay
    length2 = vx * vx + vy * vy
    if length2 == 0.0:
        return math.hypot(px - ax, py - ay)
    t = max(0.0, min(1.0, ((px - ax) * vx + (py - ay) * vy) / length2))
    return math.hypot(px - (ax + t * vx), py - (ay + t * vy))


def polyline_distance(point, polyline) -> float:
    pts = [(float(x), float(y)) for x, y in np.asarray(polyline)[:, :2]]
    return min(segment_distance(point[0], point[1], *pts[k], *pts[k + 1]) for k in range(len(pts) - 1))


def check_nearest(selected_ids, point, lanes: dict, k: int, tol: float = 1e-9) -> None:
    """`selected_ids` (nearest first) must be the k lanes of `lanes` {id: polyline} nearest to
    `point`, by brute force: sorted, and no unselected lane strictly nearer than a selected one."""
    dist = {lane_id: polyline_distance(point, poly) for lane_id, poly in lanes.items()}
    selected = [i for i in selected_ids if i]
    assert len(selected) == min(k, len(lanes)), (len(selected), k, len(lanes))
    assert len(set(selected)) == len(selected)
    d_sel = [dist[i] for i in selected]
    assert all(a <= b + tol for a, b in zip(d_sel, d_sel[1:])), f"not sorted by distance: {d_sel}"
    rest = [dist[i] for i in lanes if i not in set(selected)]
    if rest:
        assert max(d_sel) <= min(rest) + tol, f"a nearer lane was left out: kept up to {max(d_sel)}, left {min(rest)}"


def resample(polyline, n) -> np.ndarray:
    p = np.asarray(polyline, dtype=np.float64)[:, :2]
    s = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])
    u = np.linspace(0, s[-1], n)
    return np.stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])], axis=-1)


def check_waypoints(encoded, centerline, origin, heading, atol) -> None:
    """One encoded lane (W, 3) against its raw centreline: W points evenly spaced in arc length
    (np.interp on the cumulative length), in the target frame (complex numbers), and the
    direction at each, numpy.gradient's tangent (central inside, one-sided at the ends),
    relative to the target's heading."""
    w = len(encoded)
    assert w >= 2, "the oracle covers W >= 2"
    want = resample(centerline, w)
    assert np.abs(encoded[:, :2] - to_local(want, origin, heading)).max() < atol
    g = np.gradient(want, axis=0)
    assert np.all(angle_diff(encoded[:, 2], np.arctan2(g[:, 1], g[:, 0]) - heading) < atol)
    assert np.all(np.abs(encoded[:, 2]) <= math.pi)  # wrapped


# ---- tests of the oracles themselves -----------------------------------------------------

def test_complex_frame_oracle_by_hand():
    # heading 90 deg: the city +y axis becomes the local +x axis
    assert np.allclose(to_local([[1.0, 3.0]], (1.0, 1.0), math.pi / 2), [[2.0, 0.0]])
    assert np.allclose(to_city([[2.0, 0.0]], (1.0, 1.0), math.pi / 2), [[1.0, 3.0]])


def test_segment_distance_by_hand():
    assert segment_distance(0, 1, -1, 0, 1, 0) == 1.0  # above the middle
    assert segment_distance(3, 4, -1, 0, 0, 0) == 5.0  # beyond the end: to the end point
    assert polyline_distance((0.5, 0.5), np.array([[0, 0], [1, 0], [1, 1]])) == 0.5
