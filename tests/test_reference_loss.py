"""The loss against hand-worked values and its stated reductions."""

import math

import numpy as np
import pytest

from mmtp.reference import loss
from mmtp.reference.loss import smooth_l1

GT = np.array([[[0.0, 0.0], [2.0, 0.0]]])  # (B=1, T=2, 2)
MODES = np.array([[[[0.0, 0.0], [2.0, 3.0]],  # FDE 3
                   [[0.5, 0.0], [2.0, -1.0]]]])  # FDE 1: the best mode
SCORES = np.array([[0.0, math.log(3.0)]])  # probabilities 1/4, 3/4


def test_hand_worked_example():
    out = loss(MODES, SCORES, GT, alpha=0.5)
    # best mode 1; its errors (0.5, 0, 0, -1): smooth-L1 0.125, 0, 0, 0.5; mean over 2 T = 4 entries
    assert out["best_mode"].tolist() == [1]
    assert out["trajectory_loss"] == pytest.approx(0.625 / 4, rel=1e-15)
    p_gt = np.array([1.0, math.e ** 2]) / (1.0 + math.e ** 2)  # softmax(-[3, 1])
    np.testing.assert_allclose(out["soft_targets"][0], p_gt, rtol=1e-14)
    expected_score = -(p_gt[0] * math.log(0.25) + p_gt[1] * math.log(0.75))
    assert out["score_loss"] == pytest.approx(expected_score, rel=1e-13)
    assert out["loss"] == pytest.approx(expected_score + 0.5 * 0.625 / 4, rel=1e-13)
    np.testing.assert_allclose(out["final_displacement_errors"], [[3.0, 1.0]], rtol=1e-15)


def test_ties_in_fde_pick_the_first_mode():
    modes = np.array([[[[1.0, 0.0], [2.0, 1.0]], [[9.0, 9.0], [2.0, -1.0]]]])  # both FDE 1
    out = loss(modes, np.zeros((1, 2)), GT)
    assert out["best_mode"].tolist() == [0]
    assert out["trajectory_loss"] == pytest.approx((0.5 + 0.0 + 0.0 + 0.5) / 4)


def test_reductions_are_means_over_batch():
    rng = np.random.default_rng(0)
    traj, scores, gt = rng.normal(size=(3, 4, 5, 2)), rng.normal(size=(3, 4)), rng.normal(size=(3, 5, 2))
    whole = loss(traj, scores, gt, alpha=0.7)
    parts = [loss(traj[i : i + 1], scores[i : i + 1], gt[i : i + 1], alpha=0.7) for i in range(3)]
    for key in ("loss", "score_loss", "trajectory_loss"):
        assert whole[key] == pytest.approx(np.mean([p[key] for p in parts]), rel=1e-13)


def test_smooth_l1_definition_and_beta():
    x = np.array([-3.0, -1.0, -0.2, 0.0, 0.4, 1.0, 2.5])
    np.testing.assert_allclose(smooth_l1(x), [2.5, 0.5, 0.02, 0.0, 0.08, 0.5, 2.0], rtol=1e-15)
    np.testing.assert_allclose(smooth_l1(x, beta=2.0), [2.0, 0.25, 0.01, 0.0, 0.04, 0.25, 1.5], rtol=1e-15)


def test_score_loss_is_stable_for_extreme_logits():
    scores = np.array([[1e4, -1e4]])
    out = loss(MODES, scores, GT)
    assert np.isfinite(out["loss"])


@pytest.mark.parametrize("args,message", [
    ((MODES[:, :, :, :1], SCORES, GT), "trajectories"),
    ((MODES, SCORES[:, :1], GT), "scores"),
    ((MODES, SCORES, GT[:, :1]), "future"),
    ((MODES * np.nan, SCORES, GT), "trajectories"),
    ((MODES, SCORES + np.inf, GT), "scores"),
])
def test_bad_inputs_are_named(args, message):
    with pytest.raises(ValueError, match=message):
        loss(*args)


def test_an_empty_batch_is_refused():
    with pytest.raises(ValueError, match="B, M, T >= 1"):
        loss(np.zeros((0, 2, 2, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)))


def test_extreme_logits_give_the_exact_cross_entropy():
    """log p = (0, -2e4) exactly, so L_score = 2e4 * p_gt[1] (no overflow, no lost precision)."""
    out = loss(MODES, np.array([[1e4, -1e4]]), GT)
    p_gt_1 = math.e ** 2 / (1.0 + math.e ** 2)  # softmax(-[3, 1])[1] = e^-1 / (e^-3 + e^-1)
    assert out["score_loss"] == pytest.approx(2e4 * p_gt_1, rel=1e-12)


@pytest.mark.parametrize("kwargs,message", [
    ({"alpha": float("nan")}, "alpha"), ({"alpha": -0.5}, "alpha"), ({"alpha": "0.5"}, "alpha"),
    ({"beta": 0.0}, "beta"), ({"beta": -1.0}, "beta"), ({"beta": float("inf")}, "beta"),
])
def test_bad_weights_of_the_terms_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        loss(MODES, SCORES, GT, **kwargs)


@pytest.mark.parametrize("args,message", [
    ((MODES.astype(complex), SCORES, GT), "trajectories: expected a real numeric array"),
    ((MODES.astype(str), SCORES, GT), "trajectories: expected a real numeric array"),
    ((MODES, SCORES, GT.astype(complex)), "future: expected a real numeric array"),
    ((MODES, SCORES > 0, GT), "scores: expected a real numeric array"),
])
def test_non_real_inputs_are_refused_not_converted(args, message):
    with np.errstate(all="raise"):
        with pytest.raises(ValueError, match=message):
            loss(*args)
