"""Lane geometry: resampling, centrelines from boundaries, directions, turn direction, distances.

Every function takes polylines as (P, 2) arrays of city coordinates (metres), ordered in the
direction of travel (Argoverse lane segments are directed). Conventions, each one a choice:

- A valid lane polyline has at least two points, all finite, and at least two DISTINCT points
  (positive length). Anything else raises ValueError naming the lane; loaders may instead
  skip such a lane with a warning (`on_bad_lane="skip"`), never keep it silently.
- Resampling to W waypoints: W points evenly spaced in arc length along the polyline, the
  first and last points included (linear interpolation between the original vertices).
- Waypoint direction: the angle of the tangent at each resampled waypoint, estimated by
  differences of neighbouring waypoints (central inside, one-sided at the two ends).
- Centreline from boundaries (Argoverse 2 sensor-log maps): resample the left and the right
  boundary to the same number of points evenly spaced in arc length and average them (the
  av2-api's `compute_midpoint_line`), with ceil(mean boundary length / 2 m) + 1 points. That
  count reproduces the stored centrelines of the shared scenario's map exactly (all 71 lanes:
  same number of points, within 9 mm), so derived and stored centrelines are interchangeable.
- Heading change: the sum of the wrapped angle differences between consecutive segments of
  the original polyline (so a U-turn counts as +-180 deg, an S-bend as about 0).
- Turn direction from geometry: left (1) if the heading change exceeds +35 deg, right (2)
  below -35 deg, none (0) otherwise; unknown (-1) when the lane is shorter than 1 m (too
  short for a tangent to mean anything). On the four shared Argoverse 2 maps, intersection
  turn lanes change heading by 41 to 124 deg and intersection straight lanes by at most
  29.5 deg (one lane through a skewed junction; the others under 16 deg): 35 deg splits the gap.
- Distance from a point to a lane: the Euclidean distance to the closest point of the lane's
  full centreline polyline (segments, not just vertices, and before any resampling).
"""

from __future__ import annotations

import math

import numpy as np

TURN_THRESHOLD_DEG = 35.0
MIN_TURN_LENGTH_M = 1.0
BOUNDARY_SPACING_M = 2.0
MAX_CENTRELINE_POINTS = 10_000  # 20 km at 2 m: memory per lane stays bounded whatever its length


# The coordinates (metres, city frame) the geometry keeps finite: distances square their
# arguments and velocities divide by 0.1 s, so a point at 1e308 m overflows; real maps and
# tracks are within 1e6 m of their city origin. Loaders refuse points beyond this by name.
MAX_COORDINATE = 1e100


def check_coordinates(values: np.ndarray, name: str) -> None:
    """Refuse finite values beyond MAX_COORDINATE (non-finite ones are each caller's message)."""
    big = np.isfinite(values) & (np.abs(values) > MAX_COORDINATE)
    if np.any(big):
        k = tuple(int(i) for i in np.argwhere(big)[0])
        raise ValueError(f"{name}: coordinate {float(values[k]):.3g} at {list(k)} is beyond "
                         f"+-{MAX_COORDINATE:g} m, the range the geometry keeps finite")


def as_polyline(points, name: str = "lane") -> np.ndarray:
    """Validate and return a (P, 2) float64 polyline with consecutive duplicates removed."""
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected an array of points, got {type(points).__name__} ({exc})") from None
    if p.ndim != 2 or p.shape[1] < 2:
        raise ValueError(f"{name}: expected a (P, 2) or (P, 3) array of points, got shape {p.shape}")
    p = p[:, :2]
    if p.shape[0] < 2:
        raise ValueError(f"{name}: has {p.shape[0]} point(s); a lane needs at least two")
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{name}: has non-finite coordinates")
    check_coordinates(p, name)
    keep = np.r_[True, np.any(np.diff(p, axis=0) != 0.0, axis=1)]
    p = p[keep]
    if p.shape[0] < 2:
        raise ValueError(f"{name}: has fewer than two distinct points (zero length)")
    return p


def arc_lengths(polyline: np.ndarray) -> np.ndarray:
    """Cumulative arc length at each vertex, starting at 0. (P,)"""
    seg = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def polyline_length(polyline: np.ndarray) -> float:
    return float(arc_lengths(polyline)[-1])


def resample_polyline(polyline, num_points: int, name: str = "lane") -> np.ndarray:
    """`num_points` points evenly spaced in arc length, both ends included. (P, 2) -> (num_points, 2)"""
    if num_points < 2:
        raise ValueError(f"resample_polyline: expected num_points >= 2, got {num_points}")
    return _resample(as_polyline(polyline, name), num_points)


