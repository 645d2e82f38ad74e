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
import re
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


@pytest.fixture(scope="session")
def samples(tmp_path_factory):
    """One valid sample of each file format (`entry_points.FORMATS`), made on first use."""
    from entry_points import Samples

    return Samples(tmp_path_factory.mktemp("samples"))


UNACTIONABLE = (r"need at least one array", r"range\(\) arg", r"(?<![A-Za-z])DecodeError|Error parsing message", r"index out of range",
                r"KeyError", r"has no attribute", r"NoneType", r"not subscriptable", r"unhashable", r"division by zero",
                r"object is not", r"values to unpack", r"IndexError", r"AttributeError", r"TypeError")
"""Phrases of messages a user cannot act on: an error with one of them is a defect wherever it comes from."""


def check_command_outcome(argv: list[str], status: int, stderr: str, entry: str | None = None) -> str:
    """The outcome rule for a command (`test_fuzz_cli.check_outcome`, for any command): exit status
    0, 1 or 2; never a traceback; a failure with status 2 is one line from argparse or from mmtp
    that names an argument (a value given, a flag, a file under a path given); no unactionable
    message. Returns the outcome recorded."""
    entry = entry or f"mmtp {' '.join(w for w in argv[:2] if not w.startswith('-') and '/' not in w)}"
    assert status in (0, 1, 2, 130), (argv, status, stderr)
    assert "Traceback" not in stderr, (argv, stderr)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    own = [ln for ln in lines if ln.startswith("mmtp ") and ": error: " in ln]  # the command's own errors
    bad = [p for p in UNACTIONABLE for ln in own if re.search(p, ln)]
    assert not bad, (argv, f"an unactionable message ({bad}): {own}")
    if status == 2:
        assert lines, (argv, "exit 2 without a message")
        last = lines[-1]
        argparse_error = "error:" in last and any(ln.startswith("usage:") for ln in lines)
        mmtp_error = last.startswith("mmtp ") and ": error: " in last
        assert argparse_error or mmtp_error, (argv, stderr)
        named = [a for a in argv if len(a) > 2 and a in last] + [f for f in argv if f.startswith("--") and f in last]
        named += [p for a in argv if os.sep in a for p in [os.path.basename(a.rstrip(os.sep))] if len(p) > 2 and p in last]
        assert named or "synthetic" in last or argparse_error and "argument" in last, (argv, last)
        outcome = "refused (argparse)" if argparse_error else "refused (mmtp)"
    else:
        outcome = f"exit {status}"
    record(entry, outcome)
    return outcome
