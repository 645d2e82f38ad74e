"""`mmtp bench`: the JSON has every field, the derived figures follow from the measured ones,
the targets' verdicts and ranges follow from the figures, a baseline revision runs its own
code, and the FLOP count agrees with torch's own counter. No timing is asserted (timings
belong in benchmarks/results-cpu.json, not in tests)."""

from __future__ import annotations

import json

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from mmtp.benchmarks.baseline import environment, import_root
from mmtp.benchmarks.cli import pooled
from mmtp.benchmarks.flops import FORMULATIONS, flops_per_sample
from mmtp.benchmarks.report import TARGET_NAMES, targets
from mmtp.cli import main
from mmtp.conformance.batches import random_batch
from mmtp.spec import INPUT_KEYS, Config, small_config
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

# A tiny run: the small configuration, batch 4, 64^3 and 128^3 matmuls, parts that take seconds here.
QUICK_PARTS = ("matmul", "forward.reference", "forward.torch_literal", "forward.torch_fast", "latency.torch_fast",
               "train_step", "loader", "encode.scenario")
TIMING_FIELDS = {"median_s", "min_s", "max_s", "repeats", "warmup", "threads", "pools", "part_s", "peak_rss_bytes"}
TARGETS = set(TARGET_NAMES)


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    argv = ["bench", "--quick", "--config", "small", "--batch", "4", "--matmul-sizes", "64,128", "--in-process",
            "--quiet", "--json", str(out)]
    for part in QUICK_PARTS:
        argv += ["--part", part]
    assert main(argv) == 0
    return json.loads(out.read_text())


def test_quick_run_json_has_every_field(quick_run):
    r = quick_run
    assert {"command", "machine", "options", "config", "wall_s", "flops_per_sample", "parts", "derived",
            "targets"} <= set(r)
    assert {"cpu", "cpus", "usable_cpus", "load_before", "load_after", "note", "versions"} <= set(r["machine"])
    assert r["options"]["quick"] is True and r["options"]["batch"] == 4
    assert Config.from_dict(r["config"]) == small_config()
    assert set(r["flops_per_sample"]) == set(FORMULATIONS)
    expected_parts = {"matmul", "forward.reference64", "forward.reference32", "forward.torch_literal64",
                      "forward.torch_literal", "forward.torch_fast", "latency.torch_fast", "train_step", "loader",
                      "encode.scenario"}
    assert set(r["parts"]) == expected_parts  # --quick leaves out forward.torch_compiled
    for name, part in r["parts"].items():
        assert part["status"] in ("ok", "skipped", "not built"), (name, part)
        if part["status"] == "ok":
            assert TIMING_FIELDS <= set(part), name
            assert 0 < part["min_s"] <= part["median_s"] <= part["max_s"], name
            assert part["threads"] == r["options"]["threads"]
        else:
            assert part["reason"], name
    for name in ("forward.torch_literal64", "forward.torch_literal", "forward.torch_fast", "train_step", "loader"):
        assert r["parts"][name]["status"] == "ok", name
    assert r["parts"]["train_step"]["samples_per_s"] == pytest.approx(4 / r["parts"]["train_step"]["median_s"])
    assert {t["name"] for t in r["targets"]} == TARGETS
    for t in r["targets"]:
        assert {"target", "value", "met", "margin", "note"} <= set(t)


