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
import shlex
import time
import traceback
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import hypothesis
from hypothesis import HealthCheck, Phase, Verbosity, given, settings
from hypothesis.errors import UnsatisfiedAssumption

from mmtp.spec import NAMED_CONFIGS, Config

from .adapter import AdapterProtocol, NotSupported, load_adapter
from .checks import Check, Context, all_checks
from .compare import CheckFailure, Worst
from .process.errors import PortFailure
from .report import FAILING, REPORT_FORMAT, STATUSES, CheckResult, Report
from .strategies import DRAWN
from .tolerances import dtype_name


@dataclass(frozen=True)
class Profile:
    name: str
    examples: int  # per check, times the check's budget
    configs: tuple[str, ...]  # names in the contract's NAMED_CONFIGS
    paper_factor: float = 1.0  # examples on the paper's configuration (slower), times this

    def settings(self, max_examples: int, shrink: bool = True) -> settings:
        phases = [Phase.explicit, Phase.reuse, Phase.generate] + ([Phase.shrink] if shrink else [])
        return settings(settings.get_profile(f"mmtp-conformance-{self.name}"), max_examples=max_examples,
                        phases=phases)


PROFILES = {
    "ci": Profile("ci", examples=30, configs=("small",)),
    "thorough": Profile("thorough", examples=500, configs=("small", "paper"), paper_factor=0.1),
}

for _profile in PROFILES.values():
    settings.register_profile(
        f"mmtp-conformance-{_profile.name}", max_examples=_profile.examples, deadline=None, database=None,
        derandomize=False, print_blob=False, report_multiple_bugs=False, verbosity=Verbosity.quiet,
        suppress_health_check=list(HealthCheck),
    )


def _given(strategy, body):
    """`given(strategy)(body)`, also when the suite runs inside a hypothesis test (a user's property
    test calling `run_suite`): hypothesis refuses a nested @given by the *default* settings' health
    checks at decoration time, so the check's own suppressions are made the default while it is built."""
    try:
        from hypothesis._settings import local_settings  # not public; without it, nesting is refused as before
    except ImportError:
        return given(strategy)(body)
    with local_settings(settings(settings.default, suppress_health_check=list(HealthCheck))):
        return given(strategy)(body)


# ---- selection ---------------------------------------------------------------------------------

def matches(pattern: str, name: str) -> bool:
    """Whether `pattern` (a check's name, a section, i.e. a module of `checks`, or a glob) selects `name`."""
    return name == pattern or name.split(".")[0] == pattern or fnmatch.fnmatchcase(name, pattern)


def select(patterns: Iterable[str] | None, checks: Sequence[Check] | None = None) -> list[Check]:
    """The checks matching any pattern (a name, a section, or a glob); all without patterns."""
    checks = list(all_checks() if checks is None else checks)
    if not patterns:
        return checks
    patterns = list(patterns)
    chosen = [c for c in checks if any(matches(p, c.name) for p in patterns)]
    unknown = [p for p in patterns if not any(matches(p, c.name) for c in checks)]
    if unknown:
        raise ValueError(f"no check matches {unknown}; checks are {[c.name for c in checks]}")
    return chosen


def unmatched(patterns: Iterable[str]) -> list[str]:
    """The entries of a skip / xfail list that match no check (stale entries: warned about)."""
    return [p for p in patterns if not any(matches(p, c.name) for c in all_checks())]


def read_id_list(path) -> list[str]:
    """A skip / xfail list: one check name or pattern a line; '#' starts a comment.

    A missing file is FileNotFoundError; a folder, an unreadable or a binary file is a
    ValueError naming it."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except FileNotFoundError:
        raise
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"id list {str(path)!r}: cannot be read as a text file of check ids "
                         f"({type(exc).__name__}: {exc})") from None
    return [line.split("#")[0].strip() for line in lines if line.split("#")[0].strip()]


# ---- running one check -------------------------------------------------------------------------

class _Unsupported(Exception):
    pass


class _PortAbort(BaseException):
    """A port broke the process protocol (`process.errors.PortFailure`): the check ends at once,
    unshrunk (hypothesis lets a BaseException through), since every further example would
    wait for the same timeout or a restart."""

    def __init__(self, failure: PortFailure, example: Any):
        super().__init__(str(failure))
        self.failure, self.example = failure, example


class CheckError(Exception):
    def __init__(self, original: BaseException, example: Any):
        self.original, self.example = original, example
        tb = traceback.extract_tb(original.__traceback__)
        where = f" ({tb[-1].filename}:{tb[-1].lineno})" if tb else ""
        super().__init__(f"{type(original).__name__}: {original}{where}")


def _is_hypothesis_control(exc: BaseException) -> bool:
    """hypothesis' own control flow (StopTest and the like), which must pass through a test body."""
    return type(exc).__module__.startswith("hypothesis.")


