"""Invariant 6: no vacuous success.

A gate that checked nothing says so and fails; a CI can demand capabilities (`--require`); a
manifest whose tolerances are not finite numbers >= 0 is refused as a manifest, not blamed on
the implementation; a part of `mmtp bench` that errored fails the run unless left out on purpose.

    test_conform_passes_only_when_something_was_checked      any implementation's capabilities,
                                                             any checks selected or skipped, any
                                                             capabilities required
    test_vectors_check_passes_only_when_something_was_checked   a set with fewer or no cases, an
                                                             implementation with any capabilities,
                                                             any required
    test_a_manifest_with_bad_tolerances_is_refused_as_a_manifest   any output, dtype and bound set
                                                             to NaN, inf, a negative or no number
    test_bench_fails_on_a_part_that_errored                  any mix of parts that pass, error or
                                                             cannot run here, any left out
"""

from __future__ import annotations

import json
import math

import numpy as np
from conftest import examples, record
from hypothesis import given
from hypothesis import strategies as st

from mmtp.cli import main
from mmtp.conformance import run_suite
from mmtp.conformance.adapter import CAPABILITIES
from mmtp.conformance.adapters.reference import ReferenceAdapter
from mmtp.conformance.checks import all_checks

CHEAP = ("determinism.forward", "normalisation.probabilities", "loss.properties", "metrics.ties",
         "metrics.argoverse2", "winner_take_all.loss_gradients")  # a check of each capability, quick


@st.composite
def capability_sets(draw) -> frozenset[str]:
    """What an adapter may declare: nothing, or "forward" and any of the reference's others."""
    others = draw(st.sets(st.sampled_from(sorted(ReferenceAdapter.capabilities - {"forward"}))))
    return frozenset() if draw(st.booleans()) and not others else frozenset({"forward"} | others)


def adapter_with(capabilities: frozenset[str]):
    """A factory of the reference adapter declaring only `capabilities`."""
    class Restricted(ReferenceAdapter):
        pass
    Restricted.capabilities = frozenset(capabilities)
    Restricted.__qualname__ = f"Reference[{','.join(sorted(capabilities)) or 'nothing'}]"
    return Restricted


@examples(short=6, long=300)
@given(data=st.data())
def test_conform_passes_only_when_something_was_checked(data):
    caps = data.draw(capability_sets(), label="capabilities")
    checks = data.draw(st.lists(st.sampled_from(CHEAP), min_size=1, max_size=3, unique=True), label="checks")
    skip = data.draw(st.lists(st.sampled_from(checks), unique=True), label="skip")
    require = data.draw(st.lists(st.sampled_from(sorted(CAPABILITIES)), max_size=2, unique=True), label="require")
    report = run_suite(adapter_with(caps), checks=checks, skip=skip, require=require, profile="ci")
    by_name = {c.name: c for c in all_checks()}
    ran = [r for r in report.results if r.status not in ("not supported", "skipped")]
    failing = [r for r in report.results if r.status in ("failed", "error", "xpass")]
    unsupported_required = [r for r in report.results if r.status == "not supported"
                            and set(by_name[r.name].requires) <= set(require)]
    expected = bool(ran) and not failing and set(require) <= caps and not unsupported_required
    record("mmtp conform", "passed" if report.passed else "failed", "ran" if ran else "nothing ran")
    assert report.passed == expected, (sorted(caps), checks, skip, require, report.table())
    assert report.exit_code == (0 if expected else 1)
    if not expected and not failing:  # it says why
        assert report.unmet() and all(f"not passed: {u}" in report.table() for u in report.unmet())


def test_conform_on_the_command_line_with_nothing_checked_fails(capsys, tmp_path):
    skip = tmp_path / "skip.txt"
    skip.write_text("determinism.forward\n")
    code = main(["conform", "--impl", "reference", "--check", "determinism.forward", "--skip", str(skip), "--quiet"])
    out = capsys.readouterr().out
    assert code == 1 and "verdict: FAILED" in out and "no check ran" in out
    code = main(["conform", "--impl", "reference", "--check", "determinism.forward", "--require", "model_gradients",
                 "--quiet"])
    out = capsys.readouterr().out
    assert code == 1 and "--require model_gradients" in out


def _rewrite(root, change) -> None:
    from mmtp.conformance.vectors.format import write_manifest

    manifest = json.loads((root / "manifest.json").read_text())
    change(manifest)
    write_manifest(root, manifest)  # a deliberate edit, its digest renewed


