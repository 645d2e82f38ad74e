"""The catalogue of plausible porting bugs (tests/broken_adapters.py): each differs from the
reference on some valid input (its witness, shown here without the suite), and the suite's CI
profile kills it with the check that names it (its `primary`, pinned here).

The full picture (every check that fails for every bug, the kill rate and the time) is
`python tests/catalogue_kill_rate.py`, reported in docs/conformance.md.
"""

from __future__ import annotations

import collections

import numpy as np
import pytest

import broken_adapters
from broken_adapters import CATALOGUE, CLASSES
from broken_forward import broken_forward
from mmtp.conformance import brute_force
from mmtp.conformance.checks._predictions import hand_worked_losses
from mmtp.conformance.checks.base import scaled_weights
from mmtp.conformance.runner import run_suite
from mmtp.conformance.strategies import (BatchSpec, PredictionSpec, constructed_batch_specs, constructed_configs,
                                         domain_batch_specs)
from mmtp.reference import evaluate, forward, loss
from mmtp.spec import domains, init_weights, small_config

CONFIG = small_config()
OUTPUTS = ("trajectories", "probabilities", "scores", "agent_attention", "map_attention")


def test_the_catalogue_has_40_or_more_bugs_in_every_class():
    assert len(CATALOGUE) >= 40
    by_class = collections.Counter(bug.cls for bug in CATALOGUE.values())
    assert set(by_class) == set(CLASSES)
    assert all(bug.primary for bug in CATALOGUE.values())
    assert set(broken_adapters.BROKEN) == set(CATALOGUE)


# ---- witnesses: each bug differs from the reference on some valid input ----------------------------------

def _forward_inputs(witness: str):
    """(batch, weights, config) on which a forward bug shows."""
    if witness == "domain":  # every dtype, layout, gap pattern, slot pattern and angle convention
        for spec in domain_batch_specs(CONFIG):
            yield spec.build(CONFIG), init_weights(CONFIG, 0), CONFIG
        return
    if witness == "configs":  # every field the model reads, varied
        for config in constructed_configs(CONFIG):
            for spec in constructed_batch_specs(config)[:2]:
                yield spec.build(config), init_weights(config, 0), config
        return
    specs = constructed_batch_specs(CONFIG) + [
        BatchSpec(4, 6, 7, 4, 0.3, 0.3, "realistic", True, 5), BatchSpec(2, 3, 0, 4, 0.3, 0.3, "realistic", True, 6),
        BatchSpec(2, 3, 4, 4, 0.3, 1.0, "realistic", True, 7)]  # lanes, every one padded
    weights = scaled_weights(CONFIG) if witness == "scaled" else init_weights(CONFIG, 0)
    for spec in specs:
        batch = spec.build(CONFIG)
        batch["agents"][~batch["agents_mask"]] = np.nan  # padded slots hold anything
        yield batch, weights, CONFIG


def _relative_error(actual: dict, expected: dict) -> float:
    worst = 0.0
    for key in OUTPUTS:
        a, e = np.asarray(actual[key], dtype=np.float64), np.asarray(expected[key], dtype=np.float64)
        if a.shape != e.shape:
            return np.inf
        if a.size:
            with np.errstate(invalid="ignore"):
                err = np.abs(a - e) / (1.0 + np.abs(e))
            worst = max(worst, float(np.max(np.where(np.isfinite(err), err, np.inf))))
    return worst


def _forward_witness(bug) -> tuple[float, float]:
    """(the bug's largest relative error against the reference, a correct port's in the same precision)."""
    worst_bug, worst_ok = 0.0, 0.0
    with np.errstate(all="ignore"):
        for batch, weights, config in _forward_inputs(bug.witness):
            ref = forward(weights, batch, config)
            try:
                worst_bug = max(worst_bug, _relative_error(broken_forward(weights, batch, config, bug.name, bug.dtype), ref))
            except (ValueError, IndexError, KeyError):  # raising on a valid input differs too
                worst_bug = np.inf
            worst_ok = max(worst_ok, _relative_error(broken_forward(weights, batch, config, None, bug.dtype), ref))
    return worst_bug, worst_ok


def _modifies_its_inputs(name: str) -> bool:
    """Whether the adapter of bug `name` changes a float32 batch it is handed (padded slots hold NaN)."""
    adapter = broken_adapters.BROKEN[name](CONFIG)
    adapter.load_weights(init_weights(CONFIG, 0))
    batch = constructed_batch_specs(CONFIG)[0].build(CONFIG)
    batch["agents"] = batch["agents"].astype(np.float32)
    batch["agents"][~batch["agents_mask"]] = np.nan
    before = batch["agents"].copy()
    adapter.forward(batch)
    return not np.array_equal(before, batch["agents"], equal_nan=True)


def _prediction_inputs():
    yield from (example.data for example in hand_worked_losses())  # an exact FDE tie at the best mode
    base = PredictionSpec(batch_size=3, num_modes=6, steps=5, scale="realistic", ties="fde", near_threshold=False,
                          seed=41)
    yield base
    yield base.replace(ties="none", alpha=2.5, beta=0.1, seed=42)
    yield base.replace(ties="none", logit_scale=1000.0, seed=43)
    yield base.replace(batch_size=1, ties="duplicate", beta=30.0, seed=44)
    yield base.replace(ties="none", scale="kilometres", seed=45)  # every FDE past 745 m
    yield base.replace(ties="none", alpha=0.0, seed=46)
    yield base.replace(ties="none", alpha=2.5, beta=0.5, number_type="numpy", seed=47)


