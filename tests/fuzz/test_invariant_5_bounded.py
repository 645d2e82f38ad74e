"""Invariant 5: everything that runs user code is bounded.

Each call into user code has a time limit and a clear failure, and the run goes on to a
verdict: an adapter's methods (every one the suite calls, `mmtp.conformance.adapter.CALLS`),
in process (the interpreter's alarm, `mmtp.spec.bounds`) or isolated in a child process (the
process protocol, killed at its timeout); a map factory (`--av1-map`), when it is built and
when it is asked for a city; a dataset reader registered by a user (`register_reader`).

    test_a_hanging_adapter_call_fails_its_check_and_the_run_goes_on
    test_a_hanging_adapter_call_fails_its_vectors_and_the_check_goes_on
    test_hanging_user_code_in_an_encode_fails_its_item_and_the_run_goes_on
"""

from __future__ import annotations

import textwrap
import time

from conftest import LONG, examples, record
from hypothesis import given
from hypothesis import strategies as st

from mmtp.cli import main
from mmtp.conformance.adapter import CALLS
from mmtp.conformance.adapters.reference import ReferenceAdapter

HANG_S = 30.0  # a hang: far longer than any limit below
LIMIT_S = 1.0
CHECK_OF = {"forward": "determinism.forward", "loss": "loss.properties", "metrics": "metrics.ties",
            "loss_gradients": "winner_take_all.loss_gradients", "load_weights": "determinism.forward"}


def _port(folder, method: str) -> str:
    """A module defining `make`, the reference adapter whose `method` hangs (time.sleep)."""
    (folder / "hanging_port.py").write_text(textwrap.dedent(f"""
        import time
        from mmtp.conformance.adapters.reference import ReferenceAdapter

        class Hanging(ReferenceAdapter):
            def {method}(self, *args, **kwargs):
                time.sleep({HANG_S})
                return super().{method}(*args, **kwargs)

        def make(config):
            return Hanging(config)
    """))
    return "hanging_port:make"


def test_every_call_the_suite_makes_is_covered():
    """The calls drawn below are every call of CALLS the reference adapter has."""
    assert {c for c in CALLS if hasattr(ReferenceAdapter, c)} == set(CHECK_OF)


@examples(short=3, long=60)
@given(data=st.data())
def test_a_hanging_adapter_call_fails_its_check_and_the_run_goes_on(scratch, monkeypatch, capsys, data):
    method = data.draw(st.sampled_from(sorted(CHECK_OF)), label="hanging call")
    isolate = data.draw(st.booleans(), label="--isolate") if LONG else False
    folder = scratch()
    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    impl = _port(folder, method)
    other = "metrics.ties" if CHECK_OF[method] != "metrics.ties" else "loss.properties"
    argv = ["conform", "--impl", impl, "--check", CHECK_OF[method], "--check", other, "--timeout", str(LIMIT_S),
            "--quiet", "--no-shrink"] + (["--isolate"] if isolate else [])
    start = time.monotonic()
    capsys.readouterr()
    code = main(argv)
    seconds = time.monotonic() - start
    out = capsys.readouterr().out
    record("mmtp conform (a hanging adapter)", f"exit {code}", method + (" isolated" if isolate else ""))
    assert seconds < HANG_S, (argv, f"the run waited {seconds:.0f} s: the call was not bounded")
    assert code == 1 and "verdict: FAILED" in out, out
    assert "timeout" in out and ("did not finish within" in out or "did not reply" in out), out
    if method != "load_weights":  # the other check ran to its own verdict
        assert any(line.startswith(other) and "passed" in line for line in out.splitlines()), out


