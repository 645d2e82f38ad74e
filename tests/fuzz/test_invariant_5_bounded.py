"""Invariant 5: everything that runs user code is bounded.

Each call into user code has a time limit and a clear failure, and the run goes on to a
verdict. What runs user code is enumerated, not listed: the commands whose arguments name user
code (`mmtp.spec.flags.IMPLEMENTATION`, `FACTORY`), walked from the parser; every method the
suite calls on an adapter (`mmtp.conformance.adapter.CALLS`, the protocol's, which are the process
protocol's requests); the callables of a dataset reader (`mmtp.scenes.reader.Reader`).

    test_every_command_that_runs_user_code_has_a_limit      its --timeout / --item-timeout
    test_the_suite_calls_an_adapter_only_through_CALLS      the suite's calls, and the protocol's
    test_a_hanging_adapter_call_fails_its_check_and_the_run_goes_on     mmtp conform, any call
    test_a_hanging_adapter_call_fails_its_vectors_and_the_check_goes_on mmtp vectors check
    test_a_hanging_map_factory_fails_its_item_and_the_run_goes_on       --av1-map: import, build, city
    test_a_hanging_reader_fails_its_item_and_the_run_goes_on            a user's Reader: load, options
    test_a_deadline_restores_the_alarm_it_found             mmtp.spec.bounds.deadline itself

Limits are short (fractions of a second) so that the default run stays fast; a hang sleeps far
longer than any of them, so a run that returns at all was bounded.
"""

from __future__ import annotations

import ast
import dataclasses
import signal
import os
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from conftest import LONG, examples, record
from entry_points import commands
from hypothesis import given
from hypothesis import strategies as st

from mmtp.cli import main
from mmtp.conformance.adapter import CALLS
from mmtp.conformance.adapters.reference import ReferenceAdapter
from mmtp.conformance.checks import all_checks
from mmtp.conformance.process.messages import REQUESTS
from mmtp.spec.bounds import TimeLimitExceeded, available, deadline
from mmtp.spec.flags import FACTORY, IMPLEMENTATION, OPTIONAL_SECONDS, SECONDS

HANG_S = 30.0  # a hang: far longer than any limit below
CALL_LIMIT_S = 0.5  # --timeout: the reference's calls on the small configuration take milliseconds
VECTOR_CALL_LIMIT_S = 0.2  # ... where a vector set's every case waits for it
ITEM_LIMIT_S = 1.0  # --item-timeout: encoding one small synthetic item takes 0.1 s
ROOT = Path(__file__).resolve().parents[2]


def _user_code_commands():
    return [c for c in commands() if any(a.kind is IMPLEMENTATION or a.kind is FACTORY for a in c.arguments)]


def test_every_command_that_runs_user_code_has_a_limit():
    """Every command with an argument naming user code (an adapter, a map factory) has a limit
    in seconds (a declared kind), whose help says what it bounds."""
    found = _user_code_commands()
    assert {c.name for c in found} >= {"conform", "vectors check", "scenes encode", "scenes inspect"}
    for command in found:
        limits = [a for a in command.arguments if a.kind is SECONDS or a.kind is OPTIONAL_SECONDS]
        assert limits, f"mmtp {command.name}: runs user code without a limit in seconds"
        helps = " ".join(a.action.help or "" for a in limits)
        assert "default" in helps and ("call" in helps or "item" in helps), (command.name, helps)


def _methods_called_on_adapters(folder: Path) -> set[str]:
    """Every `<...>adapter.NAME(...)` call in the suite's source."""
    names = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and isinstance(node.func.value, (ast.Attribute, ast.Name))
                    and (getattr(node.func.value, "attr", None) or getattr(node.func.value, "id", "")).endswith("adapter")):
                names.add(node.func.attr)
    return names


def test_the_suite_calls_an_adapter_only_through_CALLS():
    """CALLS is the protocol's methods, which are the process protocol's requests (but its hello
    and shutdown); the suite calls no other method of an adapter (`close` is no user computation:
    the runner's own, called after the verdict); `Context.call` reaches capabilities by name, and
    every capability that is a method is in CALLS."""
    assert set(CALLS) == set(REQUESTS) - {"hello", "shutdown"}
    called = _methods_called_on_adapters(ROOT / "conformance")
    assert called and called <= set(CALLS), sorted(called - set(CALLS))
    assert {c for c in REQUESTS.values() if c} <= set(CALLS)


def _calls_of(check) -> set[str]:
    """The adapter methods a check calls: its capabilities that are methods (Argoverse 2's metrics
    are a convention of `metrics`), and `load_weights` for a check of the model."""
    calls = {c for c in check.requires if c in CALLS} | ({"metrics"} if "metrics_argoverse2" in check.requires else set())
    return calls | ({"load_weights"} if check.uses_model else set())