def test_derived_figures_follow_from_the_measured_ones(quick_run):
    parts, targets_ = quick_run["parts"], {t["name"]: t for t in quick_run["targets"]}
    matmul = parts["matmul"]
    assert {(r["library"], r["size"]) for r in matmul["rates"]} == {(lib, n) for lib in ("numpy", "torch")
                                                                     for n in (64, 128)}
    for r in matmul["rates"]:
        assert r["gflops"] == pytest.approx(2 * r["size"] ** 3 / r["median_s"] / 1e9)
        assert r["worst_gflops"] <= r["gflops"] <= r["best_gflops"]
    assert matmul["gflops"] == max(r["gflops"] for r in matmul["rates"])  # the peak: the best median
    assert matmul["best_gflops"] == max(r["best_gflops"] for r in matmul["rates"])
    latency = parts["latency.torch_fast"]
    assert targets_["latency"]["value"] == pytest.approx(latency["median_s"] * 1e3)
    assert sorted(targets_["latency"]["range"]) == pytest.approx([latency["min_s"] * 1e3, latency["max_s"] * 1e3])
    flops = 4 * flops_per_sample(small_config(), "fast")["total"]
    rate = flops / parts["forward.torch_fast"]["median_s"] / 1e9
    assert quick_run["derived"]["forward"]["forward.torch_fast"]["gflops"] == pytest.approx(rate)
    assert targets_["rate"]["value"] == pytest.approx(rate / matmul["gflops"])
    for name in ("suite", "onnx_batch", "onnx_latency", "rate_compiled", "latency_predictor", "training"):
        assert targets_[name]["met"] is None, name  # not run: said so, not passed


def test_isolated_part_reports_its_own_peak_memory(tmp_path):
    out = tmp_path / "one.json"
    assert main(["bench", "--config", "small", "--batch", "2", "--part", "forward.reference64", "--repeats", "1",
                 "--slow-repeats", "1", "--quiet", "--json", str(out)]) == 0
    part = json.loads(out.read_text())["parts"]["forward.reference64"]
    assert part["status"] == "ok" and part["peak_rss_bytes"] > 10 * 2**20  # a Python process with NumPy


def _part(seconds: float, spread: float = 0.0, **extra) -> dict:
    return {"status": "ok", "median_s": seconds, "min_s": seconds * (1 - spread), "max_s": seconds * (1 + spread),
            "repeats": 3, **extra}


def test_targets_met_and_missed_by_how_much():
    config = small_config()
    parts = {"forward.torch_fast": _part(1.0, 0.1), "forward.onnx": _part(1.5, 0.1),  # eager 1.5x faster: met
             "forward.torch_compiled": _part(0.5),
             "latency.torch_fast": _part(0.004, 0.5), "latency.onnx": _part(0.002),  # eager 2x slower: missed
             "suite.reference.ci": _part(4.0), "suite.torch.ci": _part(12.0),
             "matmul": _part(1.0, gflops=100.0, library="numpy", size=2048),
             "encode.scenario": _part(0.01, scenarios=1, scenarios_per_s=100.0), "train_step": _part(0.5, 0.2)}
    t = {row["name"]: row for row in targets(parts, config, batch=64)}
    assert t["onnx_batch"]["met"] is True and t["onnx_batch"]["value"] == pytest.approx(1.5)
    assert t["onnx_batch"]["range"] == pytest.approx([1.35 / 1.1, 1.65 / 0.9]) and t["onnx_batch"]["steady"] is True
    assert t["onnx_latency"]["met"] is False and t["onnx_latency"]["margin"] == pytest.approx(0.5)
    assert t["latency"]["met"] is True and t["latency"]["value"] == pytest.approx(4.0)
    assert t["latency"]["steady"] is False  # the slowest call, 6 ms, is over the line
    assert t["suite"]["met"] is False and "torch" in t["suite"]["note"] and t["suite"]["value"] == 12.0
    assert t["encoding"]["met"] is True  # exactly at the target counts as met
    flops = 64 * flops_per_sample(config, "fast")["total"]
    assert t["rate"]["value"] == pytest.approx(flops / 1.0 / 100e9)
    assert t["rate_compiled"]["value"] == pytest.approx(flops / 0.5 / 100e9)
    assert t["latency_predictor"]["met"] is None  # no Predictor measured: not passed
    assert t["training"]["met"] is None and "--baseline" in t["training"]["note"]
    with_base = {row["name"]: row for row in targets(parts, config, batch=64, baseline={
        "train_step": _part(1.1, 0.1), "forward.torch_fast": _part(3.0), "suite.torch.ci": _part(5.0)})}
    assert with_base["training"]["value"] == pytest.approx(2.2) and with_base["training"]["met"] is True
    assert with_base["training"]["range"] == pytest.approx([0.99 / 0.6, 1.21 / 0.4])
    assert with_base["training"]["steady"] is False  # the spreads allow 1.65x
    assert with_base["onnx_batch"]["before"]["value"] == pytest.approx(0.5)  # the baseline's eager against ONNX
    assert with_base["onnx_batch"]["before"]["met"] is False
    assert with_base["suite"]["before"]["value"] == 5.0  # the slowest adapter with the baseline's torch figure
    assert with_base["rate"]["before"]["value"] == pytest.approx(flops / 3.0 / 100e9)