def _metric_inputs():
    base = PredictionSpec(batch_size=4, num_modes=6, steps=5, scale="realistic", ties="cut", near_threshold=False,
                          seed=51, k=3, confidences="unnormalised")
    yield base, True, 3
    yield base.replace(ties="fde", confidences="zeros", seed=52), True, 3
    yield base.replace(ties="none", near_threshold=True, miss_threshold=0.5, seed=53), True, 6
    yield base.replace(ties="none", near_threshold=True, miss_threshold=2.0, seed=54), False, 6
    yield base.replace(ties="none", seed=55, num_modes=8), True, 6
    yield base.replace(ties="none", near_threshold=True, miss_threshold=3.0, seed=56), True, 6
    yield base.replace(ties="none", near_threshold=True, miss_threshold=0.0, seed=57), True, 6
    yield base.replace(ties="none", number_type="numpy", seed=58), True, 3


def _differs(actual: dict, expected: dict, keys) -> bool:
    for key in keys:
        if key not in expected:
            continue
        a, e = np.asarray(actual[key], dtype=np.float64), np.asarray(expected[key], dtype=np.float64)
        if a.shape != e.shape or not np.array_equal(np.isfinite(a), np.isfinite(e)):
            return True
        if np.any(np.abs(a - e)[np.isfinite(e)] > 1e-9 * (1.0 + np.abs(e[np.isfinite(e)]))):
            return True
    return False


@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_each_bug_differs_from_the_reference_on_its_witness(name):
    bug = CATALOGUE[name]
    if bug.witness == "in place":
        assert _modifies_its_inputs(name) and not _modifies_its_inputs("relu")
        return
    if bug.kind == "forward":
        worst_bug, worst_ok = _forward_witness(bug)
        assert worst_bug > max(10.0 * worst_ok, 1e-9), (worst_bug, worst_ok)
        return
    if bug.kind == "gradients":
        pytest.importorskip("torch")
    adapter = broken_adapters.BROKEN[name](CONFIG)
    if name in ("elu_derivative", "sigmoid_derivative"):  # through the model: against the torch model's own backward
        correct = broken_adapters.TorchAdapter64(CONFIG)
        weights = init_weights(CONFIG, 0)
        adapter.load_weights(weights)
        correct.load_weights(weights)
        batch = constructed_batch_specs(CONFIG)[0].build(CONFIG)
        got, want = adapter.parameter_gradients(batch), correct.parameter_gradients(batch)
        assert any(_differs(got[term], want[term], list(want[term])) for term in want)
        return
    if bug.kind == "metrics":
        found = []
        for spec, with_p, k in _metric_inputs():
            x = spec.build()
            p = x["probabilities"] if with_p else None
            args = (x["trajectories"], x["future"], p)
            kwargs = {"k": domains.as_number_type(k, spec.number_type), "miss_threshold": spec.number("miss_threshold")}
            if name.startswith("av2_"):  # every mode scored: K at least M
                kwargs.update(convention="argoverse2", k=max(k, spec.num_modes))
            found.append(_differs(adapter.metrics(*args, **kwargs), evaluate(*args, **kwargs),
                                  ("min_ade", "min_fde", "miss", "best_mode", "brier_min_fde", "MR", "minADE")))
        assert any(found)
        return
    found = []
    with np.errstate(all="ignore"):
        for spec in _prediction_inputs():
            x = spec if isinstance(spec, dict) else spec.build()
            alpha, beta = (0.5, 1.0) if isinstance(spec, dict) else (spec.number("alpha"), spec.number("beta"))
            args = (x["trajectories"], x["scores"], x["future"])
            if bug.kind == "loss":
                found.append(_differs(adapter.loss(*args, alpha=alpha, beta=beta), loss(*args, alpha=alpha, beta=beta),
                                      ("loss", "score_loss", "trajectory_loss", "best_mode", "soft_targets")))
            else:
                got = adapter.loss_gradients(*args, alpha=alpha, beta=beta)
                want = brute_force.loss_gradients(*args, alpha=alpha, beta=beta)
                found.append(any(_differs(got[term], want[term], ("trajectories", "scores")) for term in want))
    assert any(found)


def test_the_rewired_reference_is_the_reference():
    """broken_forward without a bug equals the reference bit for bit (float64), so each witness is the bug's."""
    for weights in (init_weights(CONFIG, 0), scaled_weights(CONFIG)):
        for spec in constructed_batch_specs(CONFIG):
            batch = spec.build(CONFIG)
            ref, ours = forward(weights, batch, CONFIG), broken_forward(weights, batch, CONFIG)
            assert all(np.array_equal(ref[k], ours[k]) for k in ref)


# ---- the suite kills each, with the check that names it ------------------------------------------------

@pytest.mark.slow  # the catalogue: one CI-profile check per bug
@pytest.mark.parametrize("name", sorted(CATALOGUE))
def test_each_bug_is_killed_by_its_primary_check_in_the_ci_profile(name):
    bug = CATALOGUE[name]
    if bug.kind == "gradients":
        pytest.importorskip("torch")
    report = run_suite(broken_adapters.BROKEN[name], profile="ci", seed=0, shrink=False, checks=[bug.primary])
    result = report.result(bug.primary)
    assert result.status == bug.outcome, (result.status, result.message)
    assert result.falsifying_example and result.reproduce
    assert bug.outcome == "error" or any(not c.passed for c in result.comparisons)
    assert not report.passed and report.exit_code == 1
    assert f"{bug.outcome.upper()}: {bug.primary} " in report.table()


def test_a_correct_float32_numpy_port_passes_the_model_checks():
    """The float32 catalogue entries' baseline: the same code without the bug passes, so what kills them is the bug."""
    report = run_suite(broken_adapters.correct_float32, profile="ci", seed=0,
                       checks=["equivalence.outputs", "normalisation.probabilities"])
    assert report.passed, report.table()
