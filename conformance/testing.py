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
    """A pytest test function parametrized over the suite's checks for `impl`."""
    from .adapter import load_adapter
    from .checks import Context, all_checks
    from .runner import PROFILES, _config, _matches, reproduce_command, run_check, select

    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {profile!r}")
    prof = PROFILES[profile]
    for pattern in xfail:
        if not any(_matches(pattern, c.name) for c in all_checks()):
            warnings.warn(f"mmtp.conformance: xfail entry {pattern!r} matches no check", stacklevel=2)
    config_list = [_config(c) for c in (configs if configs is not None else prof.configs)]
    cases = []
    for index, (config_name, config) in enumerate(config_list):
        for check in select(checks):
            if check.uses_model or index == 0:
                cases.append(pytest.param(check, config_name, config, id=f"{check.name}-{config_name}"))
    contexts: dict[str, Context] = {}

    @pytest.mark.parametrize(("check", "config_name", "config"), cases)
    def test_conformance(check, config_name, config):
        if config_name not in contexts:
            contexts[config_name] = Context(load_adapter(impl, config), config)
        repro = reproduce_command(impl, profile, seed, check.name, config_name, name_config=True)
        result = run_check(check, contexts[config_name], profile=prof, seed=seed, shrink=shrink,
                           config_name=config_name, reproduce=repro)
        expected_failure = any(_matches(p, check.name) for p in xfail)
        if result.status == "not supported":
            pytest.skip(f"not supported: {result.message}")
        if result.status in ("failed", "error"):
            lines = [f"{result.status}: {check.name} [config {config_name}]: {check.doc}"]
            if result.message:
                lines.append(result.message)
            lines += [c.line() for c in result.comparisons if not c.passed]
            lines.append(f"falsifying example: {result.falsifying_example}")
            lines.append(f"reproduce: {result.reproduce}")
            if expected_failure:
                pytest.xfail("\n".join(lines))
            pytest.fail("\n".join(lines), pytrace=False)
        if expected_failure:
            pytest.fail(f"{check.name} is listed as an expected failure but passed", pytrace=False)

    return test_conformance


__all__ = ["pytest_tests"]
