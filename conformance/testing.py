"""The suite as pytest tests, one test per check (and configuration).

In a project's own tests:

    # tests/test_my_port_conformance.py
    from mmtp.conformance.testing import pytest_tests
    test_conformance = pytest_tests("mypkg.port:make_adapter")   # profile="ci", seed=0

Each check becomes `test_conformance[<check>-<config>]`: a failure shows the measured
errors, the tolerances, the falsifying example and the reproduction command; a check the
adapter cannot run (a missing capability) is skipped with "not supported: ..." as its reason
(visible with `pytest -rs`), never passed.
"""

from __future__ import annotations

import warnings
from typing import Any

import pytest


def pytest_tests(impl: Any, profile: str = "ci", *, seed: int = 0, configs=None, checks=None, xfail=(), shrink=True):
    """A pytest test function parametrized over the suite's checks for `impl`.

    The runner's public API does the work (`plan`, `run_check`, `apply_xfail`); this maps its
    statuses to pytest's outcomes: failed / error fail, xfail is pytest's xfail, xpass fails,
    not supported is a skip with its reason.
    """
    from .checks import Context
    from .adapter import load_adapter
    from .report import failure_lines
    from .runner import apply_xfail, configurations, plan, profile_named, reproduce_command, run_check, unmatched

    prof = profile_named(profile)
    xfail = list(xfail)
    for pattern in unmatched(xfail):
        warnings.warn(f"mmtp.conformance: xfail entry {pattern!r} matches no check", stacklevel=2)
    cases = [pytest.param(check, name, config, id=f"{check.name}-{name}")
             for check, name, config in plan(checks, configurations(profile, configs))]
    contexts: dict[str, Context] = {}

    @pytest.mark.parametrize(("check", "config_name", "config"), cases)
    def test_conformance(check, config_name, config):
        if config_name not in contexts:
            contexts[config_name] = Context(load_adapter(impl, config), config,
                                            factory=lambda other: load_adapter(impl, other))
        repro = reproduce_command(impl, profile, seed, check.name, config_name, name_config=True)
        result = apply_xfail(run_check(check, contexts[config_name], profile=prof, seed=seed, shrink=shrink,
                                       config_name=config_name, reproduce=repro), xfail)
        if result.status == "not supported":
            pytest.skip(f"not supported: {result.message}")
        if result.status == "xfail":
            pytest.xfail("\n".join(failure_lines(result)))
        if result.status == "xpass":
            pytest.fail(f"{check.name} is listed as an expected failure but passed", pytrace=False)
        if result.status in ("failed", "error"):
            pytest.fail("\n".join(failure_lines(result)), pytrace=False)

    return test_conformance


__all__ = ["pytest_tests"]