@examples(short=5, long=200)
@given(data=st.data())
def test_vectors_check_passes_only_when_something_was_checked(samples, scratch, data):
    from mmtp.conformance.vectors.check import check_vectors

    root = samples.copy("vector set", scratch())
    keep = data.draw(st.sampled_from(["all", "one", "none"]), label="cases kept")
    caps = data.draw(capability_sets(), label="capabilities")
    require = tuple(data.draw(st.lists(st.sampled_from(["forward", "loss", "metrics", "attention"]), max_size=2,
                                       unique=True), label="require"))
    if keep != "all":
        def drop(manifest):
            kept = manifest["cases"][:1] if keep == "one" else []
            for case in manifest["cases"][len(kept):]:
                del manifest["files"][case["file"]]
                (root / case["file"]).unlink()
            manifest["cases"] = kept
        _rewrite(root, drop)
    report = check_vectors(root, adapter_with(caps), require=require)
    checked = any(r.status == "passed" for r in report.rows)
    lacking = [c for c in require if c not in caps]
    record("mmtp vectors check", "passed" if report.passed else "failed", keep)
    assert report.passed == (checked and not report.failed and not lacking), (keep, sorted(caps), require,
                                                                             report.table())
    assert checked or "nothing was checked" in report.table()
    if keep == "none" or not caps & {"forward", "loss", "metrics"}:
        assert report.exit_code == 1


@examples(short=10, long=1000)
@given(data=st.data())
def test_a_manifest_with_bad_tolerances_is_refused_as_a_manifest(samples, scratch, capsys, data):
    from mmtp.conformance.vectors.format import read_manifest

    root = samples.copy("vector set", scratch())
    manifest = json.loads((root / "manifest.json").read_text())
    output = data.draw(st.sampled_from(sorted(manifest["tolerances"])), label="output")
    dtype = data.draw(st.sampled_from(["float32", "float64"]), label="dtype")
    bound = data.draw(st.sampled_from(["atol", "rtol"]), label="bound")
    value = data.draw(st.sampled_from([math.nan, math.inf, -math.inf, -1e-9, -1.0, "1e-6", None, True, [1e-6]]),
                      label="value")
    in_case = data.draw(st.booleans(), label="in a case's own tolerances")

    def spoil(m):
        if in_case:
            case = m["cases"][0]
            name = next(n for n in case["arrays"] if not n.startswith(("input.", "prediction.")))
            case.setdefault("tolerances", {})[name] = {dtype: {"atol": 1e-6, "rtol": 1e-6, bound: value}}
        else:
            m["tolerances"][output][dtype][bound] = value

    manifest_path = root / "manifest.json"
    from mmtp.conformance.vectors.format import MANIFEST_DIGEST
    from mmtp.spec.files import document_digest

    spoil(manifest)
    manifest[MANIFEST_DIGEST] = document_digest(manifest, MANIFEST_DIGEST) if not any(
        isinstance(v, float) and not math.isfinite(v) for v in [value]) else "0" * 64
    manifest_path.write_text(json.dumps(manifest, allow_nan=True))
    try:
        read_manifest(root)
        refused = None
    except ValueError as exc:
        refused = str(exc)
    assert refused is not None and "manifest" in refused and str(root) in refused, refused
    code = main(["vectors", "check", str(root), "--impl", "reference"])
    err = capsys.readouterr().err
    record("mmtp vectors check (bad tolerance)", "refused as a manifest" if code == 2 else f"exit {code}")
    assert code == 2 and "manifest" in err, err  # refused as the set's fault (exit 2), not a failure (exit 1)


@examples(short=6, long=300)
@given(data=st.data())
def test_bench_fails_on_a_part_that_errored(monkeypatch, capsys, tmp_path_factory, data):
    from mmtp.benchmarks import parts

    outcomes = data.draw(st.lists(st.sampled_from(["ok", "error", "cannot run here"]), min_size=1, max_size=3),
                         label="parts")
    skipped = data.draw(st.sets(st.integers(0, len(outcomes) - 1)), label="left out")
    fake = {}
    for i, outcome in enumerate(outcomes):
        def part(options, outcome=outcome):
            if outcome == "error":
                raise RuntimeError("this part broke")
            if outcome == "cannot run here":
                raise parts.Unavailable("no such device here")
            return {"median_s": 0.001, "min_s": 0.001, "max_s": 0.001, "n": 1}
        part.__doc__ = f"a planted part ({outcome})"
        fake[f"planted{i}"] = part
    monkeypatch.setattr(parts, "PARTS", fake)
    argv = ["bench", "--in-process", "--quiet", "--config", "small", "--part", "planted"]
    for i in sorted(skipped):
        argv += ["--skip", f"planted{i}"]
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    capsys.readouterr()
    code = main(argv + ["--json", str(out)])
    err = capsys.readouterr().err
    ran = [o for i, o in enumerate(outcomes) if i not in skipped]
    expected = 1 if "error" in ran or not ran else 0
    record("mmtp bench", f"exit {code}", ",".join(ran) or "nothing ran")
    assert code == expected, (outcomes, skipped, code, err)
    if "error" in ran:
        assert "errored" in err and "planted" in err
    assert json.loads(out.read_text())["parts"].keys() == {f"planted{i}" for i in range(len(outcomes))
                                                            if i not in skipped}
    assert np.isfinite(json.loads(out.read_text())["wall_s"])