HANGING_PORTS = '''
import time
from mmtp.conformance.adapters.reference import ReferenceAdapter

def hanging(method, capability):
    class Hanging(ReferenceAdapter):
        capabilities = ReferenceAdapter.capabilities | ({{capability}} if capability else set())

    def hang(self, *args, **kwargs):
        time.sleep({hang})
        raise AssertionError("a hang that was not bounded")
    setattr(Hanging, method, hang)
    Hanging.__qualname__ = f"Hanging[{{method}}]"
    return Hanging
'''


@pytest.fixture(scope="module")
def hanging_ports(tmp_path_factory):
    """A module with `make_<method>` for every method of CALLS: the reference adapter whose
    `method` sleeps far past any limit (declaring its capability, should the reference not)."""
    from mmtp.conformance.adapter import CAPABILITIES

    folder = tmp_path_factory.mktemp("ports")
    text = HANGING_PORTS.format(hang=HANG_S) + "".join(
        f"make_{m} = hanging({m!r}, {m if m in CAPABILITIES else None!r})\n" for m in CALLS)
    (folder / "hanging_ports.py").write_text(text)
    sys.path.insert(0, str(folder))
    before = os.environ.get("PYTHONPATH")  # --isolate's child process imports the module too
    os.environ["PYTHONPATH"] = os.pathsep.join([str(folder)] + ([before] if before else []))
    yield "hanging_ports"
    if before is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = before
    sys.path.remove(str(folder))
    sys.modules.pop("hanging_ports", None)


@examples(short=3, long=60)
@given(data=st.data())
def test_a_hanging_adapter_call_fails_its_check_and_the_run_goes_on(hanging_ports, capsys, data):
    """Any call of CALLS hangs: a check that makes it errors, one line naming the call and
    --timeout; a check that does not make it runs to its own verdict; the run ends FAILED."""
    method = data.draw(st.sampled_from(CALLS), label="hanging call")
    checks = all_checks()
    supported = ReferenceAdapter.capabilities | {method}  # what the hanging port declares
    hanging = data.draw(st.sampled_from([c.name for c in checks if method in _calls_of(c)
                                         and set(c.requires) <= supported]), label="check")
    # the other check calls nothing that reaches the hanging method: not it, and not a method the
    # reference adapter computes through it (its loss_gradients differentiates its own loss)
    other = data.draw(st.sampled_from([c.name for c in checks if not any(m.startswith(method) for m in _calls_of(c))
                                       and not c.uses_model and set(c.requires) <= ReferenceAdapter.capabilities]),
                      label="other check")
    isolate = data.draw(st.booleans(), label="--isolate") if LONG else False
    argv = ["conform", "--impl", f"{hanging_ports}:make_{method}", "--check", hanging, "--check", other,
            "--timeout", str(CALL_LIMIT_S), "--quiet", "--no-shrink"] + (["--isolate"] if isolate else [])
    capsys.readouterr()
    start = time.monotonic()
    code = main(argv)
    seconds = time.monotonic() - start
    out = capsys.readouterr().out
    record("mmtp conform (a hanging adapter)", f"exit {code}", method + (" isolated" if isolate else ""))
    assert seconds < HANG_S, (argv, f"the run waited {seconds:.0f} s: the call was not bounded")
    assert code == 1 and "verdict: FAILED" in out, out
    rows = {line.split()[0]: line for line in out.splitlines() if line[:1].isalpha() and len(line.split()) > 1}
    assert rows[hanging].split()[1] == "ERROR" and rows[other].split()[1] == "passed", out
    why = [line for line in out.splitlines() if "did not finish within" in line or "did not reply" in line]
    assert why, out
    if not isolate:
        assert f"{method}() did not finish within {CALL_LIMIT_S:g} s (--timeout sets the limit" in why[0], why


@examples(short=1, long=40)
@given(data=st.data())
def test_a_hanging_adapter_call_fails_its_vectors_and_the_check_goes_on(samples, hanging_ports, capsys, data):
    """`mmtp vectors check` with a hanging call (of those a vector set's cases make): the cases
    that need it fail naming it and --timeout, the others are checked, the verdict is FAILED."""
    method = data.draw(st.sampled_from(["forward", "loss", "metrics", "load_weights"]), label="hanging call")
    capsys.readouterr()
    start = time.monotonic()
    code = main(["vectors", "check", str(samples.path("vector set")), "--impl", f"{hanging_ports}:make_{method}",
                 "--timeout", str(VECTOR_CALL_LIMIT_S)])
    seconds = time.monotonic() - start
    out = capsys.readouterr().out
    record("mmtp vectors check (a hanging adapter)", f"exit {code}", method)
    assert seconds < HANG_S, f"waited {seconds:.0f} s"
    assert code == 1 and f"{method}() did not finish within {VECTOR_CALL_LIMIT_S:g} s (--timeout sets the limit" in out, out
    if method in ("loss", "metrics"):  # the outputs of the other calls were checked
        assert "passed" in out, out


