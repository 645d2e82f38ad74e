"""`mmtp demo`, run as the README says (no arguments, in a fresh folder), end to end:

- it prints what the README shows, line for line: the README's block of its output is
  compared with this run's, only the times and the output folder's time stamp masked (the
  numbers are deterministic: fixed seeds, one thread; see mmtp.demo);
- summary.json holds the metrics of every predictor at K = 6 and K = 1, the reference/torch
  agreement, the suite's verdict (the whole CI profile), the figures, the step times;
- the trained model beats constant velocity at K = 6 on the held-out synthetic scenes,
  re-derived here without the demo's or the trainer's evaluation code: the held-out scenes
  are regenerated from their seeds, the saved checkpoint predicts them, and minFDE and
  constant velocity are written out in NumPy.

The run is the demo's full size (about 3 CPU minutes): the slow profile.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_viz import assert_figure_file

from mmtp.cli import build_parser
from mmtp.demo import DEMO_CONFIG, DemoSize
from mmtp.scenes import EncodingOptions, SceneEncoder, generate_scene, stack_samples
from mmtp.scenes.synthetic import DT, scene_seed

ROOT = Path(__file__).resolve().parents[1]
KEYS = ("minADE", "minFDE", "brier-minFDE", "MR")
STEPS = ["scenes", "training", "evaluation", "agreement", "conformance", "report"]
FENCE = re.compile(r"^```(\w*)[ \t]*\n(.*?)^```[ \t]*$", re.M | re.S)


def masked(printed: str) -> str:
    """What varies from run to run masked: a time in seconds ('87.5 s', 'in 1013 s') and the
    output folder's time stamp (mmtp-demo-YYYYmmdd-HHMMSS)."""
    printed = re.sub(r"mmtp-demo-\d{8}-\d{6}(?:-\d+)?", "mmtp-demo-<time>", printed)
    return re.sub(r"\b\d+(?:\.\d+)? s\b", "<t> s", printed)


def readme_output() -> str:
    """The README's block of what `mmtp demo` prints (the ```text block starting '[1/6]')."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    found = [body for lang, body in FENCE.findall(text) if lang == "text" and body.startswith("[1/6] ")]
    assert len(found) == 1, f"README.md: expected one ```text block of mmtp demo's output, found {len(found)}"
    return found[0]


def test_masking_keeps_the_numbers_and_hides_the_times():
    line = ("[2/6] training: 10 epochs, 2010 steps in 1013 s (131 s of CPU); best epoch 10 (validation minFDE "
            "1.05 m); mmtp-demo-20250101-101500-2/run/best.pt")
    assert masked(line) == ("[2/6] training: 10 epochs, 2010 steps in <t> s (<t> s of CPU); best epoch 10 "
                            "(validation minFDE 1.05 m); mmtp-demo-<time>/run/best.pt")
    assert masked("3214 training, 612 held-out samples (87.5 s)") == "3214 training, 612 held-out samples (<t> s)"
    assert masked("PASSED (30 passed; 108 s)") == "PASSED (30 passed; <t> s)"
    assert "[1/6] scenes:" in readme_output()


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """`mmtp demo` in a fresh folder, as the README runs it: (output folder, what it printed)."""
    folder = tmp_path_factory.mktemp("demo")
    env = dict(os.environ, MPLBACKEND="Agg")
    done = subprocess.run([sys.executable, "-m", "mmtp", "demo"], cwd=folder, env=env, capture_output=True,
                          text=True, timeout=3600)
    assert done.returncode == 0, done.stdout + done.stderr[-3000:]
    out = folder / done.stdout.strip().splitlines()[-1]
    assert out.is_dir() and out.parent == folder and out.name.startswith("mmtp-demo-"), out
    return out, done.stdout


@pytest.mark.slow
def test_the_readme_shows_what_the_demo_prints(demo):
    import torch

    _, printed = demo
    shown = readme_output()
    assert masked(printed) == masked(shown), (
        f"mmtp demo printed (torch {torch.__version__}, CPU capability "
        f"{torch.backends.cpu.get_cpu_capability()}):\n{printed}\nREADME.md shows:\n{shown}")


@pytest.mark.slow
def test_summary_holds_metrics_baselines_agreement_and_verdict(demo):
    out, _ = demo
    written = json.loads((out / "summary.json").read_text())
    metrics = written["metrics"]["argoverse1"]
    for name in ("model", "constant_velocity", "physics"):
        for k in ("K=6", "K=1"):
            assert set(metrics[name][k]) == set(KEYS)
            assert all(np.isfinite(metrics[name][k][q]) and metrics[name][k][q] >= 0 for q in KEYS)
    a = written["agreement"]
    assert a["float32"]["largest"]["max_abs"] < 1e-3 and a["float64"]["largest"]["max_abs"] < 1e-9
    assert set(a["float32"]["outputs"]) >= {"trajectories", "probabilities", "map_attention"}
    assert written["conformance"]["verdict"] == "passed" and written["conformance"]["checks"] == "all"
    assert json.loads((out / "conformance.json").read_text())["verdict"] == "passed"
    md = (out / "summary.md").read_text()
    assert "passed" in md and "constant_velocity" in md
    for f in written["figures"]:
        assert_figure_file(out / f)
    assert (out / written["training"]["checkpoint"]).is_file()
    size = DemoSize()
    assert written["training"]["steps"] == size.epochs * -(-written["scenes"]["train_samples"] // size.batch_size)
    assert list(written["seconds"]) == list(written["cpu_seconds"]) == STEPS  # each step timed, in order
    assert all(written["seconds"][k] > 0 and written["cpu_seconds"][k] > 0 for k in STEPS)
    assert written["torch_threads"] == size.threads
    history = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    assert written["training"]["history"] == history and len(history) == size.epochs


def held_out_batch(config, size):
    samples = []
    for k in range(size.test_scenes):  # the demo's held-out scenes, from their seeds
        scene = generate_scene(scene_seed(size.seed + 3, k), config.history_steps + config.future_steps,
                               config.history_steps)
        samples.extend(SceneEncoder(scene, config, EncodingOptions(targets="all")).samples())
    return stack_samples(samples), np.stack([s.future for s in samples])


@pytest.mark.slow
def test_the_trained_model_beats_constant_velocity_at_k6_recomputed_independently(demo):
    import torch

    from mmtp.torch_impl import batch_to_tensors
    from mmtp.torch_impl.training import load_model

    out, _ = demo
    summary = json.loads((out / "summary.json").read_text())
    model = load_model(out / summary["training"]["checkpoint"])
    config = model.config
    assert config == DEMO_CONFIG
    batch, future = held_out_batch(config, DemoSize())
    assert len(future) == summary["metrics"]["samples"]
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


def test_demo_command_line(tmp_path):
    data = tmp_path / "logs"
    data.mkdir()
    args = build_parser().parse_args(["demo", "--data", str(data), "--out", "here"])
    assert (args.data, args.out) == (str(data), "here")
    args = build_parser().parse_args(["demo"])
    assert args.data is None and args.out is None
