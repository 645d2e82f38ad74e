"""The soft targets' temperature (`Config.score_temperature`, tau): p_gt = softmax(-FDE / tau).

The reference, the torch loss and the brute force agree at drawn temperatures, and with each
other's gradients; tau = 1 m is the paper's loss exactly (the default everywhere); scaling the
scene and tau together leaves the targets unchanged; tau -> 0 gives the best mode's one-hot
target; every implementation and the Config refuse a temperature that is not finite and > 0."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mmtp.conformance import brute_force
from mmtp.reference import loss as reference_loss
from mmtp.spec import PAPER, Config
from mmtp.spec.schema import BEST_MODE, LOSS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS
from mmtp.torch_impl import loss as torch_loss

TERMS = (LOSS, SCORE_LOSS, TRAJECTORY_LOSS)


def _predictions(seed, b=4, m=6, t=7, spread=2.0):
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)
    trajectories = future[:, None] + rng.normal(0.0, spread, (b, m, t, 2)) * np.linspace(0.1, 1.0, t)[:, None]
    return trajectories, rng.normal(0.0, 2.0, (b, m)), future


def _torch(y, s, f, **kw):
    out = torch_loss(*(torch.tensor(a, dtype=torch.float64) for a in (y, s, f)), **kw)
    return {k: v.detach().numpy() for k, v in out.items()}


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), temperature=st.floats(1e-2, 1e2), spread=st.sampled_from([0.05, 0.5, 5.0]))
def test_reference_torch_and_brute_force_agree_at_any_temperature(seed, temperature, spread):
    y, s, f = _predictions(seed, spread=spread)
    want = brute_force.loss(y, s, f, temperature=temperature)
    for got in (reference_loss(y, s, f, temperature=temperature), _torch(y, s, f, temperature=temperature)):
        for key in TERMS:
            assert math.isclose(float(got[key]), want[key], rel_tol=1e-10, abs_tol=1e-12), key
        np.testing.assert_allclose(got[SOFT_TARGETS], want[SOFT_TARGETS], rtol=1e-10, atol=1e-14)
        assert np.array_equal(got[BEST_MODE], want[BEST_MODE])


def test_torch_gradients_are_the_brute_force_ones_at_a_temperature():
    y, s, f = _predictions(3)
    scores = torch.tensor(s, requires_grad=True)
    trajectories = torch.tensor(y, requires_grad=True)
    torch_loss(trajectories, scores, torch.tensor(f), temperature=0.2)[SCORE_LOSS].backward()
    want = brute_force.loss_gradients(y, s, f, temperature=0.2)[SCORE_LOSS]
    np.testing.assert_allclose(scores.grad.numpy(), want["scores"], atol=1e-14)
    assert trajectories.grad is None or not trajectories.grad.any()  # p_gt is a label at any temperature


def test_one_metre_is_the_papers_loss_and_the_default():
    y, s, f = _predictions(4)
    assert PAPER.score_temperature == 1.0 and Config().score_temperature == 1.0
    paper = brute_force.loss(y, s, f)
    p_gt = np.exp(-np.hypot(*(y[:, :, -1] - f[:, None, -1]).transpose(2, 0, 1)))  # softmax(-FDE), written out
    np.testing.assert_allclose(paper[SOFT_TARGETS], p_gt / p_gt.sum(1, keepdims=True), rtol=1e-12)
    for got in (reference_loss(y, s, f), _torch(y, s, f)):
        for key in TERMS:
            assert math.isclose(float(got[key]), paper[key], rel_tol=1e-12), key
    explicit, default = reference_loss(y, s, f, temperature=1.0), reference_loss(y, s, f)
    assert all(np.array_equal(explicit[k], default[k]) for k in default)


def test_scaling_the_scene_and_the_temperature_together_keeps_the_targets():
    y, s, f = _predictions(5)
    for c in (0.1, 3.0):
        a = reference_loss(y, s, f, temperature=0.5)
        b = reference_loss(c * y, s, c * f, temperature=0.5 * c)
        np.testing.assert_allclose(b[SOFT_TARGETS], a[SOFT_TARGETS], rtol=1e-12)
        assert math.isclose(float(b[SCORE_LOSS]), float(a[SCORE_LOSS]), rel_tol=1e-12)


def test_a_cold_temperature_targets_the_best_mode_alone():
    y, s, f = _predictions(6, spread=3.0)
    fde = np.hypot(*(y[:, :, -1] - f[:, None, -1]).transpose(2, 0, 1))
    gap = np.sort(fde, axis=1)[:, 1] - np.sort(fde, axis=1)[:, 0]
    assert gap.min() > 0.01  # a unique best mode in each sample
    out = reference_loss(y, s, f, temperature=1e-4)
    best = np.argmin(fde, axis=1)
    np.testing.assert_allclose(out[SOFT_TARGETS], np.eye(6)[best], atol=1e-12)
    log_p = s - np.log(np.exp(s).sum(1, keepdims=True))
    assert math.isclose(float(out[SCORE_LOSS]), -log_p[np.arange(4), best].mean(), rel_tol=1e-9)
    # and a hot one is uniform: every mode equally the target
    np.testing.assert_allclose(reference_loss(y, s, f, temperature=1e6)[SOFT_TARGETS], 1 / 6, atol=1e-5)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf"), True, "1"])
def test_a_temperature_not_finite_and_positive_is_refused_everywhere(bad):
    y, s, f = _predictions(7)
    with pytest.raises(ValueError, match="temperature"):
        reference_loss(y, s, f, temperature=bad)
    with pytest.raises(ValueError, match="temperature"):
        torch_loss(torch.tensor(y), torch.tensor(s), torch.tensor(f), temperature=bad)
    with pytest.raises(ValueError, match="score_temperature"):
        Config(score_temperature=bad)
