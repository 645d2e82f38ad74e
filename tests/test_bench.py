"""`mmtp bench`: the JSON has every field, the derived figures follow from the measured ones,
and the FLOP count agrees with torch's own counter. No timing is asserted (timings belong in
benchmarks/results-cpu.json, not in tests)."""

from __future__ import annotations

import json

import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from mmtp.benchmarks.flops import FORMULATIONS, flops_per_sample
from mmtp.benchmarks.report import targets
from mmtp.cli import main
from mmtp.conformance.batches import random_batch
from mmtp.spec import INPUT_KEYS, Config, small_config
from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

# A tiny run: the small configuration, batch 4, a 128^3 matmul, parts that take seconds here.
QUICK_PARTS = ("matmul", "forward.reference", "forward.torch_literal", "forward.torch_fast", "latency.torch_fast",
               "train_step", "loader", "encode.scenario")
TIMING_FIELDS = {"median_s", "min_s", "max_s", "repeats", "warmup", "threads", "pools", "part_s", "peak_rss_bytes"}
TARGETS = {"speedup", "reference", "reference32", "rate", "latency", "suite", "encoding"}


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench") / "bench.json"
    argv = ["bench", "--quick", "--config", "small", "--batch", "4", "--matmul-size", "128", "--in-process",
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
    speedup = parts["forward.torch_literal"]["median_s"] / parts["forward.torch_fast"]["median_s"]
    assert targets_["speedup"]["value"] == pytest.approx(speedup)
    assert targets_["speedup"]["met"] == (speedup >= 6)
    assert targets_["latency"]["value"] == pytest.approx(parts["latency.torch_fast"]["median_s"] * 1e3)
    flops = 4 * flops_per_sample(small_config(), "fast")["total"]
    rate = flops / parts["forward.torch_fast"]["median_s"] / 1e9
    assert quick_run["derived"]["forward"]["forward.torch_fast"]["gflops"] == pytest.approx(rate)
    assert targets_["rate"]["value"] == pytest.approx(rate / parts["matmul"]["gflops"])
    assert targets_["suite"]["met"] is None  # not run: said so, not passed


def test_isolated_part_reports_its_own_peak_memory(tmp_path):
    out = tmp_path / "one.json"
    assert main(["bench", "--config", "small", "--batch", "2", "--part", "forward.reference64", "--repeats", "1",
                 "--slow-repeats", "1", "--quiet", "--json", str(out)]) == 0
    part = json.loads(out.read_text())["parts"]["forward.reference64"]
    assert part["status"] == "ok" and part["peak_rss_bytes"] > 10 * 2**20  # a Python process with NumPy


def _part(seconds: float, **extra) -> dict:
    return {"status": "ok", "median_s": seconds, "min_s": seconds, "max_s": seconds, **extra}


def test_targets_met_and_missed_by_how_much():
    config = small_config()
    parts = {"forward.torch_literal": _part(3.0), "forward.torch_fast": _part(1.0),  # 3x: missed
             "forward.reference64": _part(1.0), "forward.torch_literal64": _part(2.0),  # 0.5x: met with 3x room
             "latency.torch_fast": _part(0.004), "latency.onnx": _part(0.002),
             "suite.reference.ci": _part(4.0), "suite.torch.ci": _part(12.0),
             "matmul": _part(1.0, gflops=100.0), "encode.scenario": _part(0.01, scenarios_per_s=100.0)}
    t = {row["name"]: row for row in targets(parts, config, batch=64)}
    assert t["speedup"]["met"] is False and t["speedup"]["margin"] == pytest.approx(0.5)
    assert t["reference"]["met"] is True and t["reference"]["margin"] == pytest.approx(3.0)
    assert t["reference32"]["met"] is None  # no float32 reference: not measured, not passed
    assert t["latency"]["value"] == pytest.approx(2.0) and "ONNX" in t["latency"]["note"]
    assert t["suite"]["met"] is False and "torch" in t["suite"]["note"] and t["suite"]["value"] == 12.0
    assert t["encoding"]["met"] is True  # exactly at the target counts as met
    rate = 64 * flops_per_sample(config, "fast")["total"] / 1.0 / 1e9 / 100.0
    assert t["rate"]["value"] == pytest.approx(rate) and t["rate"]["met"] == (rate >= 0.4)


@pytest.mark.parametrize("formulation", ["literal", "fast"])
@pytest.mark.parametrize("config", [small_config(), Config()], ids=["small", "paper"])
def test_flop_count_matches_torch_flop_counter(config, formulation):
    """The count from the layer shapes against torch's own count of the model's matrix products."""
    model = MultiModalTransformer(config, attention=formulation).eval()
    tensors = batch_to_tensors(random_batch(config, 2, seed=0))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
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
