"""The conformance suite itself: the built-in implementations pass, the CLI's exit codes and
report, capabilities reported as not supported, the comparison helpers, the strategies, and
the brute-force loss and metrics against cases worked by hand."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import broken_adapters
from mmtp.cli import main as mmtp_main
from mmtp.conformance import Adapter, NotSupported, brute_force, load_adapter
from mmtp.conformance.adapters.reference import ReferenceAdapter
from mmtp.conformance.compare import compare, compare_exact
from mmtp.conformance.runner import REPORT_FORMAT, run_suite
from mmtp.conformance.strategies import BatchSpec, PredictionSpec
from mmtp.conformance.tolerances import Tolerance, tolerance
from mmtp.spec import small_config, validate_batch
from mmtp.reference import evaluate, loss

REPO = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent


def _cli(capsys, *args) -> tuple[int, str, str]:
    code = mmtp_main(["conform", *args])
    out = capsys.readouterr()
    return code, out.out, out.err


# ---- the built-in implementations pass ---------------------------------------------------------------

@pytest.fixture(scope="module")
def reference_report():
    return run_suite("reference", profile="ci", seed=0)


def test_reference_passes_the_ci_profile(reference_report):
    assert reference_report.passed, reference_report.table()
    statuses = {r.name: r.status for r in reference_report.results}
    no_autograd = ("winner_take_all.model_gradients", "gradients.parameters")  # the reference has no autograd
    assert all(statuses[n] == "not supported" for n in no_autograd)
    assert all(s == "passed" for n, s in statuses.items() if n not in no_autograd)
    assert reference_report.seconds > 0


def test_the_ci_profile_constructs_every_value_of_the_domain_and_draws_it(reference_report):
    """Every value of every dimension of `mmtp.spec.domains` is built by a constructed example of
    the CI profile (so no verdict depends on the seed), and is in what the profile ran; the
    report carries the counts (`mmtp conform --stats` prints them)."""
    from collections import Counter

    from mmtp.spec.domains import undrawn

    drawn, built = reference_report.drawn["drawn"], reference_report.drawn["constructed"]
    assert undrawn(built) == [], "never constructed"
    assert undrawn(Counter(drawn) + Counter(built)) == []
    assert sum(drawn.values()) > sum(built.values()) > 0
    assert reference_report.to_dict()["drawn"] == reference_report.drawn
    assert "never drawn:" in reference_report.coverage() and "never constructed: none" in reference_report.coverage()


def test_cli_torch_passes_and_prints_the_table(capsys, tmp_path):
    pytest.importorskip("torch")
    path = tmp_path / "torch.json"
    code, out, _ = _cli(capsys, "--impl", "torch", "--json", str(path), "--quiet")
    assert code == 0, out
    assert "verdict: PASSED" in out
    for name in ("equivalence.outputs", "masking.lanes", "permutation.waypoints", "batch_independence.independence",
                 "normalisation.map_attention", "metrics.miss_threshold", "winner_take_all.model_gradients", "determinism.forward"):
        assert name in out
    report = json.loads(path.read_text())
    assert report["dtype"] == "float32" and report["verdict"] == "passed"
    assert {c["status"] for c in report["checks"]} == {"passed"}  # torch supports every capability
    assert report["seconds"] > 0  # wall times belong to benchmarks, not to assertions on a shared machine


def test_torch_float64_passes():
    pytest.importorskip("torch")
    report = run_suite("torch64", profile="ci", seed=0)
    assert report.passed, report.table()
    assert report.dtype == "float64"
    assert {r.status for r in report.results} == {"passed"}
    # float64 is held to float64's tolerances: equivalence with the reference to rounding
    worst, _ = report.worst()
    assert worst < 0.1


def test_torch_literal_formulation_passes():
    pytest.importorskip("torch")
    report = run_suite("torch-literal", profile="ci", seed=0, checks=["equivalence", "masking", "permutation", "batch_independence",
                                                                      "normalisation"])
    assert report.passed, report.table()


def test_cli_reference_passes_and_writes_a_json_report(capsys, tmp_path):
    path = tmp_path / "reference.json"
    code, out, _ = _cli(capsys, "--impl", "reference", "--json", str(path), "--quiet")
    assert code == 0, out
    assert "verdict: PASSED" in out and "not supported: winner_take_all.model_gradients" in out
    report = json.loads(path.read_text())
    assert report["format"] == REPORT_FORMAT
    for key in ("implementation", "adapter", "version", "dtype", "capabilities", "profile", "seed", "configs",
                "verdict", "exit_code", "counts", "worst_fraction_of_tolerance", "worst_at", "environment",
                "tolerances", "checks"):
        assert key in report
    assert report["implementation"] == "reference" and report["exit_code"] == 0
    assert "mmtp" in report["version"] and report["profile"] == "ci" and "small" in report["configs"]
    check = next(c for c in report["checks"] if c["name"] == "equivalence.outputs")
    assert check["status"] == "passed" and check["examples"] > 0
    assert check["comparisons"] and {"quantity", "max_abs", "max_rel", "atol", "rtol", "ratio", "reason"} <= set(
        check["comparisons"][0])
    assert 0 <= report["worst_fraction_of_tolerance"] <= 1
    json.dumps(report, allow_nan=False)  # strict JSON: no NaN / inf floats


# ---- CLI exit codes ------------------------------------------------------------------------------------

def test_cli_failure_exits_non_zero_and_says_what_failed(capsys, tmp_path):
    path = tmp_path / "failed.json"
    code, out, _ = _cli(capsys, "--impl", "broken_adapters:miss_threshold_ge", "--check", "metrics.miss_threshold",
                        "--quiet", "--json", str(path))
    assert code == 1
    report = json.loads(path.read_text())
    assert report["verdict"] == "failed" and report["exit_code"] == 1
    (check,) = report["checks"]
    assert check["status"] == "failed" and check["worst_fraction_of_tolerance"] == "inf"
    assert check["falsifying_example"] and check["reproduce"].startswith("mmtp conform")
    assert "verdict: FAILED" in out and "FAILED: metrics.miss_threshold" in out
    assert "miss: FAILED" in out and "tolerance" in out
    assert "falsifying example:" in out
    assert "reproduce: mmtp conform --impl broken_adapters:miss_threshold_ge --profile ci --seed 0 --check " \
           "metrics.miss_threshold" in out


def test_failures_are_shrunk_to_a_small_example(capsys):
    code, out, _ = _cli(capsys, "--impl", "broken_adapters:sample_leak", "--check", "batch_independence.size", "--quiet")
    assert code == 1
    line = next(x for x in out.splitlines() if "falsifying example:" in x)
    assert "BatchSpec(batch_size=2," in line  # the smallest batch that can leak
    assert "max abs" in out and "err/tol" in out


def test_cli_usage_errors_exit_2(capsys):
    assert mmtp_main(["conform", "--impl", "no_such_module_xyz:factory"]) == 2
    assert mmtp_main(["conform", "--impl", "reference", "--check", "no.such.check"]) == 2
    assert mmtp_main(["conform"]) == 2
    capsys.readouterr()
    # an implementation that cannot be loaded is a usage error with a message, not a traceback
    # with exit 1 (which would read as "a check failed")
    code, _, err = _cli(capsys, "--impl", "builtins:repr")  # the factory returns a str
    assert code == 2 and "not a conformance adapter (str): missing attribute 'name'" in err
    code, _, err = _cli(capsys, "--impl", "builtins:dict")  # the factory raises
    assert code == 2 and "--impl 'builtins:dict': the factory raised TypeError" in err


def test_cli_refuses_a_json_path_it_cannot_write_before_running(capsys, tmp_path):
    for path in (tmp_path, tmp_path / "no_such_folder" / "report.json"):
        code, out, err = _cli(capsys, "--impl", "reference", "--json", str(path), "--quiet")
        assert code == 2 and "argument --json" in err and ("ending in .json" in err or "does not exist" in err), err
        assert "verdict" not in out  # nothing ran


def test_cli_list(capsys):
    code, out, _ = _cli(capsys, "--list")
    assert code == 0 and "equivalence.outputs" in out and "winner_take_all.model_gradients" in out


def test_cli_stats_prints_what_was_drawn_of_each_dimension(capsys):
    code, out, _ = _cli(capsys, "--impl", "reference", "--check", "metrics.ties", "--stats", "--quiet")
    assert code == 0
    table = out.split("dimension")[-1]
    row = next(line for line in table.splitlines() if line.startswith("predictions.ties") and "'cut'" in line)
    drawn, constructed = map(int, row.split()[-2:])
    assert drawn > 0 and constructed > 0  # the ties check draws cut ties and constructs them
    assert "never drawn:" in out and "agents.history_gaps" in out  # a batch dimension this check never draws


def test_cli_xfail_and_skip_lists(capsys, tmp_path):
    xfail = tmp_path / "xfail.txt"
    xfail.write_text("# known bug\nmetrics.miss_threshold\nno.such.check  # stale entry\n")
    skip = tmp_path / "skip.txt"
    skip.write_text("metrics.ties\n")
    code, out, _ = _cli(capsys, "--impl", "broken_adapters:miss_threshold_ge", "--check", "metrics.miss_threshold",
                        "--check", "metrics.ties", "--xfail", str(xfail), "--skip", str(skip), "--quiet")
    assert code == 0, out
    assert "xfail" in out and "skipped" in out
    assert "warning: skip/xfail entry 'no.such.check' matches no check" in out
    # an expected failure that passes fails the run: the list is stale
    code, out, _ = _cli(capsys, "--impl", "reference", "--check", "metrics.miss_threshold", "--xfail", str(xfail),
                        "--quiet")
    assert code == 1 and "XPASS" in out


def test_cli_id_lists_that_are_folders_or_binary_are_named_usage_errors(capsys, tmp_path):
    binary = tmp_path / "skip.bin"
    binary.write_bytes(b"\xff\xfe\x00\x81")
    code, _, err = _cli(capsys, "--impl", "reference", "--skip", str(binary), "--quiet")
    assert code == 2 and f"id list '{binary}': cannot be read as a text file of check ids" in err, err
    code, _, err = _cli(capsys, "--impl", "reference", "--skip", str(tmp_path), "--quiet")  # refused by argparse
    assert code == 2 and f"argument --skip: '{tmp_path}' is a folder; expected a file" in err, err
    assert "Traceback" not in err


# ---- capabilities: never silently passed -----------------------------------------------------------

class ForwardOnly(Adapter):
    """An ONNX-runtime-like adapter: inference only, no attention outputs, no loss, no gradients."""

    name = "forward only"
    version = "test"
    capabilities = frozenset({"forward"})

    def __init__(self, config):
        super().__init__(config)
        self.inner = ReferenceAdapter(config)

    def load_weights(self, weights):
        self.inner.load_weights(weights)

    def forward(self, batch):
        out = self.inner.forward(batch)
        return {k: out[k] for k in ("trajectories", "probabilities", "scores")}


class RaisesNotSupported(ReferenceAdapter):
    """Declares metrics, but finds out at run time that it cannot."""

    def metrics(self, *args, **kwargs):
        raise NotSupported("metrics are computed elsewhere")


def test_missing_capabilities_are_reported_not_supported():
    report = run_suite(ForwardOnly, profile="ci", checks=["equivalence", "normalisation", "loss", "metrics.ties", "winner_take_all"])
    status = {r.name: r.status for r in report.results}
    assert status["equivalence.outputs"] == "passed"
    assert status["normalisation.probabilities"] == "passed"
    for name in ("equivalence.attention", "equivalence.intermediates", "normalisation.agent_attention",
                 "normalisation.map_attention", "loss.brute_force", "loss.properties", "metrics.ties",
                 "winner_take_all.loss_gradients", "winner_take_all.soft_targets_no_gradient", "winner_take_all.model_gradients"):
        assert status[name] == "not supported", name
    assert report.passed  # not supported is not a failure ...
    assert "passed" not in {status[n] for n in status if n.startswith("winner_take_all.")}  # ... and never a pass
    assert "not supported: loss.brute_force: the adapter lacks ['loss']" in report.table()


def test_not_supported_raised_at_run_time():
    report = run_suite(RaisesNotSupported, profile="ci", checks=["metrics.ties"])
    result = report.result("metrics.ties")
    assert result.status == "not supported" and "metrics are computed elsewhere" in result.message


def test_torch_adapter_refuses_a_precision_without_tolerances():
    torch = pytest.importorskip("torch")
    from mmtp.conformance.adapters.pytorch import TorchAdapter

    with pytest.raises(ValueError, match="dtype: expected torch.float32 or torch.float64, got torch.float16"):
        TorchAdapter(small_config(), torch.float16)  # was labelled float64 and held to its tolerances
    with pytest.raises(ValueError, match="num_threads: expected an int >= 1 or None, got 0"):
        TorchAdapter(small_config(), num_threads=0)


def test_model_gradients_that_leave_out_a_tensor_fail_rather_than_pass():
    """The protocol asks for the gradients w.r.t. map_heads, decoder_input, trajectories and
    scores: a comparison the adapter makes impossible by leaving one out is a failure."""
    pytest.importorskip("torch")
    from mmtp.conformance.adapters.pytorch import TorchAdapter

    class NoTrajectoryGradients(TorchAdapter):
        def model_gradients(self, batch, alpha=0.5, beta=1.0):
            got = super().model_gradients(batch, alpha, beta)
            return {term: {k: v for k, v in g.items() if k != "trajectories"} for term, g in got.items()}

    report = run_suite(lambda config: NoTrajectoryGradients(config), checks=["winner_take_all.model_gradients"])
    result = report.result("winner_take_all.model_gradients")
    assert result.status == "failed" and not report.passed
    failed = {c.quantity for c in result.comparisons if not c.passed}
    assert failed == {"d trajectory_loss / d trajectories", "d score_loss / d trajectories"}


def test_an_adapter_that_raises_is_an_error_and_fails():
    class Crashes(ReferenceAdapter):
        def forward(self, batch):
            raise RuntimeError("segfault in disguise")

    report = run_suite(Crashes, profile="ci", checks=["determinism.forward"])
    result = report.result("determinism.forward")
    assert result.status == "error" and "segfault in disguise" in result.message
    assert not report.passed and result.falsifying_example


def test_adapter_validation_names_what_is_missing():
    class NotAnAdapter:
        name = "x"

    with pytest.raises(TypeError, match="missing attribute 'version'.*'forward'"):
        load_adapter(lambda config: NotAnAdapter(), small_config())

    class UnknownCapability(ReferenceAdapter):
        capabilities = frozenset({"forward", "telepathy"})

    with pytest.raises(TypeError, match="unknown capabilities \\['telepathy'\\]"):
        load_adapter(UnknownCapability, small_config())

    class Malformed(ReferenceAdapter):
        capabilities = "forward"  # a str, not a set of names
        dtype = "float33"

    with pytest.raises(TypeError, match="capabilities must be a set of names, got 'forward'; dtype must be float32 "
                                        "or float64, got 'float33'"):
        load_adapter(Malformed, small_config())


def test_mmtp_conformance_imports_neither_torch_nor_hypothesis():
    code = ("import sys, mmtp.conformance, mmtp.conformance.cli, mmtp.conformance.adapters.reference; "
            "print('torch' in sys.modules, 'hypothesis' in sys.modules); "
            "import mmtp.conformance.runner, mmtp.conformance.testing, mmtp.conformance.strategies; "
            "from mmtp.conformance import run_suite; run_suite('reference', checks=['determinism.forward']); "
            "print('torch' in sys.modules)")  # the suite itself, run on the reference: still no torch
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False", "False"]


# ---- the pytest entry point ---------------------------------------------------------------------------

def test_pytest_entry_point_refuses_to_run_without_an_implementation(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "MMTP_IMPL"}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--pyargs",
                          "mmtp.conformance.test_conformance"], capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode != 0
    assert "set MMTP_IMPL" in run.stdout + run.stderr


def test_pytest_entry_point_runs_the_checks(tmp_path):
    env = {**os.environ, "MMTP_IMPL": "reference"}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:cacheprovider", "--pyargs",
                          "mmtp.conformance.test_conformance", "-k", "metrics or model_gradients or equivalence"],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "12 passed, 1 skipped" in run.stdout  # 7 metrics, 5 equivalence checks; model gradients not supported
    assert "not supported: the adapter lacks ['model_gradients']" in run.stdout


def test_pytest_tests_helper_in_a_project(tmp_path):
    (tmp_path / "test_port.py").write_text(
        "from mmtp.conformance.testing import pytest_tests\n"
        "test_conformance = pytest_tests('broken_adapters:heads_averaged', checks=['equivalence.outputs', "
        "'determinism'])\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    run = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path)],
                         capture_output=True, text=True, env=env, cwd=tmp_path)
    assert run.returncode == 1
    assert "1 failed, 2 passed" in run.stdout
    assert "equivalence.outputs" in run.stdout and "reproduce: mmtp conform" in run.stdout


def test_pytest_tests_name_a_factory_in_the_reproduction_and_refuse_a_bad_profile():
    from mmtp.conformance.checks import REGISTRY
    from mmtp.conformance.testing import pytest_tests

    test = pytest_tests(broken_adapters.heads_averaged, checks=["equivalence.outputs"])
    with pytest.raises(pytest.fail.Exception, match=r"reproduce: run_suite\(heads_averaged, profile='ci', seed=0"):
        test(REGISTRY["equivalence.outputs"], "small", small_config())  # it was "mmtp conform --impl function"
    with pytest.raises(ValueError, match=r"profile: expected one of \['ci', 'thorough'\], got 'thorogh'"):
        pytest_tests("reference", "thorogh")
    with pytest.warns(UserWarning, match="xfail entry 'no.such' matches no check"):
        pytest_tests("reference", xfail=["no.such"])


# ---- comparisons and tolerances --------------------------------------------------------------------

def test_compare_measures_abs_rel_and_fraction_of_tolerance():
    tol = Tolerance(1e-3, 1e-2, "test")
    c = compare("x", np.array([1.0, 2.0, 0.0]), np.array([1.0, 2.01, 0.0005]), tol)
    assert c.passed
    assert math.isclose(c.max_abs, 0.01, rel_tol=1e-9)
    assert math.isclose(c.max_rel, 1.0, rel_tol=1e-9)  # 0.0005 -> 0
    assert math.isclose(c.ratio, 0.0005 / (1e-3 + 1e-2 * 0.0005), rel_tol=1e-9)  # > 0.01 / (1e-3 + 1e-2 * 2.01)
    assert "at [2]" in c.detail
    bad = compare("x", np.array([1.0, 3.0]), np.array([1.0, 2.0]), tol)
    assert not bad.passed and bad.ratio > 1


def test_compare_checks_shape_then_non_finite_then_values():
    tol = Tolerance(1.0, 1.0)
    assert "shape (2,), expected (3,)" in compare("x", np.zeros(2), np.zeros(3), tol).detail
    nan = compare("x", np.array([0.0, np.nan]), np.array([0.0, 1.0]), tol)
    assert not nan.passed and "non-finite mismatch at [1]" in nan.detail
    assert compare("x", np.array([np.inf, 1.0]), np.array([np.inf, 1.5]), tol).passed
    assert not compare("x", np.array([-np.inf]), np.array([np.inf]), tol).passed
    exact = Tolerance(0.0, 0.0)
    assert compare("x", np.array([1.0]), np.array([1.0]), exact).passed
    assert compare("x", np.array([1.0 + 1e-15]), np.array([1.0]), exact).ratio == math.inf
    assert compare("x", np.zeros((2, 3)), np.ones((2, 3)), tol, where=np.zeros((2, 3), bool)).passed
    assert not compare_exact("i", np.array([0, 1]), np.array([0, 2])).passed


def test_tolerance_table_lookups():
    assert tolerance("reference", np.float64, "trajectories") == tolerance("reference", np.float64, "scores")
    t32 = tolerance("reference", np.float32, "trajectories")
    assert t32.reason != "default" and t32.atol > tolerance("reference", np.float64, "trajectories").atol
    assert tolerance("self", np.float32, "trajectories (permuted lanes)") == tolerance("self", np.float32, "trajectories")
    assert tolerance("exact", np.float32, "anything").atol == 0
    with pytest.raises(ValueError):
        tolerance("reference", np.float16, "trajectories")


# ---- strategies -----------------------------------------------------------------------------------

def test_batch_specs_build_valid_batches_that_rebuild_identically():
    config = small_config()
    for scale in ("realistic", "tiny", "zero", "far"):
        spec = BatchSpec(batch_size=3, agent_slots=11, lane_slots=40, waypoints=config.waypoints_per_lane,
                         agent_padding=0.6, lane_padding=0.3, scale=scale, partial_histories=True, seed=5)
        batch = spec.build(config)
        validate_batch(batch, config, require_future=True)
        again = eval(repr(spec), {"BatchSpec": BatchSpec}).build(config)  # the report's repr rebuilds it
        assert all(np.array_equal(batch[k], again[k]) for k in batch)
        assert batch["agents_mask"][:, 0].all()
        assert np.all(batch["agents"][~batch["agents_mask"]] == 0)
        assert np.all(batch["agents"][:, 0, -1, :2] == 0)  # the target at the origin
    empty = BatchSpec(1, 1, 0, config.waypoints_per_lane, 0.0, 1.0, "realistic", False, 0).build(config)
    assert empty["lanes"].shape == (1, 0, config.waypoints_per_lane, config.waypoint_dim)
    validate_batch(empty, config)


def test_strategies_are_importable_hypothesis_strategies():
    from hypothesis import given, settings

    from mmtp.conformance.strategies import batches, predictions

    config = small_config()
    seen = set()

    @settings(max_examples=25, database=None, deadline=None)
    @given(batches(config))
    def valid(batch):
        validate_batch(batch, config, require_future=True)
        seen.add((batch["agents"].shape[1], batch["lanes"].shape[1]))

    valid()
    assert max(n for n, _ in seen) <= 11 and max(l for _, l in seen) <= 40 and len(seen) > 5

    @settings(max_examples=25, database=None, deadline=None)
    @given(predictions())
    def shaped(x):
        b, m, t, _ = x["trajectories"].shape
        assert x["future"].shape == (b, t, 2) and np.allclose(x["probabilities"].sum(1), 1)

    shaped()


def test_prediction_specs_plant_exact_ties_and_threshold_distances():
    x = PredictionSpec(4, 5, 7, "realistic", "fde", False, 3).build()
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    assert all(len(set(row)) < len(row) for row in fdes)  # a tie in every sample
    y = PredictionSpec(8, 3, 4, "far", "none", True, 4).build()
    for dtype in (np.float32, np.float64):
        t, f = y["trajectories"].astype(dtype).astype(float), y["future"].astype(dtype).astype(float)
        best = brute_force.all_fdes(t, f).min(axis=1)
        assert set(best.tolist()) <= {2.0 - 2.0**-18, 2.0, 2.0 + 2.0**-18}


# ---- the brute-force definitions against cases worked by hand ------------------------------------

def test_brute_force_loss_hand_worked():
    future = np.zeros((1, 1, 2))
    y = np.array([[[[3.0, 4.0]], [[0.5, 0.0]]]])  # FDE 5 and 0.5: mode 1 is best
    scores = np.zeros((1, 2))
    out = brute_force.loss(y, scores, future, alpha=0.5, beta=1.0)
    assert out["best_mode"].tolist() == [1]
    assert math.isclose(out["trajectory_loss"], (0.5 * 0.5**2 + 0.0) / 2)  # smooth-L1 mean over (t, c)
    assert math.isclose(out["score_loss"], math.log(2))  # uniform prediction: the cross entropy is log 2
    assert math.isclose(out["loss"], math.log(2) + 0.5 * 0.0625)
    p_gt = np.exp([-5.0, -0.5]) / np.exp([-5.0, -0.5]).sum()
    assert np.allclose(out["soft_targets"], [p_gt])
    g = brute_force.loss_gradients(y, scores, future, alpha=0.5, beta=1.0)
    assert g["trajectory_loss"]["trajectories"][0, 1, 0].tolist() == [0.25, 0.0]  # 0.5 / (2 T B)
    assert not g["trajectory_loss"]["trajectories"][0, 0].any()  # winner takes all
    assert not g["score_loss"]["trajectories"].any()  # the soft targets are labels
    assert np.allclose(g["score_loss"]["scores"], [0.5 - p_gt])
    assert np.allclose(g["loss"]["trajectories"], 0.5 * g["trajectory_loss"]["trajectories"])
    big = brute_force.loss(np.array([[[[3.0, 0.0]]]]), np.zeros((1, 1)), future)  # |x| >= beta: |x| - beta / 2
    assert math.isclose(big["trajectory_loss"], (2.5 + 0.0) / 2)


def test_brute_force_metrics_hand_worked():
    future = np.zeros((1, 2, 2))
    future[0, 1] = [2.0, 0.0]
    y = np.zeros((1, 3, 2, 2))
    y[0, 0, 1] = [2.0, 0.0]  # FDE 0, the best overall, but least probable
    y[0, 1, 1] = [5.0, 0.0]  # FDE 3
    y[0, 2, 0] = [0.0, 1.0]
    y[0, 2, 1] = [2.0, 1.0]  # FDE 1, ADE 1
    p = np.array([[0.2, 0.5, 0.3]])
    out = brute_force.metrics(y, future, p, k=2)  # keeps modes 1 and 2 (by probability)
    assert out["best_mode"].tolist() == [2]
    assert math.isclose(out["minFDE"], 1.0) and math.isclose(out["minADE"], 1.0)
    assert math.isclose(out["best_probability"][0], 0.3 / 0.8)
    assert math.isclose(out["brier-minFDE"], 1.0 + (1 - 0.375) ** 2)
    assert out["MR"] == 0.0
    assert brute_force.metrics(y, future, p, k=6)["best_mode"].tolist() == [0]
    assert brute_force.metrics(y, future, None, k=1)["best_mode"].tolist() == [0]  # without p: the first k
    # exactly 2.0 m is a hit, a hair more a miss
    at = y.copy()
    at[0, :, 1] = [[2.0, 2.0], [2.0, 5.0], [2.0, 2.0 + 2.0**-18]]
    assert brute_force.metrics(at[:, :1], future, None)["miss"].tolist() == [False]
    assert brute_force.metrics(at[:, 2:], future, None)["miss"].tolist() == [True]
    # ties: in probability the submitted order wins (stable sort), in FDE the first mode
    tie_p = np.array([[0.4, 0.4, 0.2]])
    assert brute_force.metrics(y[:, [1, 0, 2]], future, tie_p, k=1)["best_mode"].tolist() == [0]
    twin = np.repeat(y[:, 2:3], 3, axis=1)
    assert brute_force.metrics(twin, future, p, k=6)["best_mode"].tolist() == [1]  # highest p among equals


def test_brute_force_agrees_with_the_reference_on_random_predictions():
    for seed in range(5):
        x = PredictionSpec(3, 7, 9, "realistic", "fde", seed % 2 == 0, seed).build()
        ours, ref = brute_force.loss(x["trajectories"], x["scores"], x["future"]), loss(
            x["trajectories"], x["scores"], x["future"])
        for key in ("loss", "score_loss", "trajectory_loss", "soft_targets", "final_displacement_errors"):
            assert np.allclose(ours[key], ref[key], rtol=1e-12, atol=1e-14), key
        assert np.array_equal(ours["best_mode"], ref["best_mode"])
        for k in (1, 6, 8):
            m_ours = brute_force.metrics(x["trajectories"], x["future"], x["probabilities"], k=k)
            m_ref = evaluate(x["trajectories"], x["future"], x["probabilities"], k=k)
            for key in ("min_ade", "min_fde", "brier_min_fde", "best_probability"):
                assert np.allclose(m_ours[key], m_ref[key], rtol=1e-12, atol=1e-14), key
            assert np.array_equal(m_ours["best_mode"], m_ref["best_mode"])
            assert np.array_equal(m_ours["miss"], m_ref["miss"])


def test_runs_are_reproducible_from_the_seed():
    a = run_suite("reference", checks=["permutation.lanes", "metrics.ties"], seed=3)
    b = run_suite("reference", checks=["permutation.lanes", "metrics.ties"], seed=3)
    assert [(r.name, r.examples, [c.max_abs for c in r.comparisons]) for r in a.results] == \
           [(r.name, r.examples, [c.max_abs for c in r.comparisons]) for r in b.results]


def test_every_check_is_documented_and_every_override_has_a_reason():
    from mmtp.conformance.checks import all_checks
    from mmtp.conformance.tolerances import OVERRIDES

    doc = (REPO / "docs" / "conformance.md").read_text()
    undocumented = [c.name for c in all_checks() if f"`{c.name}`" not in doc]
    assert not undocumented
    assert all(t.reason and t.reason != "default" for t in OVERRIDES.values())


def test_cli_finds_a_factory_in_the_current_folder(tmp_path, monkeypatch, capsys):
    (tmp_path / "my_port.py").write_text(
        "from mmtp.conformance.adapters.reference import ReferenceAdapter\n"
        "def make(config):\n    return ReferenceAdapter(config)\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p not in ("", str(tmp_path))])
    code, out, _ = _cli(capsys, "--impl", "my_port:make", "--check", "determinism", "--quiet")
    assert code == 0 and "verdict: PASSED" in out


def test_an_adapter_instance_runs_on_its_own_configuration():
    adapter = ReferenceAdapter(small_config())
    report = run_suite(adapter, profile="thorough", checks=["determinism.forward"])
    assert report.passed and list(report.configs) == ["small"]
    assert report.results[0].config == "small" and report.implementation == "ReferenceAdapter"
    with pytest.raises(ValueError, match="an adapter instance serves one configuration"):
        run_suite(adapter, configs=["small", "paper"], checks=["determinism.forward"])
    # a failure of an instance (or a factory) is reproduced by the call, not by a CLI line
    broken = broken_adapters.mean_pool(small_config())
    failed = run_suite(broken, checks=["equivalence.outputs"], shrink=False).result("equivalence.outputs")
    assert failed.status == "failed"
    assert failed.reproduce == ("run_suite(BrokenForward, profile='ci', seed=0, checks=['equivalence.outputs'], "
                                "configs=['small'])")


# ---- names: a check's id starts with its module's name -------------------------------------------------

def test_check_ids_are_their_modules_names_and_a_section_selects_its_module():
    from mmtp.conformance.checks import all_checks
    from mmtp.conformance.runner import select

    for check in all_checks():
        assert check.name.split(".")[0] == check.body.__module__.rpartition(".")[2], check.name
    sections = {c.name.split(".")[0] for c in all_checks()}
    assert {"batch_independence", "winner_take_all", "loss", "metrics"} <= sections
    for section in sections:  # `--check <module>` selects exactly the checks defined in that module
        chosen = select([section])
        assert chosen and {c.body.__module__.rpartition(".")[2] for c in chosen} == {section}
    with pytest.raises(ValueError, match="no check matches"):
        select(["wta"])


def test_registering_a_check_outside_its_section_is_refused():
    from mmtp.conformance.checks import base

    def body(ctx, example):
        return []

    body.__module__ = "mmtp.conformance.checks.masking"
    with pytest.raises(ValueError, match="its id must start with 'masking.'"):
        base.register("metrics.misfiled", "misfiled", strategy=None)(body)


def test_the_pytest_entry_uses_the_runners_public_api_only():
    import ast

    tree = ast.parse((REPO / "conformance" / "testing.py").read_text())
    imported = [a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom) for a in node.names]
    assert imported and not [name for name in imported if name.startswith("_")]


def test_compare_reports_finds_every_difference_but_wall_times(tmp_path):
    from mmtp.conformance.compare_reports import differences, main

    old = run_suite("reference", checks=["batch_independence.size", "metrics.ties"], seed=1).to_dict()
    new = run_suite("reference", checks=["batch_independence.size", "metrics.ties"], seed=1).to_dict()
    assert differences(old, new) == []  # the same run twice: only wall times differ, and they are left out
    legacy = json.loads(json.dumps(old))
    legacy["checks"][0]["name"] = "batch.size"
    assert differences(legacy, new) == []  # issue 14's renames
    changed = json.loads(json.dumps(new))
    changed["checks"][1]["comparisons"][0]["max_abs"] += 1e-16
    changed["checks"][0]["status"] = "failed"
    found = differences(old, changed)
    assert any("metrics.ties [small] comparisons" in d for d in found)
    assert any("batch_independence.size [small] status: 'passed' -> 'failed'" in d for d in found)
    (tmp_path / "a.json").write_text(json.dumps(old))
    (tmp_path / "b.json").write_text(json.dumps(changed))
    assert main([str(tmp_path / "a.json"), str(tmp_path / "a.json")]) == 0
    assert main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 1


# ---- an adapter cannot fool the runner (issue 11) ----------------------------------------------------

class _Exits(ReferenceAdapter):
    """forward raises what it is given: SystemExit(0) would make a naive runner exit 0."""

    raised: BaseException = SystemExit(0)

    def forward(self, batch):
        raise self.raised


class _CustomBase(BaseException):
    pass


@pytest.mark.parametrize("raised", [SystemExit(0), SystemExit(None), GeneratorExit(), _CustomBase("boom")])
def test_an_adapter_raising_any_base_exception_fails_its_check(raised):
    adapter = type("Exits", (_Exits,), {"raised": raised})
    report = run_suite(adapter, checks=["equivalence.outputs", "metrics.ties"])
    result = report.result("equivalence.outputs")
    assert result.status == "error" and type(raised).__name__ in result.message
    assert report.result("metrics.ties").status == "passed"  # the run went on
    assert not report.passed and report.exit_code == 1 and report.complete


def test_cli_exits_1_when_forward_raises_systemexit_0(tmp_path, monkeypatch, capsys):
    (tmp_path / "exits_port.py").write_text(
        "from mmtp.conformance.adapters.reference import ReferenceAdapter\n"
        "class Exits(ReferenceAdapter):\n    def forward(self, batch):\n        raise SystemExit(0)\n"
        "def make(config):\n    return Exits(config)\n"
        "def make_exits(config):\n    raise SystemExit(0)\n")
    monkeypatch.chdir(tmp_path)
    code, out, _ = _cli(capsys, "--impl", "exits_port:make", "--check", "equivalence.outputs", "--quiet")
    assert code == 1 and "ERROR: equivalence.outputs" in out and "SystemExit" in out
    assert mmtp_main(["conform", "--impl", "exits_port:make_exits", "--check", "determinism"]) == 2  # a load error
    assert "SystemExit" in capsys.readouterr().err


def test_a_run_that_did_not_complete_never_passes():
    report = run_suite("reference", checks=["determinism.forward"])
    assert report.passed and report.complete
    report.planned = 2  # one check's result missing
    assert not report.complete and not report.passed and report.exit_code == 1
    assert "did not complete" in report.table() and 'type="incomplete"' in report.to_junit_xml()


# ---- JUnit XML and the BLAS thread limit -------------------------------------------------------------

def test_junit_xml_has_one_case_per_check_with_failures_and_skips(tmp_path, capsys):
    import xml.etree.ElementTree as ET

    path = tmp_path / "conformance.xml"
    code, _, _ = _cli(capsys, "--impl", "broken_adapters:miss_threshold_ge", "--check", "metrics.miss_threshold",
                      "--check", "metrics.rigid_invariance", "--check", "winner_take_all.model_gradients",
                      "--quiet", "--junit-xml", str(path))
    assert code == 1
    suite = ET.parse(path).getroot().find("testsuite")
    cases = {c.get("name"): c for c in suite.findall("testcase")}
    assert set(cases) == {"metrics.miss_threshold[small]", "metrics.rigid_invariance[small]",
                          "winner_take_all.model_gradients[small]"}
    assert suite.get("tests") == "3" and suite.get("failures") == "1" and suite.get("skipped") == "1"
    failure = cases["metrics.miss_threshold[small]"].find("failure")
    assert failure is not None and "reproduce: mmtp conform" in failure.text
    assert cases["metrics.rigid_invariance[small]"].find("failure") is None
    assert cases["winner_take_all.model_gradients[small]"].find("skipped") is not None
    assert mmtp_main(["conform", "--impl", "reference", "--junit-xml", str(tmp_path)]) == 2  # a folder


def test_blas_threads_are_limited_and_reported():
    report = run_suite("reference", checks=["determinism.forward"])
    assert report.threads["blas_limit"] == 1
    assert all(pool["num_threads"] == 1 for pool in report.threads["pools"])
    assert report.to_dict()["threads"] == report.threads
    free = run_suite("reference", checks=["determinism.forward"], blas_threads=None)
    assert free.threads["blas_limit"] is None
    with pytest.raises(ValueError, match="blas_threads: expected an int >= 1 or None"):
        run_suite("reference", checks=["determinism.forward"], blas_threads=0)
