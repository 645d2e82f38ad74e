"""The torch metrics against the reference's: every key, ties, thresholds, conventions, errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mmtp.reference import evaluate as reference_evaluate
from mmtp.torch_impl import evaluate

PER_SAMPLE = ("min_ade", "min_fde", "miss", "best_mode", "brier_min_fde", "best_probability")
MEANS = ("minADE", "minFDE", "MR", "brier-minFDE")


def random_case(seed, b=16, m=6, t=30):
    rng = np.random.default_rng(seed)
    future = np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)
    trajectories = future[:, None] + rng.normal(0.0, 3.0, (b, m, t, 2)) * np.linspace(0.1, 1.0, t)[:, None]
    p = rng.random((b, m))
    return trajectories, future, p / p.sum(1, keepdims=True)


def assert_same(out, ref, tol=1e-12):
    assert set(out) == set(ref)
    for key in ref:
        if key in MEANS:
            assert isinstance(out[key], float)
            assert out[key] == pytest.approx(ref[key], rel=tol, abs=tol), key
        else:
            got = out[key].numpy()
            if ref[key].dtype.kind in "biu":
                assert np.array_equal(got, ref[key]), key
            else:
                assert np.allclose(got, ref[key], rtol=tol, atol=tol), key


@pytest.mark.parametrize("m, k", [(6, 6), (8, 6), (3, 6), (6, 1)])
@pytest.mark.parametrize("with_probabilities", [True, False])
def test_argoverse1_matches_reference(m, k, with_probabilities):
    y, f, p = random_case(seed=m + k, m=m)
    p = p if with_probabilities else None
    ref = reference_evaluate(y, f, p, k=k)
    out = evaluate(torch.tensor(y), torch.tensor(f), None if p is None else torch.tensor(p), k=k)
    assert_same(out, ref)
    assert 0 < ref["MR"] < 1, "the case should have hits and misses"


def test_argoverse2_matches_reference():
    y, f, p = random_case(seed=3, m=5)
    assert_same(evaluate(torch.tensor(y), torch.tensor(f), torch.tensor(p), k=6, convention="argoverse2"),
                reference_evaluate(y, f, p, k=6, convention="argoverse2"))


def test_float32_matches_reference_within_rounding():
    y, f, p = random_case(seed=4)
    ref = reference_evaluate(y, f, p)
    out = evaluate(torch.tensor(y, dtype=torch.float32), torch.tensor(f, dtype=torch.float32),
                   torch.tensor(p, dtype=torch.float32))
    assert np.array_equal(out["best_mode"].numpy(), ref["best_mode"])
    for key in ("minADE", "minFDE", "brier-minFDE"):
        assert out[key] == pytest.approx(ref[key], rel=1e-5)


def test_ties_and_the_threshold_follow_the_reference():
    """Equal probabilities keep submitted order; equal FDEs pick the first ranked mode; exactly
    the threshold is a hit."""
    t = 4
    future = np.zeros((3, t, 2))
    y = np.zeros((3, 4, t, 2))
    # sample 0: modes 1 and 2 tie on FDE; mode 2 has the higher probability, so it ranks first
    y[0, :, -1] = [[3.0, 0.0], [1.0, 0.0], [0.0, 1.0], [4.0, 0.0]]
    # sample 1: best FDE exactly 2.0 (a hit), modes 0 and 3 tie on FDE and probability
    y[1, :, -1] = [[2.0, 0.0], [3.0, 0.0], [5.0, 0.0], [0.0, 2.0]]
    # sample 2: every mode identical, all probabilities equal
    y[2, :, -1] = [2.5, 0.0]
    p = np.array([[0.1, 0.3, 0.5, 0.1], [0.25, 0.25, 0.25, 0.25], [0.25, 0.25, 0.25, 0.25]])
    for k in (4, 3, 2):
        ref = reference_evaluate(y, future, p, k=k)
        out = evaluate(torch.tensor(y), torch.tensor(future), torch.tensor(p), k=k)
        assert_same(out, ref)
    ref = reference_evaluate(y, future, p, k=4)
    assert ref["best_mode"].tolist() == [2, 0, 0] and ref["miss"].tolist() == [False, False, True]


def test_metric_errors_name_the_argument():
    y, f, p = (torch.tensor(a) for a in random_case(seed=0, b=2, m=3, t=4))
    with pytest.raises(ValueError, match="k: expected an int >= 1"):
        evaluate(y, f, p, k=0)
    with pytest.raises(ValueError, match="convention: expected one of"):
        evaluate(y, f, p, convention="nuscenes")
    with pytest.raises(ValueError, match="miss_threshold"):
        evaluate(y, f, p, miss_threshold=-1.0)
    with pytest.raises(ValueError, match=r"probabilities: expected shape \(2, 3\)"):
        evaluate(y, f, p[:, :2])
    with pytest.raises(ValueError, match="probabilities: expected finite values >= 0"):
        evaluate(y, f, -p)
    with pytest.raises(ValueError, match="sum to 0 in samples"):
        evaluate(y, f, torch.zeros_like(p))
    with pytest.raises(ValueError, match="Argoverse 2 scores at most k = 2 modes, got 3"):
        evaluate(y, f, p, k=2, convention="argoverse2")
    with pytest.raises(ValueError, match=r"future: expected shape \(2, 4, 2\)"):
        evaluate(y, f[:1])
    with pytest.raises(ValueError, match="trajectories: expected finite values"):
        evaluate(y * float("nan"), f)
