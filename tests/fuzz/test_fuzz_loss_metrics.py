"""Fuzzing the loss and the metrics of both implementations with hostile arguments.

The outcome rule (conftest.py), plus parity: the reference and the torch implementation must
refuse exactly the same inputs, and where both return, agree with each other and with an
independent formulation (Python loops and math.hypot) at every scale from 1e-300 to 1e300.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import torch
from conftest import examples, probe
from hypothesis import given
from hypothesis import strategies as st

from mmtp.reference import evaluate as ref_evaluate
from mmtp.reference import loss as ref_loss
from mmtp.torch_impl import evaluate as torch_evaluate
from mmtp.torch_impl import loss as torch_loss

ARGUMENTS = ("trajectories", "future", "scores", "probabilities", "k", "miss_threshold", "convention", "alpha",
             "beta")
HOSTILE_FLOATS = [np.nan, np.inf, -np.inf]


@st.composite
def predictions(draw):
    b, m, t = draw(st.integers(1, 3)), draw(st.integers(1, 7)), draw(st.integers(1, 5))
    scale = 10.0 ** draw(st.integers(-300, 300))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    trajectories = rng.normal(size=(b, m, t, 2)) * scale
    future = rng.normal(size=(b, t, 2)) * scale
    if draw(st.booleans()):  # near-ties: every mode close to the truth
        trajectories = future[:, None] + rng.normal(size=(b, m, t, 2)) * scale * 1e-3
    scores = rng.normal(size=(b, m)) * 10.0 ** draw(st.integers(-3, 3))
    probabilities = np.exp(scores - scores.max(1, keepdims=True))
    probabilities /= probabilities.sum(1, keepdims=True)
    arrays = {"trajectories": trajectories, "future": future, "scores": scores, "probabilities": probabilities}
    damage = draw(st.sampled_from(["none"] * 6 + ["nan", "shape", "dtype", "probabilities"]))
    name = draw(st.sampled_from(sorted(arrays)))
    if damage == "nan":
        arrays[name] = arrays[name].copy()
        arrays[name].flat[draw(st.integers(0, arrays[name].size - 1))] = draw(st.sampled_from(HOSTILE_FLOATS))
    elif damage == "shape":
        arrays[name] = arrays[name][..., :-1] if arrays[name].shape[-1] > 1 else arrays[name][None]
    elif damage == "dtype":
        arrays[name] = draw(st.sampled_from([arrays[name] > 0, arrays[name].astype(np.complex128),
                                             arrays[name].astype(str)]))
    elif damage == "probabilities":
        p = arrays["probabilities"].copy()
        kind = draw(st.sampled_from(["negative", "above one", "zero", "overflow", "unnormalised"]))
        p[0, 0] = {"negative": -0.1, "above one": 1.5, "zero": 0.0, "overflow": 1e308, "unnormalised": 3.0}[kind]
        if kind in ("zero", "overflow"):
            p[0] = 0.0 if kind == "zero" else 1e308
        arrays["probabilities"] = p
    return arrays


K_VALUES = [6, np.int64(6), 1, 3, np.int32(2), 0, -1, 6.0, True, 10**20, "6", None]
THRESHOLDS = [2.0, 0.0, 1e-300, np.float32(2.0), -1.0, np.nan, np.inf, "2", True]
CONVENTIONS = ["argoverse1", "argoverse2", "av1", None]
ALPHAS = [0.5, 0.0, 2.0, np.float64(1.5), -1.0, np.nan, np.inf, True, "0.5"]
BETAS = [1.0, 0.25, 1e-300, 1e3, 0.0, -1.0, np.nan, np.inf, True, "1"]


def _quiet(fn):
    """Run fn with every NumPy/torch warning an error: a warning is no documented outcome."""
    def run():
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            return fn()
    return run


def _tensor(a):
    return torch.from_numpy(np.ascontiguousarray(a)) if isinstance(a, np.ndarray) and a.dtype.kind in "fc" else a


def independent_min_fde(trajectories, future, probabilities, k, convention):
    """min over the kept modes of math.hypot of the final displacement; kept as the metrics'
    docstring says (AV1: top k by probability, stable; or the first k; AV2: all)."""
    out = []
    for b in range(trajectories.shape[0]):
        m = trajectories.shape[1]
        if convention == "argoverse2":
            kept = list(range(m))
        elif probabilities is None:
            kept = list(range(min(int(k), m)))
        else:
            kept = sorted(range(m), key=lambda j: -probabilities[b, j])[: min(int(k), m)]
        out.append(min(math.hypot(trajectories[b, j, -1, 0] - future[b, -1, 0],
                                  trajectories[b, j, -1, 1] - future[b, -1, 1]) for j in kept))
    return np.array(out)


@examples(short=40, long=10000)
@given(predictions(), st.sampled_from(K_VALUES), st.sampled_from(THRESHOLDS), st.sampled_from(CONVENTIONS),
       st.booleans())
def test_evaluate_refuses_the_same_inputs_in_both_and_agrees_elsewhere(arrays, k, threshold, convention, with_p):
    kwargs = {"k": k, "miss_threshold": threshold, "convention": convention}
    p = arrays["probabilities"] if with_p else None
    ok_r, ref = probe("reference.evaluate", _quiet(lambda: ref_evaluate(arrays["trajectories"], arrays["future"], p,
                                                                        **kwargs)), ARGUMENTS)
    ok_t, tor = probe("torch_impl.evaluate", _quiet(lambda: torch_evaluate(
        _tensor(arrays["trajectories"]), _tensor(arrays["future"]), _tensor(p), **kwargs)), ARGUMENTS)
    assert ok_r == ok_t, f"reference {'returned' if ok_r else ref}; torch {'returned' if ok_t else tor}"
    if not ok_r:
        assert type(ref) is type(tor)
        return
    for key in ("min_ade", "min_fde", "miss", "best_mode") + (("brier_min_fde",) if with_p else ()):
        r, t = np.asarray(ref[key]), tor[key].cpu().numpy()
        assert np.all(np.isfinite(r.astype(np.float64))), (key, r)  # finite inputs, finite outputs
        assert np.allclose(r, t, rtol=1e-12, atol=0), (key, r, t)
    want = independent_min_fde(arrays["trajectories"], arrays["future"], p, k, convention)
    assert np.allclose(ref["min_fde"], want, rtol=1e-12, atol=0), (ref["min_fde"], want)


@examples(short=40, long=10000)
@given(predictions(), st.sampled_from(ALPHAS), st.sampled_from(BETAS))
def test_loss_refuses_the_same_inputs_in_both_and_agrees_elsewhere(arrays, alpha, beta):
    tr, sc, fu = arrays["trajectories"], arrays["scores"], arrays["future"]
    ok_r, ref = probe("reference.loss", _quiet(lambda: ref_loss(tr, sc, fu, alpha=alpha, beta=beta)), ARGUMENTS)
    ok_t, tor = probe("torch_impl.loss", _quiet(lambda: torch_loss(_tensor(tr), _tensor(sc), _tensor(fu),
                                                                   alpha=alpha, beta=beta)), ARGUMENTS)
    assert ok_r == ok_t, f"reference {'returned' if ok_r else ref}; torch {'returned' if ok_t else tor}"
    if not ok_r:
        assert type(ref) is type(tor)
        return
    for key in ("loss", "score_loss", "trajectory_loss", "best_mode", "final_displacement_errors"):
        r, t = np.asarray(ref[key], dtype=np.float64), tor[key].detach().double().numpy()
        assert np.all(np.isfinite(r)), (key, r)
        assert np.allclose(r, t, rtol=1e-9, atol=0), (key, r, t)
    fde = np.array([[math.hypot(*(tr[b, m, -1] - fu[b, -1])) for m in range(tr.shape[1])] for b in range(tr.shape[0])])
    assert np.array_equal(ref["best_mode"], [int(np.argmin(row)) for row in fde])
    assert np.allclose(ref["final_displacement_errors"], fde, rtol=1e-12, atol=0)