def _example_repr(example: Any) -> str:
    text = repr(example)
    return text if len(text) <= 2000 else text[:2000] + "..."


def run_check(check: Check, ctx: Context, *, profile: Profile, seed: int = 0, shrink: bool = True,
              config_name: str = "small", reproduce: str | None = None) -> CheckResult:
    """Run one check as a hypothesis test and return its result."""
    result = CheckResult(check.name, check.doc, "passed", config_name, requires=tuple(check.requires))
    missing = [c for c in check.requires if not ctx.has(c)]
    if missing:
        result.status = "not supported"
        result.message = f"the adapter lacks {missing}"
        return result
    factor = profile.paper_factor if config_name == "paper" else 1.0
    n = max(1, round(profile.examples * check.budget * factor))
    worst = Worst()
    counter = {"examples": 0}
    explicit_ids: set[int] = set()

    def body(example):
        counter["examples"] += 1
        try:
            with DRAWN.phase_of("constructed" if id(example) in explicit_ids else "drawn"):
                comparisons = check.body(ctx, example)
        except UnsatisfiedAssumption:
            raise
        except NotSupported as exc:
            raise _Unsupported(str(exc)) from exc
        except CheckFailure as exc:
            exc.example = example
            raise
        except PortFailure as exc:
            raise _PortAbort(exc, example) from exc
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: B036  the implementation (or the check) raised on a valid input:
            if _is_hypothesis_control(exc):  # SystemExit(0), GeneratorExit or any BaseException is a failure,
                raise  # never a way out of the run that exits 0
            raise CheckError(exc, example) from exc
        if any(not c.passed for c in comparisons):
            failure = CheckFailure(comparisons)
            failure.example = example
            raise failure
        worst.add(comparisons)

    start = time.perf_counter()
    try:
        test = _given(check.strategy(ctx), body)  # inside the try: a check that cannot build its inputs is an error
        explicit = check.examples(ctx) if check.examples else []
        explicit_ids.update(id(e) for e in explicit)
        for one in reversed(explicit):
            test = hypothesis.example(one)(test)
        test = profile.settings(n, shrink)(test)
        test = hypothesis.seed(seed)(test)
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
    except _PortAbort as exc:
        result.status, result.message = "error", f"{exc.failure.label}: {exc.failure}"
        result.falsifying_example = _example_repr(exc.example)
        result.reproduce = reproduce
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # noqa: B036  hypothesis itself (flaky failures, unsatisfiable strategies), or
        result.status = "error"  # a BaseException raised while building the check's strategy or examples
        result.message = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        result.reproduce = reproduce
    result.seconds = time.perf_counter() - start
    result.examples = counter["examples"]
    return result


# ---- running the suite -------------------------------------------------------------------------

def implementation_label(impl: Any) -> str:
    """How a report names `impl`: the string it was given, else a factory's or an adapter's class name."""
    return impl if isinstance(impl, str) else getattr(impl, "__qualname__", None) or type(impl).__name__


def reproduce_command(impl: Any, profile: str, seed: int, check: str, config_name: str, name_config: bool,
                      isolate: bool = False, timeout: float | None = None, start_timeout: float | None = None) -> str:
    """The command (for a named implementation) or the call (for a factory or an adapter) that
    runs `check` again as it ran."""
    if isinstance(impl, str):
        return (f"mmtp conform --impl {shlex.quote(impl)} --profile {profile} --seed {seed} --check {check}"
                + (f" --config {config_name}" if name_config else "") + (" --isolate" if isolate else "")
                + (f" --timeout {timeout:g}" if timeout is not None else "")
                + (f" --start-timeout {start_timeout:g}" if start_timeout is not None else ""))
    return (f"run_suite({implementation_label(impl)}, profile={profile!r}, seed={seed}, checks=[{check!r}], "
            f"configs=[{config_name!r}])")


def _config(name_or_config) -> tuple[str, Config]:
    """(the name a report gives it, the Config): a named configuration keeps its name, others are "custom"."""
    if isinstance(name_or_config, Config):
        names = [name for name in NAMED_CONFIGS if Config.named(name) == name_or_config]
        return (names[0] if names else "custom"), name_or_config
    if isinstance(name_or_config, str) and name_or_config in NAMED_CONFIGS:
        return name_or_config, Config.named(name_or_config)
    raise ValueError(f"config: expected one of {', '.join(NAMED_CONFIGS)} or a Config, got {name_or_config!r}")


