"""The project's own fuzzing (issue 11): shared profile, outcome rule and outcome counts.

Every probe ends in one of two outcomes, and anything else fails the test:

    result   a correct result (checked against the reference, or an invariant of the entry point)
    refused  the documented error type (ValueError; FileNotFoundError for a missing path) with a
             message naming the argument or file

Profiles (hypothesis settings, chosen by MMTP_FUZZ):
    unset / "short"  the default test run: a few examples per test, derandomized (CI sees the
                     same inputs every run), the whole folder well under a minute
    "long"           MMTP_FUZZ_EXAMPLES examples per test (default: each test's own long
                     count, times MMTP_FUZZ_SCALE), random seeds
With MMTP_FUZZ_REPORT=path, the counts of outcomes by (entry point, outcome) are written there
as JSON at the end of the session (docs/robustness.md reports a long run's).
"""

from __future__ import annotations

import json
import os
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests/: poison, independent

LONG = os.environ.get("MMTP_FUZZ", "short") == "long"
LONG_EXAMPLES = int(os.environ.get("MMTP_FUZZ_EXAMPLES", "0")) or None  # None: each test's own long count
LONG_SCALE = float(os.environ.get("MMTP_FUZZ_SCALE", "1"))  # multiplies each test's own long count
_SUPPRESS = [HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.function_scoped_fixture,
             HealthCheck.filter_too_much]
settings.register_profile("fuzz-short", max_examples=12, deadline=None, derandomize=True, database=None,
                          suppress_health_check=_SUPPRESS, print_blob=True)
settings.register_profile("fuzz-long", max_examples=LONG_EXAMPLES or 3000, deadline=None, database=None,
                          suppress_health_check=_SUPPRESS, print_blob=True)
PROFILE = "fuzz-long" if LONG else "fuzz-short"

OUTCOMES: Counter = Counter()
_START = time.time()


def examples(short: int, long: int = 3000):
    """Hypothesis settings for one test: `short` examples by default; in the long profile
    MMTP_FUZZ_EXAMPLES if set, else `long`."""
    if LONG:
        count = LONG_EXAMPLES or max(1, round(long * LONG_SCALE))
        return settings(settings.get_profile("fuzz-long"), max_examples=count)
    return settings(settings.get_profile("fuzz-short"), max_examples=short)


def record(entry: str, outcome: str, detail: str = "") -> None:
    OUTCOMES[(entry, outcome, detail)] += 1


def probe(entry: str, call, names, *, errors=(ValueError,)):
    """Run `call()`; a documented error must name one of `names` (substrings). Returns
    (True, result) or (False, the error)."""
    try:
        result = call()
    except errors as exc:
        message = str(exc)
        assert any(n in message for n in names), f"{entry}: the error does not name any of {names}: {message}"
        assert "\n" not in message.strip() or len(message) < 2000, f"{entry}: a multi-line error: {message}"
        record(entry, "refused")
        return False, exc
    record(entry, "result")
    return True, result


def pytest_sessionfinish(session, exitstatus):
    path = os.environ.get("MMTP_FUZZ_REPORT")
    if not path or not OUTCOMES:
        return
    rows = [{"entry": e, "outcome": o, "detail": d, "count": n} for (e, o, d), n in sorted(OUTCOMES.items())]
    Path(path).write_text(json.dumps({"profile": PROFILE, "seconds": round(time.time() - _START, 1),
                                      "examples_per_test": (LONG_EXAMPLES or f"per test x {LONG_SCALE:g}")
                                      if LONG else "short",
                                      "exit_status": int(exitstatus), "probes": sum(OUTCOMES.values()),
                                      "outcomes": rows}, indent=1))


@pytest.fixture()
def scratch(tmp_path_factory):
    """A fresh folder per example (hypothesis reuses a test's tmp_path across examples)."""
    counter = {"n": 0}

    def make() -> Path:
        counter["n"] += 1
        return tmp_path_factory.mktemp(f"probe{counter['n']}")
    return make
