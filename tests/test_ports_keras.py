"""The Keras 3 port's tests (tests/ports_keras_checks.py), run in a child interpreter.

Importing JAX starts its thread pools and registers a fork hook that warns (rightly) that a
later `os.fork()` may deadlock; the scene pipeline's tests fork worker processes. So JAX is
never imported into the main pytest process: this test runs the Keras checks under their
own pytest and reports their outcome (and their output, on failure)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # the Keras port in its own process: XLA compiles for minutes

HERE = Path(__file__).resolve().parent


@pytest.mark.skipif(importlib.util.find_spec("keras") is None or importlib.util.find_spec("jax") is None,
                    reason="the `ports` extra (keras, jax) is not installed")
def test_keras_port_checks_pass_in_their_own_process():
    env = {**os.environ, "KERAS_BACKEND": "jax"}
    result = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-rA",
                             str(HERE / "ports_keras_checks.py")], cwd=HERE.parent, env=env,
                            capture_output=True, text=True, timeout=900)
    summary = [line for line in result.stdout.splitlines() if line.startswith(("PASSED", "FAILED", "ERROR"))]
    assert result.returncode == 0, result.stdout[-6000:] + result.stderr[-2000:]
    assert len([s for s in summary if s.startswith("PASSED")]) >= 9, summary  # every check ran, none skipped
