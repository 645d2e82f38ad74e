"""Metrics against hand-worked examples with the official Argoverse 1 (and 2) semantics."""

import numpy as np
import pytest

from mmtp.reference import evaluate

GT = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]])  # (1, 3, 2), straight along +x


def offset_modes(offsets):
    """Mode m = ground truth shifted by offsets[m] in y: ADE = FDE = |offset|."""
    return np.stack([GT[0] + np.array([0.0, d]) for d in offsets])[None]


def test_without_probabilities_first_minimum_wins():
    out = evaluate(offset_modes([3, 1, 1, 2.5, 4, 5]), GT)
    assert out["best_mode"].tolist() == [1]
    assert out["minFDE"] == 1.0 and out["minADE"] == 1.0 and out["MR"] == 0.0
    assert "brier-minFDE" not in out


def test_ties_are_broken_in_probability_rank_order():
    """Modes 1 and 2 tie on FDE; ranked by probability (stable), mode 2 (p = 0.3) comes first."""
    probs = np.array([[0.1, 0.2, 0.3, 0.1, 0.2, 0.1]])
    out = evaluate(offset_modes([3, 1, 1, 2.5, 4, 5]), GT, probs)
    assert out["best_mode"].tolist() == [2]
    assert out["brier-minFDE"] == pytest.approx(1.0 + (1 - 0.3) ** 2, rel=1e-15)


def test_top_k_pruning_and_renormalisation():
    """8 modes, K = 6: the two least likely (p = 0.05) are dropped, one of them a perfect forecast."""
    offsets = [0.0, 3.0, 0.5, 2.0, 1.5, 4.0, 5.0, 6.0]
    probs = np.array([[0.05, 0.3, 0.05, 0.2, 0.1, 0.1, 0.1, 0.1]])
    out = evaluate(offset_modes(offsets), GT, probs, k=6)
    assert out["best_mode"].tolist() == [4]  # best FDE among the kept modes
    assert out["minFDE"] == pytest.approx(1.5)
    assert out["best_probability"][0] == pytest.approx(0.1 / 0.9, rel=1e-14)
    assert out["brier-minFDE"] == pytest.approx(1.5 + (1 - 1 / 9) ** 2, rel=1e-14)


def test_stable_sort_keeps_submitted_order_among_equal_probabilities():
    """Six equal probabilities, K = 3: the first three submitted modes are kept."""
    out = evaluate(offset_modes([2.0, 3.0, 4.0, 0.0, 0.0, 0.0]), GT, np.full((1, 6), 1 / 6), k=3)
    assert out["best_mode"].tolist() == [0] and out["minFDE"] == 2.0
    assert out["best_probability"][0] == pytest.approx(1 / 3)


def test_fewer_modes_than_k():
    out = evaluate(offset_modes([2.5, 0.5]), GT, np.array([[0.2, 0.6]]), k=6)
    assert out["best_mode"].tolist() == [1]
    assert out["brier-minFDE"] == pytest.approx(0.5 + (1 - 0.75) ** 2)  # 0.6 / 0.8 after renormalising


def test_min_ade_comes_from_the_min_fde_mode():
    close_early = GT[0] + np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 1.2]])  # ADE 0.4, FDE 1.2
    close_late = GT[0] + np.array([[0.0, 3.0], [0.0, 3.0], [0.0, 0.9]])  # ADE 2.3, FDE 0.9
    out = evaluate(np.stack([close_early, close_late])[None], GT)
    assert out["best_mode"].tolist() == [1]
    assert out["minFDE"] == pytest.approx(0.9) and out["minADE"] == pytest.approx(2.3)


def test_miss_is_strictly_greater_than_threshold():
    exact = evaluate(offset_modes([2.0]), GT)
    beyond = evaluate(offset_modes([2.0 + 1e-9]), GT)
    assert exact["MR"] == 0.0 and beyond["MR"] == 1.0
    assert evaluate(offset_modes([2.0]), GT, miss_threshold=1.5)["MR"] == 1.0