MAP = """
import time
if {at_import}:
    time.sleep({hang})

def factory():
    if {at_build}:
        time.sleep({hang})
    def lanes(city):
        time.sleep({hang})
    return lanes
"""


def _sources(folder: Path) -> Path:
    """An Argoverse 1 CSV (needs the map) and an Argoverse 2 scenario (does not)."""
    from mmtp.scenes.synthetic import generate_scene
    from mmtp.scenes.writers import write_argoverse1_csv, write_av2_scenario

    src = folder / "src"
    write_argoverse1_csv(generate_scene(1, 50, 20), src / "av1.csv")
    write_av2_scenario(generate_scene(2, 60, 20), src / "av2", scenario_id="ok")
    return src


def _scenes_command(data) -> str:
    return data.draw(st.sampled_from(sorted(c.name for c in _user_code_commands()
                                            if any(a.kind is FACTORY for a in c.arguments))), label="command")


@examples(short=2, long=40)
@given(data=st.data())
def test_a_hanging_map_factory_fails_its_item_and_the_run_goes_on(scratch, monkeypatch, capsys, data):
    """An --av1-map that hangs when its module is imported, when the factory is called, or when
    asked for a city: a one-line failure naming it and --item-timeout; an encode records the item
    as failed and encodes the others (exit 1); an import is a run-level error (exit 2)."""
    with monkeypatch.context() as patch:  # undone after each example (the fixture is the test's)
        _hanging_map(scratch, patch, capsys, data)


def _hanging_map(scratch, monkeypatch, capsys, data):
    where = data.draw(st.sampled_from(["import", "build", "city"]), label="hangs at")
    command = _scenes_command(data)
    workers = data.draw(st.sampled_from([1, 2]), label="workers") if command == "scenes encode" else 1
    folder = scratch()
    name = f"hanging_map_{folder.name}"  # a module of its own per example (imports are cached)
    (folder / f"{name}.py").write_text(MAP.format(hang=HANG_S, at_import=where == "import",
                                                  at_build=where == "build"))
    monkeypatch.syspath_prepend(str(folder))
    src = _sources(folder)
    argv = [*command.split(), str(src / "av1.csv" if command == "scenes inspect" else src),
            *([str(folder / "out"), "--workers", str(workers), "--no-progress"] if command == "scenes encode" else []),
            "--av1-map", f"{name}:factory", "--item-timeout", str(ITEM_LIMIT_S)]
    capsys.readouterr()
    start = time.monotonic()
    code = main(argv)
    seconds = time.monotonic() - start
    err = capsys.readouterr().err
    record(f"mmtp {command} (a hanging --av1-map)", f"exit {code}", where)
    assert seconds < HANG_S, f"waited {seconds:.0f} s: not bounded"
    lines = [ln for ln in err.splitlines() if f"did not finish within {ITEM_LIMIT_S:g} s (--item-timeout sets" in ln]
    assert len(lines) == 1, err
    if where == "import":
        assert code == 2 and "--av1-map" in lines[0], err
    elif command == "scenes encode":
        assert code == 1 and "argoverse1-av1" in lines[0] and "--av1-map" in lines[0], err
        assert (folder / "out" / "argoverse2-av2.npz").exists(), err  # the other item was encoded
    else:
        assert code == 2 and "av1.csv" in lines[0], err


READER = """
import time
from mmtp.scenes import synthetic
from mmtp.scenes.reader import Reader
from mmtp.scenes.sources import SourceItem

def load(item, config, **options):
    if {in_load}:
        time.sleep({hang})
    return synthetic.READER.load(SourceItem("synthetic", "synthetic:3"), config, **options)

def check_options(**options):
    if {in_options}:
        time.sleep({hang})

READER = Reader(kind="slow", description="a reader that may hang", load=load, text_item=lambda t: t.startswith("slow:"),
                check_options=check_options)
"""
BOUNDED_READER_CALLS = {"load": "per item (--item-timeout)", "check_options": "once per run (--item-timeout)"}
UNBOUNDED_READER_CALLS = {"file_item", "folder_item", "text_item", "item_path", "name"}
"""Tests on a path's name, made while discovering items (docs/robustness.md says why unbounded)."""


