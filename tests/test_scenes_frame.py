"""The target-centred frame: round trips and agreement with an independent (complex) formulation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_scenes_oracles import rotate, to_city, to_local

from mmtp.scenes.frame import Frame, points_to_city, wrap_angle

coords = st.floats(-5000.0, 5000.0, allow_nan=False)
angles = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(ox=coords, oy=coords, heading=angles, seed=st.integers(0, 2**31 - 1))
def test_city_to_frame_to_city_round_trip_for_random_poses(ox, oy, heading, seed):
    rng = np.random.default_rng(seed)
    frame = Frame((ox, oy), heading)
    points = np.array([ox, oy]) + rng.uniform(-200, 200, (50, 2))
    local = frame.points_to_local(points)
    assert np.allclose(frame.points_to_city(local), points, rtol=0, atol=1e-9)
    vectors = rng.normal(0, 10, (50, 2))
    assert np.allclose(frame.vectors_to_city(frame.vectors_to_local(vectors)), vectors, atol=1e-12)
    headings = rng.uniform(-math.pi, math.pi, 50)
    back = frame.angles_to_city(frame.angles_to_local(headings))
    assert np.allclose(np.exp(1j * back), np.exp(1j * headings), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(ox=coords, oy=coords, heading=angles, seed=st.integers(0, 2**31 - 1))
def test_frame_matches_the_complex_number_formulation(ox, oy, heading, seed):
    rng = np.random.default_rng(seed)
    frame = Frame((ox, oy), heading)
    points = np.array([ox, oy]) + rng.uniform(-200, 200, (20, 2))
    assert np.allclose(frame.points_to_local(points), to_local(points, (ox, oy), heading), atol=1e-9)
    assert np.allclose(points_to_city(frame.points_to_local(points), np.array([ox, oy]), heading),
                       to_city(to_local(points, (ox, oy), heading), (ox, oy), heading), atol=1e-9)
    v = rng.normal(0, 10, (20, 2))
    assert np.allclose(frame.vectors_to_local(v), rotate(v, -heading), atol=1e-12)


def test_states_rotate_positions_velocities_and_headings_together():
    # a car heading north-east at 10 m/s, seen from a target heading north: it points 45 deg right
    frame = Frame((100.0, 200.0), math.pi / 2)
    v = 10 / math.sqrt(2)
    state = np.array([110.0, 200.0, v, v, math.pi / 4])
    local = frame.states_to_local(state)
    assert np.allclose(local, [0.0, -10.0, v, -v, -math.pi / 4])
    assert np.allclose(frame.states_to_city(local), state)


def test_the_targets_own_state_is_the_origin_heading_along_plus_x_exactly():
    rng = np.random.default_rng(0)
    for _ in range(100):
        x, y, h = rng.uniform(-3000, 3000), rng.uniform(-3000, 3000), rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(0, 20)
        frame = Frame((x, y), h)
        local = frame.states_to_local(np.array([x, y, speed * math.cos(h), speed * math.sin(h), h]))
        assert local[0] == 0.0 and local[1] == 0.0 and local[4] == 0.0
        assert np.isclose(local[2], speed) and abs(local[3]) < 1e-12


def test_wrap_angle_range():
    a = np.linspace(-20, 20, 1001)
    w = wrap_angle(a)
    assert np.all(w >= -math.pi) and np.all(w <= math.pi)
    assert np.allclose(np.exp(1j * w), np.exp(1j * a))


@pytest.mark.parametrize("origin, heading", [((np.nan, 0.0), 0.0), ((0.0, 0.0), np.inf), ((1.0, 2.0, 3.0), 0.0)])
def test_frame_refuses_a_bad_pose(origin, heading):
    with pytest.raises(ValueError, match="Frame"):
        Frame(origin, heading)
