"""The runner: each check becomes a hypothesis test; the results become a report.

    from mmtp.conformance import run_suite
    report = run_suite("torch", profile="ci")        # or "pkg.module:factory", a factory, an adapter
    print(report.table()); report.write_json("conformance.json"); assert report.passed

Profiles (explicit hypothesis settings, no example database, a fixed seed):

    ci         few examples per check, on the small configuration: the whole suite in well under
               a minute on 2 cores
    thorough   many more examples, on the small configuration and on the paper's

A check ends as one of
    passed          every example held; the worst error of each compared quantity is recorded
    failed          a comparison exceeded its tolerance: the measured error, the tolerance,
                    the (shrunk) falsifying example and a reproduction command are recorded
    error           the implementation raised on a valid input (counts as a failure)
    not supported   the adapter lacks a capability the check needs (never counted as passed)
    skipped         listed in a skip list
    xfail / xpass   listed as an expected failure: failing is tolerated, passing is reported
                    (and fails the run: a stale xfail list must be cleaned)

The verdict fails on any failed, error or xpass.
"""

from __future__ import annotations

import fnmatch
import json
import math
import platform
import sys
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import hypothesis
import numpy as np
from hypothesis import HealthCheck, Phase, Verbosity, given, settings
from hypothesis.errors import UnsatisfiedAssumption

from mmtp.spec import Config, small_config

from .adapter import AdapterProtocol, NotSupported, load_adapter
from .checks import Check, Context, all_checks
from .compare import CheckFailure, Comparison, Worst, _fmt
from .tolerances import dtype_name, table as tolerance_table

REPORT_FORMAT = "mmtp-conformance-report/1"

CONFIGS = {"small": small_config, "paper": Config}


@dataclass(frozen=True)
class Profile:
    name: str
    examples: int  # per check, times the check's budget
    configs: tuple[str, ...]  # names in CONFIGS
    paper_factor: float = 1.0  # examples on the paper's configuration (slower), times this

    def settings(self, max_examples: int, shrink: bool = True) -> settings:
        phases = [Phase.explicit, Phase.reuse, Phase.generate] + ([Phase.shrink] if shrink else [])
        return settings(settings.get_profile(f"mmtp-conformance-{self.name}"), max_examples=max_examples,
                        phases=phases)


PROFILES = {
    "ci": Profile("ci", examples=40, configs=("small",)),
    "thorough": Profile("thorough", examples=500, configs=("small", "paper"), paper_factor=0.1),
}

for _profile in PROFILES.values():
    settings.register_profile(
        f"mmtp-conformance-{_profile.name}", max_examples=_profile.examples, deadline=None, database=None,
        derandomize=False, print_blob=False, report_multiple_bugs=False, verbosity=Verbosity.quiet,
        suppress_health_check=list(HealthCheck),
    )

STATUSES = ("passed", "failed", "error", "not supported", "skipped", "xfail", "xpass")
FAILING = ("failed", "error", "xpass")


@dataclass
class CheckResult:
    name: str
    doc: str
    status: str
    config: str
    examples: int = 0
    seconds: float = 0.0
    comparisons: list[Comparison] = field(default_factory=list)  # worst per quantity, or the failing example's
    message: str = ""
    falsifying_example: str | None = None
    reproduce: str | None = None

    @property
    def worst(self) -> Comparison | None:
        w = Worst()
        w.add(self.comparisons)
        return w.worst()

    def to_dict(self) -> dict:
        worst = self.worst
        return {
            "name": self.name, "doc": self.doc, "status": self.status, "config": self.config,
            "examples": self.examples, "seconds": round(self.seconds, 3), "message": self.message,
            "worst_fraction_of_tolerance": None if worst is None else _json(worst.ratio),
            "worst_quantity": None if worst is None else worst.quantity,
            "falsifying_example": self.falsifying_example, "reproduce": self.reproduce,
            "comparisons": [c.to_dict() for c in self.comparisons],
        }


def _json(v):
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    return v


