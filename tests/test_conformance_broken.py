"""Each deliberately broken adapter (tests/broken_adapters.py) is caught, and by exactly these checks.

The suite runs in its CI profile with seed 0 (shrinking off: it changes the reported
example, not whether a check fails). The expected sets are exact, so a check that stops
catching a bug, or starts failing where it should not, shows up here by name.
"""

from __future__ import annotations

import pytest

import broken_adapters
from mmtp.conformance.runner import run_suite

EXPECTED = {
    "mask_ignored": {"equivalence.outputs", "equivalence.attention", "equivalence.intermediates",
                     "normalisation.agent_attention", "normalisation.map_attention"},
    "softmax_wrong_axis": {"equivalence.outputs", "equivalence.attention", "equivalence.intermediates",
                           "normalisation.map_attention"},
    "heads_averaged": {"equivalence.outputs", "equivalence.intermediates"},
    "mean_pool": {"equivalence.outputs", "equivalence.attention", "equivalence.intermediates"},
    "miss_threshold_ge": {"metrics.miss_threshold", "metrics.brute_force", "metrics.mode_count", "metrics.ties"},
    "best_mode_by_ade": {"loss.brute_force", "metrics.brute_force", "metrics.min_fde_bound", "metrics.miss_threshold",
                         "metrics.mode_count", "metrics.ties", "winner_take_all.loss_gradients", "winner_take_all.soft_targets_no_gradient"},
    "soft_targets_with_gradient": {"winner_take_all.soft_targets_no_gradient", "winner_take_all.model_gradients"},
    "sample_leak": {"batch_independence.independence", "batch_independence.size", "equivalence.outputs", "equivalence.intermediates"},
    "padding_not_cleared": {"masking.agents", "masking.lanes"},
}

# The check whose failure names the bug most directly: it must be among the failures.
PRIMARY = {
    "mask_ignored": "normalisation.agent_attention",
    "softmax_wrong_axis": "normalisation.map_attention",
    "heads_averaged": "equivalence.intermediates",
    "mean_pool": "equivalence.intermediates",
    "miss_threshold_ge": "metrics.miss_threshold",
    "best_mode_by_ade": "loss.brute_force",
    "soft_targets_with_gradient": "winner_take_all.soft_targets_no_gradient",
    "sample_leak": "batch_independence.independence",
    "padding_not_cleared": "masking.agents",
}


def test_every_broken_adapter_has_expectations():
    assert set(EXPECTED) == set(broken_adapters.BROKEN) == set(PRIMARY)


@pytest.mark.parametrize("name", sorted(broken_adapters.BROKEN))
def test_broken_adapter_is_caught_by_named_checks(name):
    if name == "soft_targets_with_gradient":
        pytest.importorskip("torch")
    report = run_suite(broken_adapters.BROKEN[name], profile="ci", seed=0, shrink=False)
    failing = report.failing_checks()
    errors = [(r.name, r.message) for r in report.results if r.status == "error"]
    assert not errors, f"{name}: checks raised instead of failing: {errors}"
    assert PRIMARY[name] in failing
    assert failing == EXPECTED[name], f"{name}: failing {sorted(failing)}, expected {sorted(EXPECTED[name])}"
    assert not report.passed and report.exit_code == 1
    table = report.table()
    for check in failing:  # the suite says which, with the measured error and how to reproduce
        assert f"FAILED: {check} " in table
    for r in report.failures():
        assert r.falsifying_example and r.reproduce
        assert any(not c.passed for c in r.comparisons)
