"""`TrainState` and the checkpoint file: format-1 files written by an earlier trainer stay
readable and resumable, a checkpoint round-trips every field (the weights' average included) and
the RNGs, new checkpoints hold format 1's entries and the average's two, metrics.jsonl keeps its
keys and adds the score head's two, and a run stopped at max_steps resumes bit-identical to one
never stopped (in process, beside the SIGKILL test of test_training_resume.py).

The format-1 folder (tests/data/checkpoint_v1, README there) was written before `TrainState`:
its expected numbers are that trainer's, not this one's.
"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from mmtp.cli import main
from mmtp.scenes import synthetic_samples
from mmtp.spec import load_weights, small_config
from mmtp.torch_impl.training import TrainSettings, load_checkpoint, load_model, train
from mmtp.torch_impl.training.state import TrainState

V1 = Path(__file__).parent / "data" / "checkpoint_v1"
SMALL = small_config()
# the run of the format-1 folder (its README): mmtp train --synthetic 12 --val-synthetic 6 ...
V1_SETTINGS = TrainSettings(epochs=2, batch_size=4, learning_rate=1e-3, threads=1)
V1_ARGS = ["--synthetic", "12", "--val-synthetic", "6", "--config", "small", "--epochs", "2", "--batch-size", "4",
           "--lr", "1e-3", "--threads", "1", "--no-progress"]
# metrics.jsonl's keys, in order: a file format users read, written out here rather than built
V1_LINE_KEYS = ["epoch", "step", "lr", "loss", "score_loss", "trajectory_loss", "train_minFDE_all_modes", "samples",
                "seconds", "samples_per_s",
                "val_minADE_K=6", "val_minFDE_K=6", "val_brier-minFDE_K=6", "val_MR_K=6",
                "val_minADE_K=1", "val_minFDE_K=1", "val_brier-minFDE_K=1", "val_MR_K=1", "val_seconds", "best_epoch"]
# today's lines: format 1's keys in the same order, the score head's two and the selection value added
LINE_KEYS = ["epoch", "step", "lr", "loss", "score_loss", "trajectory_loss", "train_minFDE_all_modes", "samples",
             "seconds", "samples_per_s", "soft_target_entropy", "best_mode_probability",
             "val_minADE_K=6", "val_minFDE_K=6", "val_brier-minFDE_K=6", "val_MR_K=6",
             "val_minADE_K=1", "val_minFDE_K=1", "val_brier-minFDE_K=1", "val_MR_K=1", "val_selection", "val_seconds",
             "best_epoch"]
V1_ENTRIES = {"format", "version", "config", "settings", "encoding", "model", "optimizer", "scheduler", "rng",
              "sampler", "epoch", "step", "running", "best_min_fde", "best_epoch", "metrics"}
ENTRIES = V1_ENTRIES | {"ema", "ema_updates"}  # format 2
# what a format-1 run did for the settings it did not have: no average, plain selection, no augmentation,
# no initial weights, the paper's soft targets
V1_MISSING_SETTINGS = {"ema_decay": 0.0, "selection": "plain", "mirror_probability": 0.0, "heading_noise": 0.0,
                       "init": "", "score_temperature": 1.0}
TIMING = ("seconds", "samples_per_s", "val_seconds")


def _lines(path):
    return [json.loads(s) for s in Path(path).read_text().splitlines() if s.strip()]


def _raw(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def _structure(value):
    """The nesting, keys, types and tensor shapes of a checkpoint entry, without its numbers."""
    if isinstance(value, dict):
        return {k: _structure(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [type(value).__name__, [_structure(v) for v in value[:3]], len(value) if len(value) > 3 else None]
    if isinstance(value, torch.Tensor):
        return ("tensor", str(value.dtype), tuple(value.shape))
    return type(value).__name__


def _same_tensors(a: dict, b: dict) -> list[str]:
    """The keys whose tensors differ (bit for bit) between two state_dicts."""
    assert a.keys() == b.keys()
    return [k for k in a if not torch.equal(a[k], b[k])]


# ---- format-1 files, written by the trainer before TrainState ------------------------------------
def test_format_1_checkpoints_read_as_they_were_written():
    last, best = load_checkpoint(V1 / "last.pt", SMALL), load_checkpoint(V1 / "best.pt")
    assert (last.epoch, last.step, last.sampler) == (1, 4, {"seed": 0, "epoch": 1, "batch_in_epoch": 1})
    assert list(last.running) == ["loss", "score_loss", "trajectory_loss", "min_fde", "samples", "seconds"]
    assert last.running["samples"] == 4 and last.metrics == {}  # one batch of 4 into epoch 1, mid-epoch
    (line,) = _lines(V1 / "metrics.jsonl")
    assert list(line) == V1_LINE_KEYS
    assert (best.epoch, best.step, best.best_epoch, best.metrics) == (1, 3, 0, line)
    assert last.best_min_fde == best.best_min_fde == line["val_minFDE_K=6"] and last.best_epoch == 0
    written = json.loads((V1 / "settings.json").read_text())["settings"]
    assert set(written).isdisjoint(V1_MISSING_SETTINGS)
    assert last.settings == {**written, **V1_MISSING_SETTINGS}
    assert last.ema == {} and last.served_weights is last.model
    assert last.config == best.config == SMALL


def test_format_1_checkpoints_serve_evaluate_and_export_weights(tmp_path, capsys):
    model = load_model(V1 / "best.pt")
    assert _same_tensors(model.state_dict(), load_checkpoint(V1 / "best.pt").model) == []
    assert main(["export-weights", str(V1 / "best.pt"), str(tmp_path / "w.npz")]) == 0
    weights, config = load_weights(tmp_path / "w.npz")
    assert config == SMALL
    canonical = model.canonical_weights()
    assert all(np.array_equal(weights[n], canonical[n]) for n in canonical)
    cache = tmp_path / "cache"
    assert main(["scenes", "encode", "synthetic", str(cache), "--synthetic", "2", "--config", "small",
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(V1 / "best.pt"), str(cache), "--json", "--no-progress"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert results["samples"] > 0 and np.isfinite(results["argoverse1"]["model"]["K=6"]["minFDE"])


def test_a_format_1_run_resumes_where_it_stopped(tmp_path):
    run = tmp_path / "run"
    shutil.copytree(V1, run, ignore=shutil.ignore_patterns("README.md", "uninterrupted_metrics.jsonl"))
    assert main(["train", *V1_ARGS, "--out", str(run), "--resume"]) == 0
    lines, earlier = _lines(run / "metrics.jsonl"), _lines(V1 / "metrics.jsonl")
    assert [d["epoch"] for d in lines] == [0, 1] and [d["step"] for d in lines] == [3, 6]
    assert lines[0] == earlier[0]  # the finished epoch's line, kept as the earlier trainer wrote it
    assert load_checkpoint(run / "last.pt").step == 6
    # the earlier trainer's uninterrupted run of the same command: the same epoch-1 numbers. Within
    # float tolerance, as other CPUs may round the epoch already in the file differently; a wrong
    # restore (optimiser moments, dropout masks, sampler position) moves them by far more.
    straight = _lines(V1 / "uninterrupted_metrics.jsonl")[1]
    for key in V1_LINE_KEYS:
        if key not in TIMING:
            np.testing.assert_allclose(lines[1][key], straight[key], rtol=1e-5, err_msg=key)


def test_new_checkpoints_hold_the_entries_of_format_1_and_the_average(tmp_path):
    assert main(["train", *V1_ARGS, "--shuffle", "files", "--out", str(tmp_path / "run"), "--max-steps", "4"]) == 0
    added_running = {"soft_target_entropy", "best_mode_probability"}
    for name in ("last.pt", "best.pt"):
        old, new = _raw(V1 / name), _raw(tmp_path / "run" / name)
        assert set(new) == ENTRIES and (new["format"], new["version"]) == ("mmtp-checkpoint", 2)
        same = V1_ENTRIES - {"version", "settings", "running", "metrics"}
        assert {k: _structure(new[k]) for k in same} == {k: _structure(old[k]) for k in same}, name
        assert set(new["running"]) == set(old["running"]) | added_running
        assert json.loads(new["config"]) == {**json.loads(old["config"]), "score_temperature": 1.0}  # a new field
        assert json.loads(new["settings"]) == {**json.loads(old["settings"]), **{
            "ema_decay": 0.999, "selection": "stratified", "mirror_probability": 0.0, "heading_noise": 0.0,
            "init": "", "score_temperature": 1.0}}  # today's defaults for what format 1 lacked
        assert _structure(new["ema"]) == _structure(new["model"]) and new["ema_updates"] == new["step"]
        assert list(json.loads(new["metrics"])) == (LINE_KEYS if json.loads(old["metrics"]) else [])
    assert list(_lines(tmp_path / "run" / "metrics.jsonl")[0]) == LINE_KEYS


# ---- TrainState <-> checkpoint ---------------------------------------------------------------------
def _state_after_steps(tmp_path, steps: int) -> TrainState:
    """The state of a run `steps` optimiser steps in (epochs of 3 steps), restored from its last.pt."""
    train(SMALL, V1_SETTINGS.replace(max_steps=steps), synthetic_samples(SMALL, 12, 0), out_dir=tmp_path / "run",
          progress=False)
    state = TrainState.fresh(SMALL, V1_SETTINGS.resolve(SMALL), [], torch.device("cpu"), torch.float32)
    state.restore(load_checkpoint(tmp_path / "run" / "last.pt", SMALL))
    return state


def test_a_checkpoint_round_trips_every_field_and_the_rngs(tmp_path):
    state = _state_after_steps(tmp_path, 2)
    assert state.optimizer.state_dict()["state"]  # NAdam's moments are there to round-trip
    state.epoch, state.batch_in_epoch, state.step, state.best_min_fde, state.best_epoch = 3, 2, 11, 1.25, 1
    state.running = {**state.running, "loss": 7.5, "samples": 8.0}
    state.encoding = [{"cache": "a", "stride": 4}]
    state.save(tmp_path / "a.pt")
    draws = (random.random(), np.random.rand(3).tolist(), torch.rand(3))  # what follows the save
    random.seed(99)  # the generators move on elsewhere
    np.random.seed(99)
    torch.manual_seed(99)
    again = TrainState.fresh(SMALL, V1_SETTINGS.resolve(SMALL), [{"cache": "a", "stride": 4}], torch.device("cpu"),
                             torch.float32)
    again.restore(load_checkpoint(tmp_path / "a.pt", SMALL))
    assert (random.random(), np.random.rand(3).tolist()) == draws[:2] and torch.equal(torch.rand(3), draws[2])
    assert (again.epoch, again.batch_in_epoch, again.step, again.best_min_fde, again.best_epoch) == (3, 2, 11, 1.25, 1)
    assert again.running == state.running and again.encoding == state.encoding
    assert _same_tensors(again.model.state_dict(), state.model.state_dict()) == []
    assert int(state.ema.n_averaged) == 2 and int(again.ema.n_averaged) == 2  # the average of both steps
    assert _same_tensors(again.served_model.state_dict(), state.served_model.state_dict()) == []
    assert _same_tensors(state.served_model.state_dict(), state.model.state_dict())  # it is not the weights
    assert again.scheduler.state_dict() == state.scheduler.state_dict()
    moments, restored = state.optimizer.state_dict(), again.optimizer.state_dict()
    assert moments["param_groups"] == restored["param_groups"]
    assert all(_same_tensors(moments["state"][i], restored["state"][i]) == [] for i in moments["state"])
    again.save(tmp_path / "b.pt")
    a, b = _raw(tmp_path / "a.pt"), _raw(tmp_path / "b.pt")
    assert {k: v for k, v in a.items() if k not in ("model", "ema", "optimizer", "rng")} == {
        k: v for k, v in b.items() if k not in ("model", "ema", "optimizer", "rng")}
    assert _same_tensors(a["model"], b["model"]) == [] and _same_tensors(a["ema"], b["ema"]) == []


def test_a_resume_refuses_other_settings_and_names_them(tmp_path):
    state = _state_after_steps(tmp_path, 1)
    state.save(tmp_path / "a.pt")
    other = TrainState.fresh(SMALL, V1_SETTINGS.replace(loss_alpha=0.25, epochs=9).resolve(SMALL), [],
                             torch.device("cpu"), torch.float32)
    with pytest.raises(ValueError, match=r"loss_alpha.*\(given, checkpoint\)") as caught:
        other.restore(load_checkpoint(tmp_path / "a.pt"))
    assert "epochs" not in str(caught.value)  # a resumed run may run longer


# ---- max_steps: stop mid-epoch, report, resume -----------------------------------------------------
def test_a_run_stopped_at_max_steps_reports_its_best_epoch_and_resumes_bit_identical(tmp_path):
    data, val = synthetic_samples(SMALL, 12, 0), synthetic_samples(SMALL, 6, 1)
    straight = train(SMALL, V1_SETTINGS, data, val, out_dir=tmp_path / "straight", progress=False)
    stopped = train(SMALL, V1_SETTINGS.replace(max_steps=5), data, val, out_dir=tmp_path / "run", progress=False)
    assert stopped.stopped_early and (stopped.step, stopped.epoch) == (5, 1)
    assert (stopped.best_epoch, stopped.best_min_fde) == (0, straight.history[0]["val_selection"])
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert (ckpt.step, ckpt.sampler["batch_in_epoch"]) == (5, 2)
    resumed = train(SMALL, V1_SETTINGS, data, val, out_dir=tmp_path / "run", progress=False, resume=True)
    assert not resumed.stopped_early and resumed.step == straight.step == 6
    assert _same_tensors(resumed.model.state_dict(), straight.model.state_dict()) == []
    moments = [load_checkpoint(tmp_path / name / "last.pt").optimizer["state"] for name in ("run", "straight")]
    assert all(_same_tensors(moments[0][i], moments[1][i]) == [] for i in moments[1])
    strip = [{k: v for k, v in d.items() if k not in TIMING} for d in _lines(tmp_path / "run" / "metrics.jsonl")]
    assert strip == [{k: v for k, v in d.items() if k not in TIMING} for d in straight.history]