def _resample(p: np.ndarray, num_points: int) -> np.ndarray:
    """`resample_polyline` of an already validated polyline."""
    s = arc_lengths(p)
    targets = np.linspace(0.0, s[-1], num_points)
    out = np.empty((num_points, 2))
    out[:, 0] = np.interp(targets, s, p[:, 0])
    out[:, 1] = np.interp(targets, s, p[:, 1])
    out[0], out[-1] = p[0], p[-1]  # exact ends
    return out


def centreline_from_boundaries(left, right, num_points: int | None = None,
                               spacing: float = BOUNDARY_SPACING_M, name: str = "lane") -> np.ndarray:
    """The midpoint line of a lane's left and right boundaries. -> (num_points, 2)

    Both boundaries are resampled to the same number of points, evenly spaced in arc length,
    and averaged pointwise. Default number of points: ceil(mean boundary length / spacing) + 1
    with spacing 2 m (Argoverse 2's own density), at most MAX_CENTRELINE_POINTS (a lane longer
    than 20 km is resampled more coarsely rather than asking for a point per 2 m of 1e21 m).
    """
    lp = as_polyline(left, f"{name} left boundary")
    rp = as_polyline(right, f"{name} right boundary")
    if num_points is None:
        length = 0.5 * (polyline_length(lp) + polyline_length(rp))
        num_points = min(max(int(math.ceil(length / spacing)) + 1, 2), MAX_CENTRELINE_POINTS)
    if num_points < 2:
        raise ValueError(f"{name}: expected num_points >= 2, got {num_points}")
    return 0.5 * (_resample(lp, num_points) + _resample(rp, num_points))


def waypoint_directions(waypoints: np.ndarray) -> np.ndarray:
    """Tangent angle (rad, city frame) at each waypoint of a resampled lane. (W, 2) -> (W,), W >= 2

    Central differences inside, one-sided at the ends (numpy.gradient's stencil on evenly
    spaced points).
    """
    d = np.empty_like(waypoints)
    d[1:-1] = waypoints[2:] - waypoints[:-2]
    d[0] = waypoints[1] - waypoints[0]
    d[-1] = waypoints[-1] - waypoints[-2]
    return np.arctan2(d[:, 1], d[:, 0])


def lane_waypoints(polyline: np.ndarray, num_waypoints: int, validated: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints (W, 2) and their directions (W,) of a lane, in the city frame.

    With W = 1 the single waypoint is the lane's midpoint and its direction the chord's.
    """
    p = polyline if validated else as_polyline(polyline)
    if num_waypoints == 1:
        three = _resample(p, 3)
        chord = three[2] - three[0]
        return three[1:2], np.array([math.atan2(chord[1], chord[0])])
    wp = _resample(p, num_waypoints)
    return wp, waypoint_directions(wp)


def heading_change(polyline) -> float:
    """Net signed change of direction along the polyline (rad); positive = to the left."""
    return _heading_change(as_polyline(polyline))


def _heading_change(p: np.ndarray) -> float:
    d = p[1:] - p[:-1]
    if len(d) < 2:
        return 0.0
    a = np.arctan2(d[:, 1], d[:, 0])
    da = a[1:] - a[:-1]
    return float(np.sum(np.arctan2(np.sin(da), np.cos(da))))


def turn_direction(polyline, threshold_deg: float = TURN_THRESHOLD_DEG,
                   min_length: float = MIN_TURN_LENGTH_M) -> int:
    """Turn direction from geometry: 0 none, 1 left, 2 right, -1 unknown (lane too short)."""
    p = as_polyline(polyline)
    if polyline_length(p) < min_length:
        return -1
    change = math.degrees(_heading_change(p))
    if change > threshold_deg:
        return 1
    if change < -threshold_deg:
        return 2
    return 0


def point_segment_distances(point: np.ndarray, starts: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Distance from one point (2,) to each segment [start, start + vector]. (S, 2) -> (S,)

    Every segment must have positive length (the lane sets guarantee it).
    """
    rel = point[None, :] - starts  # (S, 2)
    t = np.einsum("sd,sd->s", rel, vectors) / np.einsum("sd,sd->s", vectors, vectors)
    t = np.clip(t, 0.0, 1.0)
    closest = starts + t[:, None] * vectors
    return np.hypot(point[0] - closest[:, 0], point[1] - closest[:, 1])


def point_polyline_distance(point, polyline) -> float:
    """Distance from a point to the closest point of a polyline."""
    p = as_polyline(polyline)
    return float(point_segment_distances(np.asarray(point, dtype=np.float64)[:2], p[:-1], np.diff(p, axis=0)).min())


__all__ = [
    "BOUNDARY_SPACING_M", "MIN_TURN_LENGTH_M", "TURN_THRESHOLD_DEG", "arc_lengths", "as_polyline",
    "centreline_from_boundaries", "heading_change", "lane_waypoints", "point_polyline_distance",
    "point_segment_distances", "polyline_length", "resample_polyline", "turn_direction",
    "waypoint_directions",
]
