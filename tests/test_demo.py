"""`mmtp demo` end to end at a shorter budget (mmtp.demo.QUICK: less training, one section of
the suite): every step runs, summary.json holds what the issue asks, and the trained model
beats constant velocity at K = 6 on the held-out synthetic scenes.

The claim "beats constant velocity" is re-derived here without the demo's or the trainer's
evaluation code: the held-out scenes are regenerated from their seeds, the saved checkpoint
predicts them, and minFDE and constant velocity are written out in NumPy.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_viz import assert_figure_file

from mmtp.cli import build_parser
from mmtp.demo import DEMO_CONFIG, QUICK, run_demo
from mmtp.scenes import EncodingOptions, SceneEncoder, generate_scene, stack_samples
from mmtp.scenes.synthetic import DT, scene_seed
from mmtp.torch_impl.training import load_model

pytestmark = pytest.mark.slow
KEYS = ("minADE", "minFDE", "brier-minFDE", "MR")


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    summary = run_demo(out, size=QUICK, progress=False)
    return out, summary


def held_out_batch(config, size):
    samples = []
    for k in range(size.test_scenes):  # the demo's held-out scenes, from their seeds
        scene = generate_scene(scene_seed(size.seed + 3, k), config.history_steps + config.future_steps,
                               config.history_steps)
        samples.extend(SceneEncoder(scene, config, EncodingOptions(targets="all")).samples())
    return stack_samples(samples), np.stack([s.future for s in samples])


def test_summary_holds_metrics_baselines_agreement_and_verdict(demo):
    out, summary = demo
    written = json.loads((out / "summary.json").read_text())
    metrics = written["metrics"]["argoverse1"]
    for name in ("model", "constant_velocity", "physics"):
        for k in ("K=6", "K=1"):
            assert set(metrics[name][k]) == set(KEYS)
            assert all(np.isfinite(metrics[name][k][q]) and metrics[name][k][q] >= 0 for q in KEYS)
    a = written["agreement"]
    assert a["float32"]["largest"]["max_abs"] < 1e-3 and a["float64"]["largest"]["max_abs"] < 1e-9
    assert set(a["float32"]["outputs"]) >= {"trajectories", "probabilities", "map_attention"}
    assert written["conformance"]["verdict"] == "passed" and written["conformance"]["checks"] == ["determinism"]
    assert json.loads((out / "conformance.json").read_text())["verdict"] == "passed"
    md = (out / "summary.md").read_text()
    assert "passed" in md and "constant_velocity" in md
    for f in written["figures"]:
        assert_figure_file(out / f)
    assert (out / written["training"]["checkpoint"]).is_file()
    assert written["training"]["steps"] == QUICK.epochs * -(-written["scenes"]["train_samples"] // QUICK.batch_size)
    steps = ["scenes", "training", "evaluation", "agreement", "conformance", "report"]  # each step timed, in order
    assert list(written["seconds"]) == list(written["cpu_seconds"]) == steps
    assert all(written["seconds"][k] > 0 and written["cpu_seconds"][k] > 0 for k in steps)
    history = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    assert written["training"]["history"] == history and len(history) == QUICK.epochs


def test_the_trained_model_beats_constant_velocity_at_k6_recomputed_independently(demo):
    out, summary = demo
    model = load_model(out / summary["training"]["checkpoint"])
    config = model.config
    assert config == DEMO_CONFIG
    batch, future = held_out_batch(config, QUICK)
    assert len(future) == summary["metrics"]["samples"]
    import torch

    from mmtp.torch_impl import batch_to_tensors

    with torch.no_grad():  # the trained model's own predictions; the metrics below are written out here
        traj = model.forward_batch(batch_to_tensors(batch))["trajectories"].double().numpy()  # (B, 6, T_f, 2)
    min_fde = np.linalg.norm(traj[:, :, -1] - future[:, None, -1], axis=-1).min(axis=1).mean()
    now = batch["agents"][:, 0, -1]  # (B, 5): x, y, v_x, v_y, heading of the target now
    cv_end = now[:, :2] + now[:, 2:4] * DT * config.future_steps
    cv_fde = np.linalg.norm(cv_end - future[:, -1], axis=-1).mean()
    m = summary["metrics"]["argoverse1"]
    np.testing.assert_allclose(m["model"]["K=6"]["minFDE"], min_fde, rtol=1e-4)
    np.testing.assert_allclose(m["constant_velocity"]["K=6"]["minFDE"], cv_fde, rtol=1e-6)
    assert min_fde < cv_fde, (min_fde, cv_fde)
    assert summary["beats_constant_velocity"] is True


def test_demo_command_line():
    args = build_parser().parse_args(["demo", "--data", "some/path", "--out", "here"])
    assert (args.data, args.out) == ("some/path", "here")
    args = build_parser().parse_args(["demo"])
    assert args.data is None and args.out is None
