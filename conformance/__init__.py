"""The conformance suite: any implementation of the model, put through the same named checks.

    from mmtp.conformance import run_suite
    report = run_suite("mypkg.port:make_adapter", profile="ci")   # or "reference", "torch", "torch64"
    print(report.table())
    assert report.passed

Modules: `adapter` (the protocol an implementation plugs in through, built-in names),
`adapters` (the reference and torch adapters), `strategies` (hypothesis strategies for
valid batches and predictions), `batches` (seeded NumPy batches), `compare` (comparisons
and their reports), `tolerances` (the one tolerance table), `brute_force` (the loss and
metrics as loops), `checks` (one module per section), `runner` (profiles, running checks), `report` (the
report: table, JSON, failure lines), `compare_reports` (two JSON reports, check for check),
`cli` (`mmtp conform`), `test_conformance` (the suite as pytest: MMTP_IMPL=... pytest
--pyargs mmtp.conformance.test_conformance). See docs/conformance.md.

Importing this package imports neither torch nor hypothesis; `run_suite` needs hypothesis.
"""

from __future__ import annotations

from .adapter import BUILTINS, CAPABILITIES, Adapter, AdapterError, NotSupported, load_adapter

_LAZY = {"run_suite": "runner", "Report": "report", "PROFILES": "runner", "all_checks": "checks"}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        try:
            module = importlib.import_module(f".{_LAZY[name]}", __name__)
        except ModuleNotFoundError as exc:
            if exc.name != "hypothesis":
                raise
            raise ModuleNotFoundError(f"mmtp.conformance.{name} needs hypothesis: install mmtp[conformance] "
                                      "(pip install 'mmtp[conformance]')", name=exc.name) from exc
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = ["Adapter", "AdapterError", "BUILTINS", "CAPABILITIES", "NotSupported", "PROFILES", "Report", "all_checks", "load_adapter",
           "run_suite"]