@dataclass
class Report:
    implementation: str
    adapter_name: str
    version: str
    dtype: str
    capabilities: list[str]
    profile: str
    seed: int
    configs: dict[str, dict]
    results: list[CheckResult]
    seconds: float
    warnings: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not any(r.status in FAILING for r in self.results)

    @property
    def exit_code(self) -> int:
        return 0 if self.passed else 1

    def counts(self) -> dict[str, int]:
        return {s: sum(r.status == s for r in self.results) for s in STATUSES if any(r.status == s for r in self.results)}

    def failures(self) -> list[CheckResult]:
        return [r for r in self.results if r.status in FAILING]

    def failing_checks(self) -> set[str]:
        return {r.name for r in self.failures()}

    def result(self, name: str, config: str | None = None) -> CheckResult:
        for r in self.results:
            if r.name == name and (config is None or r.config == config):
                return r
        raise KeyError(name)

    def worst(self) -> tuple[float, str | None]:
        """The worst error as a fraction of its tolerance over every passed comparison, and where."""
        best, where = 0.0, None
        for r in self.results:
            if r.status != "passed":
                continue
            for c in r.comparisons:
                if math.isfinite(c.ratio) and c.ratio > best:
                    best, where = c.ratio, f"{r.name}: {c.quantity}"
        return best, where

    def to_dict(self) -> dict:
        worst, where = self.worst()
        return {
            "format": REPORT_FORMAT,
            "implementation": self.implementation, "adapter": self.adapter_name, "version": self.version,
            "dtype": self.dtype, "capabilities": self.capabilities,
            "profile": self.profile, "seed": self.seed, "configs": self.configs,
            "verdict": "passed" if self.passed else "failed", "exit_code": self.exit_code,
            "counts": self.counts(), "seconds": round(self.seconds, 3),
            "worst_fraction_of_tolerance": worst, "worst_at": where,
            "environment": {"python": sys.version.split()[0], "numpy": np.__version__,
                            "hypothesis": hypothesis.__version__, "platform": platform.platform()},
            "warnings": self.warnings,
            "tolerances": tolerance_table(),
            "checks": [r.to_dict() for r in self.results],
        }

    def write_json(self, path) -> None:
        with open(path, "w", encoding="utf-8") as f:
            json.dump(self.to_dict(), f, indent=2, allow_nan=False)
            f.write("\n")

    def table(self) -> str:
        multi = len(self.configs) > 1
        lines = [f"mmtp conformance: {self.adapter_name}  [{self.version}]",
                 f"impl {self.implementation}, profile {self.profile}, seed {self.seed}, "
                 f"config {', '.join(self.configs)}, dtype {self.dtype}", ""]
        head = (f"{'check':<34} {'status':<13} {'examples':>8}  {'worst quantity':<46} {'max abs':>9} {'max rel':>9} "
                f"{'atol':>8} {'rtol':>8} {'err/tol':>8} {'time':>6}")
        lines += [head, "-" * len(head)]
        for r in self.results:
            name = f"{r.name} [{r.config}]" if multi else r.name
            w = r.worst
            if w is None:
                cells = f"{'':<46} {'':>9} {'':>9} {'':>8} {'':>8} {'':>8}"
            else:
                q = w.quantity if len(w.quantity) <= 46 else w.quantity[:43] + "..."
                cells = (f"{q:<46} {_fmt(w.max_abs):>9} {_fmt(w.max_rel):>9} {_fmt(w.atol):>8} {_fmt(w.rtol):>8} "
                         f"{_fmt(w.ratio):>8}")
            status = r.status.upper() if r.status in FAILING else r.status
            lines.append(f"{name:<34} {status:<13} {r.examples:>8}  {cells} {r.seconds:>5.1f}s")
        counts = ", ".join(f"{n} {s}" for s, n in self.counts().items())
        worst, where = self.worst()
        lines += ["", f"{len(self.results)} checks: {counts}; worst passing error {worst:.2g} of its tolerance"
                  + (f" ({where})" if where else "") + f"; {self.seconds:.1f} s",
                  f"verdict: {'PASSED' if self.passed else 'FAILED'}"]
        for r in self.results:
            if r.status == "not supported":
                lines.append(f"  not supported: {r.name}: {r.message}")
        for warning in self.warnings:
            lines.append(f"  warning: {warning}")
        for r in self.failures():
            lines += ["", f"{r.status.upper()}: {r.name} [config {r.config}]: {r.doc}"]
            if r.message:
                lines.append(f"  {r.message}")
            for c in r.comparisons:
                if not c.passed:
                    lines.append(f"  {c.line()}")
            if r.falsifying_example:
                lines.append(f"  falsifying example: {r.falsifying_example}")
            if r.reproduce:
                lines.append(f"  reproduce: {r.reproduce}")
        return "\n".join(lines)