def test_diagonal_case_and_batch_means():
    """Two samples: a diagonal miss of 3-4-5 and a perfect forecast."""
    gt = np.concatenate([GT, GT])
    pred = np.stack([GT[0] + np.array([3.0, 4.0]), GT[0]])[:, None]  # (2, 1, 3, 2)
    out = evaluate(pred, gt, np.ones((2, 1)), k=1)
    np.testing.assert_allclose(out["min_fde"], [5.0, 0.0])
    assert out["minFDE"] == 2.5 and out["MR"] == 0.5 and out["brier-minFDE"] == 2.5


def test_argoverse2_convention_scores_all_modes_in_submitted_order():
    probs = np.array([[0.1, 0.2, 0.3, 0.1, 0.2, 0.1]])
    out = evaluate(offset_modes([3, 1, 1, 2.5, 4, 5]), GT, probs, convention="argoverse2")
    assert out["best_mode"].tolist() == [1]  # no ranking: first minimum as submitted
    assert out["brier-minFDE"] == pytest.approx(1.0 + 0.8 ** 2)
    unnormalised = evaluate(offset_modes([3, 1]), GT, np.array([[0.5, 0.5]]) * 0.5, convention="argoverse2")
    assert unnormalised["best_probability"][0] == 0.25  # as given (av2's compute_brier_fde, normalize=False)
    with pytest.raises(ValueError, match="at most k = 6"):
        evaluate(offset_modes(range(8)), GT, np.full((1, 8), 1 / 8), convention="argoverse2")


@pytest.mark.parametrize("kwargs,message", [
    ({"probabilities": np.array([[0.5, np.nan]])}, "probabilities"),
    ({"probabilities": np.array([[0.5, -0.1]])}, "probabilities"),
    ({"probabilities": np.array([[0.0, 0.0]])}, "sum to 0"),
    ({"probabilities": np.array([[0.5]])}, "probabilities"),
    ({"k": 0}, "k"),
    ({"convention": "nuscenes"}, "convention"),
])
def test_bad_inputs_are_named(kwargs, message):
    with pytest.raises(ValueError, match=message):
        evaluate(offset_modes([1, 2]), GT, **kwargs)


@pytest.mark.parametrize("kwargs,message", [
    ({"miss_threshold": "2.0"}, "miss_threshold"),
    ({"miss_threshold": None}, "miss_threshold"),
    ({"miss_threshold": True}, "miss_threshold"),
    ({"probabilities": np.array([[0.5, 0.5]], dtype=complex)}, "probabilities: expected a real numeric"),
    ({"probabilities": np.array([[1e308, 1e308]])}, "largest float"),
])
def test_more_bad_arguments_are_named_without_warnings(kwargs, message):
    with np.errstate(all="raise"):
        with pytest.raises(ValueError, match=message):
            evaluate(offset_modes([1, 2]), GT, **kwargs)


def test_non_real_trajectories_are_refused_not_converted():
    with pytest.raises(ValueError, match="trajectories: expected a real numeric array"):
        evaluate(offset_modes([1, 2]).astype(complex), GT)
    with pytest.raises(ValueError, match="future: expected a real numeric array"):
        evaluate(offset_modes([1, 2]), GT.astype(str))


def test_unnormalised_probabilities_are_renormalised_over_the_kept_modes():
    """Probabilities (2, 6) need not sum to one: only their ratios over the top K matter."""
    out = evaluate(offset_modes([2.5, 0.5, 3.0]), GT, np.array([[2.0, 6.0, 1.0]]), k=2)
    assert out["best_mode"].tolist() == [1]
    assert out["brier-minFDE"] == pytest.approx(0.5 + (1 - 6.0 / 8.0) ** 2, rel=1e-15)


def test_huge_coordinates_are_fine():
    """1e6 m from the origin (a city-frame coordinate): errors are still exact, no warnings."""
    shift = np.array([1e6, -1e6])
    with np.errstate(all="raise"):
        out = evaluate(offset_modes([3.0, 1.5]) + shift, GT + shift, np.array([[0.4, 0.6]]))
    assert out["minFDE"] == pytest.approx(1.5, rel=1e-9) and out["MR"] == 0.0
