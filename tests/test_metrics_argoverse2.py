"""Brier-minFDE under Argoverse 2's rules: probabilities as given, at K = 1 too.

av2's own code (`av2.datasets.motion_forecasting.eval.metrics.compute_brier_fde`) adds
(1 - p)^2 with p the forecast's probability as submitted (`normalize=False`, its default; no
caller in av2 passes True). The reference, the torch metrics and the brute force agree on it,
and with av2's function itself where av2 imports (`pip install --no-deps av2==0.2.1`: its
metrics module needs NumPy only; av2 is not a dependency of this project, so the comparison
skips, saying so, where it is absent).
"""

from __future__ import annotations

import numpy as np
import pytest

from mmtp.conformance import brute_force
from mmtp.reference import evaluate

GT = np.stack([np.arange(1.0, 6.0), np.zeros(5)], axis=-1)[None]  # (1, 5, 2) along +x


def _modes(finals_x):
    """(1, M, 5, 2): mode m runs along +x and ends at x = 5 + finals_x[m] (its FDE)."""
    y = np.repeat(GT[:, None], len(finals_x), axis=1).copy()
    y[0, :, -1, 0] += np.asarray(finals_x, dtype=float)
    return y


def test_k1_keeps_the_models_probability():
    """The most probable of three modes, scored alone (K = 1): brier = FDE + (1 - 0.5)^2, not FDE + 0."""
    y, p = _modes([1.0, 0.5, 3.0]), np.array([[0.5, 0.3, 0.2]])
    top = np.argsort(-p, axis=1, kind="stable")[:, :1]  # what `mmtp evaluate` keeps at K = 1
    y1, p1 = np.take_along_axis(y, top[:, :, None, None], axis=1), np.take_along_axis(p, top, axis=1)
    out = evaluate(y1, GT, p1, k=1, convention="argoverse2")
    assert out["best_probability"].tolist() == [0.5]
    assert out["brier_min_fde"].tolist() == [1.0 + 0.25]
    assert brute_force.metrics_argoverse2(y1, GT, p1)["brier_min_fde"].tolist() == [1.25]
    # Argoverse 1 renormalises what it keeps: the one kept mode has probability 1 there
    assert evaluate(y1, GT, p1, k=1)["brier_min_fde"].tolist() == [1.0]


def test_torch_metrics_and_mmtp_evaluate_score_k1_the_same_way():
    torch = pytest.importorskip("torch")
    from mmtp.torch_impl import evaluate as torch_evaluate
    from mmtp.torch_impl.training.evaluate import score

    rng = np.random.default_rng(0)
    y = rng.normal(0.0, 2.0, (5, 6, 5, 2)) + GT[:, None]
    p = rng.dirichlet(np.ones(6), 5)
    future = np.repeat(GT, 5, axis=0)
    for k in (1, 2, 6):
        top = np.argsort(-p, axis=1, kind="stable")[:, :k]
        yk, pk = np.take_along_axis(y, top[:, :, None, None], axis=1), np.take_along_axis(p, top, axis=1)
        want = brute_force.metrics_argoverse2(yk, future, pk)["brier_min_fde"]
        got = torch_evaluate(torch.tensor(yk), torch.tensor(future), torch.tensor(pk), k=k, convention="argoverse2")
        np.testing.assert_allclose(got["brier_min_fde"].numpy(), want, rtol=1e-12)
        np.testing.assert_allclose(evaluate(yk, future, pk, k=k, convention="argoverse2")["brier_min_fde"], want,
                                   rtol=1e-12)
        np.testing.assert_allclose(score(y, p, future, k, "argoverse2", 2.0)["brier_min_fde"], want, rtol=1e-12)


def _av2():
    return pytest.importorskip("av2.datasets.motion_forecasting.eval.metrics",
                               reason="av2 is not installed (pip install --no-deps av2==0.2.1 to compare with it)")


@pytest.mark.parametrize("k", [1, 2, 6])
@pytest.mark.parametrize("confidences", ["softmax", "unnormalised"])
def test_against_av2s_own_functions(k, confidences):
    """Per track, av2's first minimum of compute_fde, its compute_ade and compute_brier_fde there, and
    compute_is_missed_prediction, against the reference's argoverse2 metrics on the same modes."""
    av2 = _av2()
    rng = np.random.default_rng(k)
    b, t = 8, 5
    future = np.cumsum(rng.normal(0.5, 1.0, (b, t, 2)), axis=1)
    y = future[:, None] + rng.normal(0.0, 2.0, (b, 6, t, 2))
    y[0, 1, -1] = y[0, 0, -1]  # an exact FDE tie: the first in submitted order wins in both
    scores = rng.normal(0.0, 2.0, (b, 6))
    p = np.exp(scores) / np.exp(scores).sum(1, keepdims=True) if confidences == "softmax" else rng.uniform(0, 1, (b, 6))
    top = np.argsort(-p, axis=1, kind="stable")[:, :k]  # the first K in av2's reader order
    yk, pk = np.take_along_axis(y, top[:, :, None, None], axis=1), np.take_along_axis(p, top, axis=1)
    ours = evaluate(yk, future, pk, k=k, convention="argoverse2")
    for i in range(b):
        fde = av2.compute_fde(yk[i], future[i])
        best = int(np.argmin(fde))
        assert ours["best_mode"][i] == best
        assert ours["min_fde"][i] == pytest.approx(fde[best], rel=1e-12)
        assert ours["min_ade"][i] == pytest.approx(av2.compute_ade(yk[i], future[i])[best], rel=1e-12)
        assert ours["brier_min_fde"][i] == pytest.approx(av2.compute_brier_fde(yk[i], future[i], pk[i])[best], rel=1e-12)
        assert bool(ours["miss"][i]) == bool(av2.compute_is_missed_prediction(yk[i], future[i], 2.0)[best])
