"""Where headings and velocities come from when a source does not record them."""

from __future__ import annotations

import math

import numpy as np
from test_scenes_oracles import angle_diff

from mmtp.scenes.kinematics import headings_from_displacement, velocities_from_positions


def test_velocities_are_backward_differences_over_true_times_and_never_cross_a_gap():
    p = np.array([[[0, 0], [1, 0], [3, 0], [0, 0], [5, 5], [6, 5], [9, 9]]], float)
    present = np.array([[1, 1, 1, 0, 1, 1, 0]], bool)
    times = np.array([0.0, 0.1, 0.3, 0.4, 0.5, 0.6, 0.7])
    v = velocities_from_positions(p, present, times)
    assert np.allclose(v[0, :, 0], [10, 10, 10, 0, 10, 10, 0])  # step 0 and 4: forward differences
    assert np.allclose(v[0, :, 1], 0.0)  # step 4 does not difference across the gap to step 2
    single = velocities_from_positions(np.ones((1, 3, 2)), np.array([[0, 1, 0]], bool))
    assert np.all(single == 0.0)  # a single observation has no velocity


def test_velocities_are_causal_except_at_the_first_step_of_a_run():
    rng = np.random.default_rng(0)
    p = np.cumsum(rng.normal(0, 1, (1, 20, 2)), axis=1)
    present = np.ones((1, 20), bool)
    v = velocities_from_positions(p, present)
    q = p.copy()
    q[0, 12:] += 100.0  # change the future after step 11
    w = velocities_from_positions(q, present)
    assert np.array_equal(v[0, :12], w[0, :12])


def naive_heading(p):
    d = np.diff(p, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def test_displacement_headings_hold_through_standstill_instead_of_following_noise():
    rng = np.random.default_rng(1)
    # drive east at 5 m/s for 2 s, stop for 3 s with 3 cm of tracker noise, drive north
    drive = np.stack([np.arange(20) * 0.5, np.zeros(20)], axis=-1)
    stop = drive[-1] + rng.normal(0, 0.03, (30, 2))
    north = drive[-1] + np.stack([np.zeros(20), np.arange(1, 21) * 0.5], axis=-1)
    p = np.concatenate([drive, stop, north])[None]
    h = headings_from_displacement(p, np.ones((1, 70), bool))[0]
    assert np.isnan(h[0])  # nothing to go on yet
    assert np.all(angle_diff(h[1:48], 0.0) < math.radians(6))  # east, held through the stop
    assert np.all(angle_diff(h[52:], math.pi / 2) < math.radians(6))  # north once it moved again
    # the naive per-step displacement heading is noise while standing
    naive = naive_heading(p[0])[20:49]
    assert np.mean(angle_diff(naive, 0.0)) > math.radians(45)


def test_a_parked_agent_never_gets_a_displacement_heading():
    rng = np.random.default_rng(2)
    p = 100 + rng.normal(0, 0.03, (1, 50, 2))
    assert np.all(np.isnan(headings_from_displacement(p, np.ones((1, 50), bool))))


def test_a_slow_agent_uses_a_longer_baseline():
    p = np.stack([np.arange(30) * 0.08, np.zeros(30)], axis=-1)[None]  # 0.8 m/s: 0.5 m takes 7 steps
    h = headings_from_displacement(p, np.ones((1, 30), bool))[0]
    assert np.all(np.isnan(h[:7])) and np.allclose(h[7:], 0.0)


def test_displacement_headings_are_causal_and_missing_where_unobserved():
    rng = np.random.default_rng(3)
    p = np.cumsum(rng.normal(0, 1, (2, 40, 2)), axis=1)
    present = rng.random((2, 40)) > 0.2
    h = headings_from_displacement(p, present)
    assert np.all(np.isnan(h[~present]))
    q = p.copy()
    q[:, 25:] = rng.normal(0, 50, (2, 15, 2))
    g = headings_from_displacement(q, present)
    assert np.array_equal(np.nan_to_num(h[:, :25], nan=9.0), np.nan_to_num(g[:, :25], nan=9.0))