@examples(short=2, long=40)
@given(data=st.data())
def test_a_hanging_adapter_call_fails_its_vectors_and_the_check_goes_on(samples, scratch, monkeypatch, capsys, data):
    method = data.draw(st.sampled_from(["forward", "loss", "metrics"]), label="hanging call")
    folder = scratch()
    monkeypatch.chdir(folder)
    monkeypatch.syspath_prepend(str(folder))
    impl = _port(folder, method)
    start = time.monotonic()
    capsys.readouterr()
    code = main(["vectors", "check", str(samples.path("vector set")), "--impl", impl, "--timeout", str(LIMIT_S)])
    seconds = time.monotonic() - start
    out = capsys.readouterr().out
    record("mmtp vectors check (a hanging adapter)", f"exit {code}", method)
    cases = len({line.split()[0] for line in out.splitlines() if "FAILED" in line and "did not finish" in line})
    assert seconds < HANG_S * 2, f"waited {seconds:.0f} s"
    assert code == 1 and "did not finish within" in out, out
    assert cases >= 1


READER = """
import time
from mmtp.scenes.reader import Reader
from mmtp.scenes import synthetic

def load(item, config, **options):
    time.sleep({hang})

def is_slow(text):
    return text.startswith("slow:")

READER = Reader(kind="slow", description="a reader that hangs", load=load, text_item=is_slow)
"""
MAP = """
import time

def hang_factory():
    time.sleep({hang})

def hang_city():
    def lanes(city):
        time.sleep({hang})
    return lanes
"""


@examples(short=2, long=40)
@given(data=st.data())
def test_hanging_user_code_in_an_encode_fails_its_item_and_the_run_goes_on(scratch, monkeypatch, capsys, data):
    """An Argoverse 1 map factory that hangs when built or when asked for a city: its items fail
    ("did not finish within"), every other item is encoded, the run ends with exit 1."""
    from mmtp.scenes.synthetic import generate_scene
    from mmtp.scenes.writers import write_argoverse1_csv

    where = data.draw(st.sampled_from(["hang_factory", "hang_city"]), label="hanging")
    workers = data.draw(st.sampled_from([1, 2]), label="workers")
    folder = scratch()
    monkeypatch.syspath_prepend(str(folder))
    (folder / "hanging_map.py").write_text(MAP.format(hang=HANG_S))
    src = folder / "src"
    write_argoverse1_csv(generate_scene(1, 50, 20), src / "av1.csv")
    from mmtp.scenes.writers import write_av2_scenario

    write_av2_scenario(generate_scene(2, 60, 20), src / "av2", scenario_id="ok")
    argv = ["scenes", "encode", str(src), str(folder / "out"), "--av1-map", f"hanging_map:{where}",
            "--item-timeout", str(LIMIT_S * 2), "--workers", str(workers), "--no-progress", "--allow-empty-map"]
    start = time.monotonic()
    capsys.readouterr()
    code = main(argv)
    seconds = time.monotonic() - start
    err = capsys.readouterr().err
    record("mmtp scenes encode (hanging user code)", f"exit {code}", where)
    assert seconds < HANG_S, f"waited {seconds:.0f} s: the item was not bounded"
    assert code == 1 and "did not finish within" in err, err
    assert (folder / "out" / "argoverse2-ok.npz").exists()  # the other item was encoded


def test_a_hanging_reader_registered_by_a_user_fails_its_item(tmp_path, monkeypatch, capsys):
    """A dataset reader of a user's own (`register_reader`) that hangs: its item fails by name."""
    import importlib
    import sys

    from mmtp.scenes import sources

    (tmp_path / "slow_reader.py").write_text(READER.format(hang=HANG_S))
    monkeypatch.syspath_prepend(str(tmp_path))
    reader = importlib.import_module("slow_reader").READER
    monkeypatch.setattr(sources, "READERS", [reader, *sources.READERS])
    start = time.monotonic()
    code = main(["scenes", "encode", "slow:1", str(tmp_path / "out"), "--item-timeout", str(LIMIT_S),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert time.monotonic() - start < HANG_S
    assert code == 1 and "did not finish within" in err and "slow-1" in err, err
    sys.modules.pop("slow_reader", None)