# ---- selection ---------------------------------------------------------------------------------

def _matches(pattern: str, name: str) -> bool:
    return name == pattern or name.split(".")[0] == pattern or fnmatch.fnmatchcase(name, pattern)


def select(patterns: Iterable[str] | None, checks: Sequence[Check] | None = None) -> list[Check]:
    """The checks matching any pattern (a name, a section, or a glob); all without patterns."""
    checks = list(all_checks() if checks is None else checks)
    if not patterns:
        return checks
    patterns = list(patterns)
    chosen = [c for c in checks if any(_matches(p, c.name) for p in patterns)]
    unknown = [p for p in patterns if not any(_matches(p, c.name) for c in checks)]
    if unknown:
        raise ValueError(f"no check matches {unknown}; checks are {[c.name for c in checks]}")
    return chosen


def read_id_list(path) -> list[str]:
    """A skip / xfail list: one check name or pattern a line; '#' starts a comment."""
    with open(path, encoding="utf-8") as f:
        return [line.split("#")[0].strip() for line in f if line.split("#")[0].strip()]


# ---- running one check -------------------------------------------------------------------------

class _Unsupported(Exception):
    pass


class CheckError(Exception):
    def __init__(self, original: BaseException, example: Any):
        self.original, self.example = original, example
        tb = traceback.extract_tb(original.__traceback__)
        where = f" ({tb[-1].filename}:{tb[-1].lineno})" if tb else ""
        super().__init__(f"{type(original).__name__}: {original}{where}")


def _example_repr(example: Any) -> str:
    text = repr(example)
    return text if len(text) <= 2000 else text[:2000] + "..."


def run_check(check: Check, ctx: Context, *, profile: Profile, seed: int = 0, shrink: bool = True,
              config_name: str = "small", reproduce: str | None = None) -> CheckResult:
    """Run one check as a hypothesis test and return its result."""
    result = CheckResult(check.name, check.doc, "passed", config_name)
    missing = [c for c in check.requires if not ctx.has(c)]
    if missing:
        result.status = "not supported"
        result.message = f"the adapter lacks {missing}"
        return result
    factor = profile.paper_factor if config_name == "paper" else 1.0
    n = max(1, round(profile.examples * check.budget * factor))
    worst = Worst()
    counter = {"examples": 0}

    def body(example):
        counter["examples"] += 1
        try:
            comparisons = check.body(ctx, example)
        except UnsatisfiedAssumption:
            raise
        except NotSupported as exc:
            raise _Unsupported(str(exc)) from exc
        except CheckFailure as exc:
            exc.example = example
            raise
        except Exception as exc:  # the implementation (or the check) raised on a valid input
            raise CheckError(exc, example) from exc
        if any(not c.passed for c in comparisons):
            failure = CheckFailure(comparisons)
            failure.example = example
            raise failure
        worst.add(comparisons)

    test = given(check.strategy(ctx))(body)
    for explicit in reversed(check.examples(ctx) if check.examples else []):
        test = hypothesis.example(explicit)(test)
    test = profile.settings(n, shrink)(test)
    test = hypothesis.seed(seed)(test)
    start = time.perf_counter()
    try:
        test()
        result.comparisons = list(worst.by_quantity.values())
    except _Unsupported as exc:
        result.status, result.message = "not supported", f"the adapter raised NotSupported({exc})"
    except CheckFailure as exc:
        result.status = "failed"
        result.comparisons = exc.comparisons
        result.falsifying_example = _example_repr(getattr(exc, "example", None))
        result.reproduce = reproduce
    except CheckError as exc:
        result.status, result.message = "error", str(exc)
        result.falsifying_example = _example_repr(exc.example)
        result.reproduce = reproduce
    except Exception as exc:  # hypothesis itself: flaky failures, unsatisfiable strategies
        result.status = "error"
        result.message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        result.reproduce = reproduce
    result.seconds = time.perf_counter() - start
    result.examples = counter["examples"]
    return result


# ---- running the suite -------------------------------------------------------------------------

def implementation_label(impl: Any) -> str:
    """How a report names `impl`: the string it was given, else a factory's or an adapter's class name."""
    return impl if isinstance(impl, str) else getattr(impl, "__qualname__", None) or type(impl).__name__