def profile_named(name: str) -> Profile:
    """The profile called `name`, or a ValueError naming the known ones."""
    if name not in PROFILES:
        raise ValueError(f"profile: expected one of {sorted(PROFILES)}, got {name!r}")
    return PROFILES[name]


def configurations(profile: str, configs: Sequence[Any] | None = None) -> list[tuple[str, Config]]:
    """(name, Config) pairs to run on: `configs` (names or Config objects), else the profile's."""
    config_list = [_config(c) for c in (configs if configs is not None else profile_named(profile).configs)]
    if not config_list:
        raise ValueError("configs: expected at least one configuration, got none")
    return config_list


def plan(checks: Iterable[str] | None, config_list: Sequence[tuple[str, Config]]) -> list[tuple[Check, str, Config]]:
    """Every (check, config name, config) to run, in order: checks of the model on every
    configuration, the loss and metrics (which depend on none) on the first only."""
    chosen = select(checks)
    return [(check, name, config) for index, (name, config) in enumerate(config_list) for check in chosen
            if check.uses_model or index == 0]


def apply_xfail(result: CheckResult, xfail: Iterable[str]) -> CheckResult:
    """A result of a check listed as an expected failure: failed / error become xfail, passed becomes xpass."""
    if not any(matches(p, result.name) for p in xfail):
        return result
    if result.status in ("failed", "error"):
        result.message = (result.message + "; " if result.message else "") + f"expected to fail ({result.status})"
        result.status = "xfail"
    elif result.status == "passed":
        result.status, result.message = "xpass", "listed as an expected failure but passed: remove it from the list"
    return result


def run_suite(impl: Any, profile: str = "ci", *, seed: int = 0, checks: Iterable[str] | None = None,
              configs: Sequence[Any] | None = None, skip: Iterable[str] = (), xfail: Iterable[str] = (),
              shrink: bool = True, progress=None, blas_threads: int | None = 1, isolate: bool = False,
              timeout: float | None = None, start_timeout: float | None = None,
              require: Iterable[str] = ()) -> Report:
    """Run the suite on `impl`: a built-in name ("reference", "torch", "torch64"), "package.module:factory",
    "exec:COMMAND" (a port in a child process, docs/protocol.md), a factory `f(config) -> adapter`,
    or an adapter (for one configuration).

    `isolate` runs a named in-process adapter in a child process behind the same protocol;
    `timeout` bounds every request to a port in a child process, `start_timeout` its hello
    (seconds; defaults `process.DEFAULT_TIMEOUT`, `process.DEFAULT_START_TIMEOUT`). A port that breaks the protocol fails the check it was in (an
    error naming the kind: timeout, exited, malformed, bad reply, abandoned) and is restarted
    for the next one.

    `checks` selects by name, section or glob; `configs` overrides the profile's (names or
    Config objects); `skip` / `xfail` are lists of names or patterns; `progress(result)` is
    called after each check. `blas_threads` limits the BLAS / OpenMP thread pools for the run
    (`threadpoolctl.threadpool_limits`; default 1 per process: on a shared machine the
    reference ran ~10x slower with the default pools while another process held a core);
    None leaves them as they are. The report records the limit and the pools' sizes.
    `require`: capabilities (`mmtp.conformance.adapter.CAPABILITIES`) the implementation must
    have; a run lacking one, or in which a check needing only required ones was not supported,
    does not pass (nor does a run in which no check passed: nothing was checked).
    """
    from .adapter import CAPABILITIES

    require = list(require)
    unknown = [c for c in require if c not in CAPABILITIES]
    if unknown:
        raise ValueError(f"require: unknown capabilities {unknown}; expected some of {sorted(CAPABILITIES)}")
    if blas_threads is not None and (isinstance(blas_threads, bool) or not isinstance(blas_threads, int)
                                     or blas_threads < 1):
        raise ValueError(f"blas_threads: expected an int >= 1 or None, got {blas_threads!r}")
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=blas_threads):
        report = _run_suite(impl, profile, seed=seed, checks=checks, configs=configs, skip=skip, xfail=xfail,
                            shrink=shrink, progress=progress, blas_threads=blas_threads, isolate=isolate,
                            timeout=timeout, start_timeout=start_timeout)
    report.required = require
    return report


