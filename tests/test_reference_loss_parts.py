"""The reference loss's parts, each against its definition written here (and the brute force's loops)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mmtp.conformance import brute_force
from mmtp.reference.loss import best_mode, final_displacement_errors, log_softmax, smooth_l1


def test_best_mode_is_the_first_smallest_fde_and_checks_its_arguments():
    rng = np.random.default_rng(0)
    y, g = rng.normal(0, 3, (5, 4, 3, 2)), rng.normal(0, 3, (5, 3, 2))
    y[0, 3, -1] = y[0, 1, -1]  # an exact tie: the first wins
    y[0, 1, -1] = g[0, -1] + [0.1, 0.0]
    y[0, 3, -1] = y[0, 1, -1]
    want = [int(np.argmin([math.hypot(*(y[b, m, -1] - g[b, -1])) for m in range(4)])) for b in range(5)]
    assert best_mode(y, g).tolist() == want and want[0] == 1
    assert best_mode(y.astype(np.float32), g.astype(np.float32)).dtype.kind == "i"
    np.testing.assert_array_equal(final_displacement_errors(y, g), brute_force.all_fdes(y, g))
    with pytest.raises(ValueError, match="future"):
        best_mode(y, g[:, :2])


@pytest.mark.parametrize("beta", [0.1, 1.0, 3.0])
def test_smooth_l1_on_both_sides_of_beta(beta):
    x = np.array([-2 * beta, -beta, -0.5 * beta, 0.0, 0.25 * beta, beta, 4 * beta, 1e200])
    want = [brute_force.smooth_l1(float(v), beta) for v in x]
    np.testing.assert_allclose(smooth_l1(x, beta), want, rtol=1e-15)
    assert smooth_l1(np.array([0.5]))[0] == 0.125  # the default beta is 1
    assert smooth_l1(np.array([2.0]))[0] == 1.5


def test_log_softmax_is_shifted_and_along_the_last_axis_by_default():
    x = np.array([[1000.0, 1001.0, 999.0], [-5.0, 0.0, 5.0]])
    e = np.exp(x - x.max(axis=1, keepdims=True))
    want = np.log(e / e.sum(axis=1, keepdims=True))
    np.testing.assert_allclose(log_softmax(x), want, rtol=1e-14)
    np.testing.assert_allclose(log_softmax(x.T, axis=0), want.T, rtol=1e-14)
    assert np.isfinite(log_softmax(x)).all()