def reproduce_command(impl: Any, profile: str, seed: int, check: str, config_name: str, name_config: bool) -> str:
    """The command (for a named implementation) or the call (for a factory or an adapter) that
    runs `check` again as it ran."""
    if isinstance(impl, str):
        return (f"mmtp conform --impl {impl} --profile {profile} --seed {seed} --check {check}"
                + (f" --config {config_name}" if name_config else ""))
    return (f"run_suite({implementation_label(impl)}, profile={profile!r}, seed={seed}, checks=[{check!r}], "
            f"configs=[{config_name!r}])")


def _config(name_or_config) -> tuple[str, Config]:
    if isinstance(name_or_config, Config):
        return ("custom" if name_or_config not in (small_config(), Config()) else
                ("small" if name_or_config == small_config() else "paper")), name_or_config
    if name_or_config in CONFIGS:
        return name_or_config, CONFIGS[name_or_config]()
    raise ValueError(f"config: expected one of {sorted(CONFIGS)} or a Config, got {name_or_config!r}")


def run_suite(impl: Any, profile: str = "ci", *, seed: int = 0, checks: Iterable[str] | None = None,
              configs: Sequence[Any] | None = None, skip: Iterable[str] = (), xfail: Iterable[str] = (),
              shrink: bool = True, progress=None) -> Report:
    """Run the suite on `impl`: a built-in name ("reference", "torch", "torch64"), "package.module:factory",
    a factory `f(config) -> adapter`, or an adapter (for one configuration).

    `checks` selects by name, section or glob; `configs` overrides the profile's (names or
    Config objects); `skip` / `xfail` are lists of names or patterns; `progress(result)` is
    called after each check.
    """
    if profile not in PROFILES:
        raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {profile!r}")
    prof = PROFILES[profile]
    chosen = select(checks)
    skip, xfail = list(skip), list(xfail)
    warnings = [f"skip/xfail entry {p!r} matches no check" for p in skip + xfail
                if not any(_matches(p, c.name) for c in all_checks())]
    is_instance = isinstance(impl, AdapterProtocol) and not isinstance(impl, type)
    if is_instance and configs is None and isinstance(getattr(impl, "config", None), Config):
        configs = [impl.config]  # an adapter built for one configuration runs on that one
    config_list = [_config(c) for c in (configs if configs is not None else prof.configs)]
    if not config_list:
        raise ValueError("configs: expected at least one configuration, got none")
    if is_instance and len(config_list) > 1:
        raise ValueError("an adapter instance serves one configuration; pass its factory to run on several")
    impl_label = implementation_label(impl)
    start = time.perf_counter()
    results: list[CheckResult] = []
    adapter = None
    for index, (config_name, config) in enumerate(config_list):
        adapter = load_adapter(impl, config)
        ctx = Context(adapter, config)
        for check in chosen:
            if not check.uses_model and index > 0:
                continue  # loss and metrics do not depend on the configuration: run once
            if any(_matches(p, check.name) for p in skip):
                results.append(CheckResult(check.name, check.doc, "skipped", config_name, message="in the skip list"))
                continue
            repro = reproduce_command(impl, profile, seed, check.name, config_name,
                                      name_config=configs is not None or len(config_list) > 1)
            r = run_check(check, ctx, profile=prof, seed=seed, shrink=shrink, config_name=config_name,
                          reproduce=repro)
            if any(_matches(p, check.name) for p in xfail):
                if r.status in ("failed", "error"):
                    r.message = (r.message + "; " if r.message else "") + f"expected to fail ({r.status})"
                    r.status = "xfail"
                elif r.status == "passed":
                    r.status, r.message = "xpass", "listed as an expected failure but passed: remove it from the list"
            results.append(r)
            if progress is not None:
                progress(r)
    return Report(
        implementation=str(impl_label), adapter_name=str(getattr(adapter, "name", impl_label)),
        version=str(getattr(adapter, "version", "unknown")), dtype=dtype_name(adapter.dtype),
        capabilities=sorted(adapter.capabilities), profile=profile, seed=seed,
        configs={name: cfg.to_dict() for name, cfg in config_list}, results=results,
        seconds=time.perf_counter() - start, warnings=warnings,
    )


__all__ = ["CONFIGS", "CheckResult", "PROFILES", "Profile", "REPORT_FORMAT", "Report", "implementation_label",
           "read_id_list", "reproduce_command", "run_check", "run_suite", "select"]