def _factory(impl, **load_options):
    """config -> adapter for `impl` (a name, "module:factory" or a factory): what a check run at
    another configuration builds its adapter with (isolated and bounded as the run's own)."""
    return lambda config: load_adapter(impl, config, **load_options)


def _thread_pools() -> list[dict]:
    from threadpoolctl import threadpool_info

    return [{"api": i.get("internal_api"), "library": i.get("prefix"), "num_threads": i.get("num_threads")}
            for i in threadpool_info()]


def _port_warnings(adapters) -> list[str]:
    """What the ports in child processes went through: restarts, abandonment."""
    out = []
    for adapter in adapters:
        failures = getattr(adapter, "failures", None)
        if failures:
            kinds = sorted({f.kind for f in failures})
            out.append(f"the port {getattr(adapter, 'label', adapter.name)!r} failed {len(failures)} times "
                       f"({', '.join(kinds)}) and was restarted {getattr(adapter, 'restarts', 0)} times"
                       + ("; it was abandoned" if getattr(adapter, "_abandoned", None) else ""))
    return out


def _run_suite(impl, profile, *, seed, checks, configs, skip, xfail, shrink, progress, blas_threads, isolate=False,
               timeout=None, start_timeout=None) -> Report:
    prof = profile_named(profile)
    skip, xfail = list(skip), list(xfail)
    warnings = [f"skip/xfail entry {p!r} matches no check" for p in unmatched(skip + xfail)]
    is_instance = isinstance(impl, AdapterProtocol) and not isinstance(impl, type)
    if is_instance and configs is None and isinstance(getattr(impl, "config", None), Config):
        configs = [impl.config]  # an adapter built for one configuration runs on that one
    config_list = configurations(profile, configs)
    if is_instance and len(config_list) > 1:
        raise ValueError("an adapter instance serves one configuration; pass its factory to run on several")
    cases = plan(checks, config_list)
    name_config = configs is not None or len(config_list) > 1
    impl_label = implementation_label(impl)
    start = time.perf_counter()
    DRAWN.reset()  # what the strategies draw in this run (the report's `drawn`)
    results: list[CheckResult] = []
    contexts: dict[str, Context] = {}
    adapter = None
    try:
        for check, config_name, config in cases:
            if config_name not in contexts:
                adapter = load_adapter(impl, config, isolate=isolate, timeout=timeout, start_timeout=start_timeout)
                contexts[config_name] = Context(adapter, config, factory=None if is_instance else _factory(
                    impl, isolate=isolate, timeout=timeout, start_timeout=start_timeout))
            if any(matches(p, check.name) for p in skip):
                results.append(CheckResult(check.name, check.doc, "skipped", config_name, message="in the skip list",
                                           requires=tuple(check.requires)))
                continue
            repro = reproduce_command(impl, profile, seed, check.name, config_name, name_config=name_config,
                                      isolate=isolate, timeout=timeout, start_timeout=start_timeout)
            r = run_check(check, contexts[config_name], profile=prof, seed=seed, shrink=shrink,
                          config_name=config_name, reproduce=repro)
            results.append(apply_xfail(r, xfail))
            if progress is not None:
                progress(r)
        if adapter is None:  # every check skipped: still name the implementation
            adapter = load_adapter(impl, config_list[0][1], isolate=isolate, timeout=timeout,
                                   start_timeout=start_timeout)
            contexts[""] = Context(adapter, config_list[0][1])
    finally:
        if not is_instance:  # the runner built these adapters: it shuts their ports down
            for ctx in contexts.values():
                ctx.close()
    warnings += _port_warnings(ctx.adapter for ctx in contexts.values())
    return Report(
        implementation=str(impl_label), adapter_name=str(getattr(adapter, "name", impl_label)),
        version=str(getattr(adapter, "version", "unknown")), dtype=dtype_name(adapter.dtype),
        capabilities=sorted(adapter.capabilities), profile=profile, seed=seed,
        configs={name: cfg.to_dict() for name, cfg in config_list}, results=results,
        seconds=time.perf_counter() - start, warnings=warnings, planned=len(cases),
        threads={"blas_limit": blas_threads, "pools": _thread_pools()}, drawn=DRAWN.snapshot(),
    )


__all__ = ["CheckResult", "FAILING", "PROFILES", "Profile", "REPORT_FORMAT", "Report", "STATUSES",
           "apply_xfail", "configurations", "implementation_label", "matches", "plan", "profile_named", "read_id_list",
           "reproduce_command", "run_check", "run_suite", "select", "unmatched"]
