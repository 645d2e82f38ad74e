"""Lane geometry and the map protocol: resampling, derived centrelines and turns, nearest lanes."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from test_scenes_oracles import check_nearest, polyline_distance, resample

from mmtp.scenes.lanes import (centreline_from_boundaries, heading_change, lane_waypoints, point_polyline_distance,
                               resample_polyline, turn_direction)
from mmtp.scenes.map_protocol import Lane, LaneMap, LaneSet, as_lane_set


def arc(radius, degrees, n=30, start=(0.0, 0.0)):
    """A left-turning arc (negative degrees: right) starting at `start` heading +x."""
    sign = 1 if degrees >= 0 else -1
    phi = np.radians(np.linspace(0, abs(degrees), n))
    x = radius * np.sin(phi)
    y = sign * radius * (1 - np.cos(phi))
    return np.stack([x, y], axis=-1) + np.asarray(start)


def test_resample_is_evenly_spaced_in_arc_length_with_exact_ends():
    poly = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0], [3.0, 4.0], [10.0, 4.0]])  # a duplicate vertex too
    wp = resample_polyline(poly, 10)
    assert np.array_equal(wp[0], poly[0]) and np.array_equal(wp[-1], poly[-1])
    # evenly spaced along the path (length 3 + 4 + 7 = 14): arc-length position of each waypoint
    s = [x if y == 0 else 3 + y if x == 3 else 7 + (x - 3) for x, y in wp]
    assert np.allclose(s, np.linspace(0, 14, 10))
    assert np.allclose(wp, resample(poly, 10))
    assert np.allclose(resample_polyline([[0, 0], [9, 0]], 10)[:, 0], np.arange(10))


def test_waypoint_directions_follow_the_lane():
    wp, d = lane_waypoints(arc(20.0, 90.0, 200), 10)
    assert wp.shape == (10, 2) and d.shape == (10,)
    assert abs(d[0]) < math.radians(6) and abs(d[-1] - math.pi / 2) < math.radians(6)
    assert np.all(np.diff(d) > 0)  # turning left all along
    wp1, d1 = lane_waypoints([[0, 0], [0, 10]], 1)
    assert np.allclose(wp1, [[0, 5]]) and np.isclose(d1[0], math.pi / 2)


@pytest.mark.parametrize("degrees, expected", [(0, 0), (20, 0), (-25, 0), (45, 1), (90, 1), (-90, 2), (180, 1)])
def test_turn_direction_from_heading_change(degrees, expected):
    poly = arc(15.0, degrees, 60) if degrees else np.array([[0.0, 0.0], [30.0, 0.0]])
    assert turn_direction(poly) == expected
    # segment to segment: an arc sampled at 60 points turns by (58 / 59) of its angle between
    # its first and last segments
    assert np.isclose(math.degrees(heading_change(poly)), degrees * 58 / 59, atol=1e-6)


def test_turn_direction_is_unknown_for_a_lane_too_short_to_have_a_direction():
    assert turn_direction(arc(0.3, 90.0)) == -1  # 0.47 m long
    assert turn_direction(np.array([[0, 0], [0.5, 0], [0.5, 0.4]])) == -1


def test_s_bend_is_not_a_turn():
    first = arc(20.0, 60.0, 30)
    second = arc(20.0, -60.0, 30)
    # rotate the second arc to start where the first ends, heading 60 deg
    c, s = math.cos(math.radians(60)), math.sin(math.radians(60))
    second = second @ np.array([[c, s], [-s, c]]) + first[-1]
    assert turn_direction(np.concatenate([first, second[1:]])) == 0


def test_centreline_from_parallel_boundaries_is_the_middle():
    left = np.array([[0.0, 1.75], [50.0, 1.75]])
    right = np.array([[0.0, -1.75], [20.0, -1.75], [50.0, -1.75]])
    c = centreline_from_boundaries(left, right)
    assert c.shape == (26, 2)  # ceil(50 / 2) + 1
    assert np.allclose(c[:, 1], 0.0) and np.allclose(c[:, 0], np.linspace(0, 50, 26))


def test_centreline_from_curved_boundaries_is_equidistant():
    left, right = arc(21.75, 90, 40, start=(0, -1.75)), arc(18.25, 90, 40, start=(0, 1.75))
    c = centreline_from_boundaries(left, right, num_points=200)
    # the midpoint line of two concentric arcs of radii 21.75 and 18.25 about (0, 20): radius 20
    assert np.allclose(np.hypot(c[:, 0], c[:, 1] - 20.0), 20.0, atol=0.01)


@pytest.mark.parametrize("points, match", [
    ([[1.0, 2.0]], "1 point"), (np.zeros((0, 2)), "0 point"), ([[1.0, 2.0], [1.0, 2.0]], "fewer than two distinct"),
    ([[0.0, 0.0], [np.nan, 1.0]], "non-finite"), ([1.0, 2.0], "array of points"),
])
def test_bad_polylines_are_refused_by_name(points, match):
    with pytest.raises(ValueError, match=match):
        resample_polyline(np.asarray(points), 10, name="lane 42")
    with pytest.raises(ValueError, match="lane 42"):
        resample_polyline(np.asarray(points), 10, name="lane 42")


def test_point_polyline_distance_against_plain_python():
    rng = np.random.default_rng(0)
    for _ in range(50):
        poly = np.cumsum(rng.normal(0, 5, (rng.integers(2, 12), 2)), axis=0)
        p = rng.uniform(-30, 30, 2)
        assert np.isclose(point_polyline_distance(p, poly), polyline_distance(p, poly), atol=1e-9)


def random_lanes(rng, m):
    lanes = []
    for k in range(m):
        start = rng.uniform(-150, 150, 2)
        poly = start + np.cumsum(rng.normal(0, 4, (rng.integers(2, 15), 2)), axis=0)
        lanes.append(Lane(str(k), poly, int(rng.integers(-1, 3)), int(rng.integers(-1, 2)), int(rng.integers(-1, 2))))
    return lanes


@pytest.mark.parametrize("m, k", [(120, 40), (30, 40), (200, 1), (5, 5)])
def test_nearest_lanes_match_brute_force(m, k):
    rng = np.random.default_rng(m + k)
    lanes = random_lanes(rng, m)
    lane_set = LaneSet(lanes)
    polylines = {lane.id: lane.centerline for lane in lanes}
    points = rng.uniform(-160, 160, (40, 2))
    many = lane_set.nearest_many(points, k)
    for p, idx_many in zip(points, many):
        idx, dist = lane_set.nearest(p, k)
        check_nearest([lane_set.ids[i] for i in idx], p, polylines, k)
        assert np.array_equal(idx, idx_many)
        assert np.allclose(dist, [polyline_distance(p, polylines[lane_set.ids[i]]) for i in idx], atol=1e-9)


def test_nearest_ties_go_to_map_order():
    lanes = [Lane(str(k), np.array([[-5.0, 10.0], [5.0, 10.0]]) @ np.array(
        [[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])) for k, a in enumerate(np.linspace(0, 6, 8))]
    idx, dist = LaneSet(lanes).nearest((0.0, 0.0), 3)
    assert idx.tolist() == [0, 1, 2] and np.allclose(dist, 10.0)


def test_lane_set_error_and_skip_policies():
    good = Lane("a", np.array([[0.0, 0.0], [10.0, 0.0]]))
    short = Lane("b", np.array([[3.0, 3.0]]))
    with pytest.raises(ValueError, match="lane b.*1 point"):
        LaneSet([good, short], name="test map")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        lane_set = LaneSet([good, short], name="test map", on_bad_lane="skip")
    assert lane_set.ids == ("a",) and lane_set.skipped[0][0] == "b"
    assert any("skipping a bad lane" in str(w.message) for w in caught)
    with pytest.raises(ValueError, match="appears twice"):
        LaneSet([good, good])
    with pytest.raises(ValueError, match="turn_direction = 3"):
        LaneSet([Lane("c", good.centerline, turn_direction=3)])
    with pytest.raises(ValueError, match="on_bad_lane"):
        LaneSet([good], on_bad_lane="ignore")


def test_an_empty_map_is_an_error_unless_allowed():
    with pytest.raises(ValueError, match="no usable lanes.*allow_empty_map"):
        LaneSet([], name="empty")
    with pytest.raises(ValueError, match="no usable lanes"), pytest.warns(UserWarning, match="skipping"):
        LaneSet([Lane("x", np.array([[0.0, 0.0]]))], on_bad_lane="skip")
    empty = LaneSet([], allow_empty=True)
    assert len(empty) == 0 and empty.nearest((0, 0), 40)[0].size == 0 and empty.direction_at((0, 0)) is None
    assert [a.size for a in empty.nearest_many(np.zeros((3, 2)), 40)] == [0, 0, 0]
    with pytest.raises(ValueError, match="no map given"):
        as_lane_set(None)


def test_any_object_with_lanes_plugs_in():
    class MyMap:
        def lanes(self):
            return [Lane("17", np.array([[0, 0], [30, 0]]), 0, 0, -1)]

    assert isinstance(MyMap(), LaneMap)
    lane_set = as_lane_set(MyMap())
    assert lane_set.ids == ("17",) and lane_set.attributes.tolist() == [[0, 0, -1]]
    assert as_lane_set(lane_set) is lane_set
    with pytest.raises(ValueError, match="lanes\\(\\) method"):
        as_lane_set(object())