def test_every_callable_of_a_reader_is_bounded_or_said_not_to_be():
    """A new callable field of `Reader` must be bounded, or said here (and in docs/robustness.md) not to be."""
    from mmtp.scenes.reader import Reader

    callables = {f.name for f in dataclasses.fields(Reader) if "Callable" in str(f.type)}
    assert callables == set(BOUNDED_READER_CALLS) | UNBOUNDED_READER_CALLS


@examples(short=2, long=40)
@given(data=st.data())
def test_a_hanging_reader_fails_its_item_and_the_run_goes_on(scratch, monkeypatch, capsys, data):
    """A dataset reader of a user's own (in `sources.READERS`) whose `load` or `check_options`
    hangs: the item fails naming it and --item-timeout, the other items are encoded; a hang in
    the run-level check is a one-line error."""
    with monkeypatch.context() as patch:  # undone after each example (the fixture is the test's)
        _hanging_reader(scratch, patch, capsys, data)


def _hanging_reader(scratch, monkeypatch, capsys, data):
    import importlib

    from mmtp.scenes import sources

    where = data.draw(st.sampled_from(sorted(BOUNDED_READER_CALLS)), label="hangs in")
    command = _scenes_command(data)
    folder = scratch()
    name = f"slow_reader_{folder.name}"
    (folder / f"{name}.py").write_text(READER.format(hang=HANG_S, in_load=where == "load",
                                                     in_options=where == "check_options"))
    monkeypatch.syspath_prepend(str(folder))
    reader = importlib.import_module(name).READER
    monkeypatch.setattr(sources, "READERS", [reader, *sources.READERS])
    argv = [*command.split(), "slow:1", *([str(folder / "out"), "--no-progress"] if command == "scenes encode" else []),
            "--item-timeout", str(ITEM_LIMIT_S)]
    capsys.readouterr()
    start = time.monotonic()
    code = main(argv)
    seconds = time.monotonic() - start
    err = capsys.readouterr().err
    sys.modules.pop(name, None)
    record(f"mmtp {command} (a hanging reader)", f"exit {code}", where)
    assert seconds < HANG_S, f"waited {seconds:.0f} s: not bounded"
    lines = [ln for ln in err.splitlines() if f"did not finish within {ITEM_LIMIT_S:g} s (--item-timeout sets" in ln]
    assert len(lines) == 1, err
    if command == "scenes encode" and where == "load":
        assert code == 1 and "slow-" in lines[0], err
    else:
        assert code == 2, err


@examples(short=6, long=200)
@given(outer=st.sampled_from([None, 0.15, 30.0]), inner=st.sampled_from([0.05, 0.3]), hangs=st.booleans())
def test_a_deadline_restores_the_alarm_it_found(outer, inner, hangs):
    """Past its limit the block ends with TimeLimitExceeded (even one that swallows Exception);
    the handler and the timer it found are back afterwards; an outer limit that ends first holds."""
    hangs = hangs and not (outer and outer < inner)  # the outer alarm (counted, not raised) would not end it
    fired = []
    previous = signal.signal(signal.SIGALRM, lambda *_: fired.append(time.monotonic()))
    try:
        if outer:
            signal.setitimer(signal.ITIMER_REAL, outer)
        handler = signal.getsignal(signal.SIGALRM)
        start = time.monotonic()
        outcome = "returned"
        try:
            with deadline(inner, "the block", "--flag"):
                if hangs:
                    try:
                        time.sleep(2.0)
                    except Exception:  # noqa: BLE001 -- user code that swallows what it can: not this
                        pass
        except TimeLimitExceeded as exc:
            outcome = "timed out"
            assert str(exc) == f"the block did not finish within {inner:g} s (--flag sets the limit)"
        took = time.monotonic() - start
        if outer and outer < inner:  # the outer one ends first: this block is not bounded by its own
            assert outcome == "returned"
        else:
            assert outcome == ("timed out" if hangs else "returned") and took < (inner + 1.0 if hangs else 1.0)
        assert signal.getsignal(signal.SIGALRM) is handler
        left = signal.getitimer(signal.ITIMER_REAL)[0]
        if outer and not fired:
            assert 0 < left <= outer
        elif not outer:
            assert left == 0
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def test_a_deadline_outside_the_main_thread_bounds_nothing_and_says_so():
    seen = {}

    def run():
        seen["available"] = available()
        with deadline(0.01, "the block"):
            time.sleep(0.05)
        seen["returned"] = True

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    assert seen == {"available": False, "returned": True}
    with pytest.raises(ValueError, match="deadline"):
        with deadline(-1, "the block"):
            pass


if __name__ == "__main__":
    print(textwrap.dedent(__doc__))
