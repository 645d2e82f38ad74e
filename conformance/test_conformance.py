"""The conformance suite under pytest, for the implementation named by MMTP_IMPL.

    MMTP_IMPL=torch pytest --pyargs mmtp.conformance.test_conformance
    MMTP_IMPL=mypkg.port:make_adapter MMTP_PROFILE=thorough pytest --pyargs mmtp.conformance.test_conformance -rs

Environment: MMTP_IMPL (required: reference, torch, torch64, or package.module:factory),
MMTP_PROFILE (ci | thorough, default ci), MMTP_SEED (default 0), MMTP_XFAIL (a file of
check names expected to fail). Without MMTP_IMPL the run stops with a message: the suite
tests an implementation, and which one must be said.
"""

from __future__ import annotations

import os

import pytest

from mmtp.conformance.testing import pytest_tests

IMPL = os.environ.get("MMTP_IMPL", "").strip()
if not IMPL:
    pytest.exit("mmtp.conformance: set MMTP_IMPL to the implementation under test, e.g. MMTP_IMPL=torch, "
                "MMTP_IMPL=reference or MMTP_IMPL=package.module:factory", returncode=4)


def _profile() -> str:
    from mmtp.conformance.runner import PROFILES

    name = os.environ.get("MMTP_PROFILE", "ci").strip()
    if name not in PROFILES:
        raise ValueError(f"MMTP_PROFILE: expected one of {sorted(PROFILES)}, got {name!r}")
    return name


def _seed() -> int:
    text = os.environ.get("MMTP_SEED", "0").strip()
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"MMTP_SEED: expected an integer, got {text!r}") from None


def _xfail() -> list[str]:
    path = os.environ.get("MMTP_XFAIL")
    if not path:
        return []
    from mmtp.conformance.runner import read_id_list

    return read_id_list(path)


test_conformance = pytest_tests(IMPL, _profile(), seed=_seed(), xfail=_xfail())