def test_alternating_rounds_pool_into_one_figure():
    rounds = [{"status": "ok", "part": "train_step", "batch": 4, "median_s": 2.0, "min_s": 1.5, "max_s": 3.0,
               "repeats": 3, "part_s": 10.0, "samples_per_s": 2.0},
              {"status": "ok", "part": "train_step", "batch": 4, "median_s": 1.0, "min_s": 0.9, "max_s": 1.2,
               "repeats": 3, "part_s": 5.0, "samples_per_s": 4.0}]
    out = pooled(rounds)
    assert (out["median_s"], out["min_s"], out["max_s"], out["repeats"]) == (1.5, 0.9, 3.0, 6)
    assert out["samples_per_s"] == pytest.approx(4 / 1.5) and len(out["rounds"]) == 2
    failed = {"status": "error", "reason": "x"}
    assert pooled([failed, rounds[1]])["median_s"] == 1.0  # a failed round is left out and listed
    assert pooled([failed])["status"] == "error"


def test_a_baseline_revision_runs_its_own_code(tmp_path):
    """The import root of HEAD: `mmtp` and its sub-packages resolve to the archived files, not
    to this checkout, in a process started the way `run_part_at` starts one."""
    import subprocess
    import sys

    root, commit = import_root("HEAD", tmp_path)
    assert len(commit) == 40
    code = "import mmtp, mmtp.spec, mmtp.benchmarks.parts as p; print(mmtp.__file__); print(mmtp.spec.__file__); print(p.__file__)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=root.parent,
                          env=environment(root), check=True)
    for line in done.stdout.split():
        assert line.startswith(str(root)), line
    with pytest.raises(ValueError, match="not a revision"):
        import_root("no-such-revision-anywhere", tmp_path / "other")


@pytest.mark.parametrize("formulation", ["literal", "fast"])
@pytest.mark.parametrize("config", [small_config(), Config()], ids=["small", "paper"])
def test_flop_count_matches_torch_flop_counter(config, formulation):
    """The count from the layer shapes against torch's own count of the model's matrix products."""
    model = MultiModalTransformer(config, attention=formulation).eval()
    tensors = batch_to_tensors(random_batch(config, 2, seed=0))
    # with autograd recording, the LSTM runs as matrix products the counter sees (in inference it
    # is one fused kernel of the same products, which the counter cannot look into)
    with torch.enable_grad(), FlopCounterMode(display=False) as counter:
        model(*(tensors[k] for k in INPUT_KEYS))
    assert counter.get_total_flops() == 2 * flops_per_sample(config, formulation)["total"]


def test_reference_flop_count_differs_only_in_the_fusion_layer():
    config = Config()
    ref, lit = flops_per_sample(config, "reference"), flops_per_sample(config, "literal")
    assert {k for k in ref if ref[k] != lit[k]} == {"map_encoder", "total"}
    l, w, p, q, e = (config.num_lanes, config.waypoints_per_lane, config.waypoint_hidden,
                     config.lane_attribute_hidden, config.embed_dim)
    # the concatenation [e, g, u] per waypoint versus its split into per-waypoint and per-lane parts
    assert ref["map_encoder"] - lit["map_encoder"] == 2 * l * w * (p + q) * e - 2 * l * (p + q) * e
    with pytest.raises(ValueError, match="formulation"):
        flops_per_sample(config, "folded")
