"""mmtp.torch_impl.training: settings, sample order, baselines, conventions, checkpoints, the
reference on trained weights, city-frame predictions and the submission parquet, the commands."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from mmtp.cli import main
from mmtp.scenes import EncodingOptions, encode_scene, generate_scene, synthetic_samples
from mmtp.scenes.dataset import EncodedDataset, FileGroupedSampler
from mmtp.spec import Config, init_weights, load_weights, small_config
from mmtp.torch_impl.training import (PHYSICS_MODES, PhysicsBaseline, TrainSettings, constant_velocity,
                                      epoch_order, evaluate_predictors, fit_physics_probabilities, load_checkpoint,
                                      load_model, predictions, read_submission, step_batches, train,
                                      write_submission)
from mmtp.torch_impl.training.baselines import turn_rate_trajectory

SMALL = small_config()


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A short run of the small config with validation, through `mmtp train`."""
    root = tmp_path_factory.mktemp("run")
    (root / "small.json").write_text(SMALL.to_json())
    code = main(["train", "--synthetic", "16", "--val-synthetic", "8", "--config", str(root / "small.json"),
                 "--epochs", "2", "--batch-size", "8", "--lr", "1e-3", "--lr-halving-epochs", "1", "--threads", "1",
                 "--out", str(root / "run"), "--plot", "--no-progress"])
    assert code == 0
    return root


@pytest.fixture(scope="module")
def cache(tmp_path_factory, run):
    """A cache of 5 synthetic scenes (every eligible target), written by `mmtp scenes encode`."""
    out = tmp_path_factory.mktemp("cache") / "synthetic"
    assert main(["scenes", "encode", "synthetic", str(out), "--synthetic", "5", "--targets", "all", "--config",
                 str(run / "small.json"), "--no-progress"]) == 0
    return out


# ---- settings ---------------------------------------------------------------------------------
def test_settings_default_to_the_papers_recipe():
    s = TrainSettings().resolve(Config())
    # the paper, Sec. IV-A: Nadam, 1e-4 halved every 20 epochs, clipping at 5, batch 64, 100 epochs, alpha 0.5
    assert (s.learning_rate, s.lr_halving_epochs, s.gradient_clip_norm, s.batch_size, s.epochs, s.loss_alpha) == (
        1e-4, 20, 5.0, 64, 100, 0.5)
    mine = Config(learning_rate=3e-4, batch_size=16)
    assert TrainSettings().resolve(mine).learning_rate == 3e-4
    assert TrainSettings(batch_size=8).resolve(mine).batch_size == 8
    assert [s.learning_rate_at(e) for e in (0, 19, 20, 39, 40)] == [1e-4, 1e-4, 5e-5, 5e-5, 2.5e-5]


def test_settings_round_trip_and_refuse_what_they_do_not_know(tmp_path):
    s = TrainSettings(epochs=3, seed=7, shuffle="uniform", amp="bf16")
    assert TrainSettings.from_json(s.to_json()) == s
    path = tmp_path / "s.json"
    path.write_text(json.dumps({"epochs": 2}))
    assert TrainSettings.from_file(path).epochs == 2
    with pytest.raises(ValueError, match="'lr'"):
        TrainSettings.from_dict({"lr": 1e-3})
    with pytest.raises(ValueError, match="batch_size"):
        TrainSettings(batch_size=0)
    with pytest.raises(ValueError, match="shuffle"):
        TrainSettings(shuffle="random")


def test_the_run_logs_the_halving_learning_rate_and_uses_nadam(run):
    lines = [json.loads(s) for s in (run / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [d["lr"] for d in lines] == [1e-3, 5e-4]  # halved after every epoch, as asked
    for key in ("loss", "score_loss", "trajectory_loss", "val_minFDE_K=6", "val_minFDE_K=1", "val_MR_K=6",
                "val_brier-minFDE_K=6", "samples_per_s", "seconds"):
        assert key in lines[0], key
    assert abs(lines[0]["loss"] - (lines[0]["score_loss"] + 0.5 * lines[0]["trajectory_loss"])) < 1e-5
    ckpt = load_checkpoint(run / "run" / "last.pt")
    assert "momentum_decay" in ckpt.optimizer["param_groups"][0]  # NAdam's own hyperparameter
    assert ckpt.epoch == 2 and ckpt.step == 4 and ckpt.config == SMALL
    settings = json.loads((run / "run" / "settings.json").read_text())
    assert settings["settings"]["learning_rate"] == 1e-3 and settings["settings"]["gradient_clip_norm"] == 5.0
    best = load_checkpoint(run / "run" / "best.pt")
    assert best.metrics["val_minFDE_K=6"] == min(d["val_minFDE_K=6"] for d in lines)
    assert (run / "run" / "learning_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ---- sample order -----------------------------------------------------------------------------
def test_epoch_order_is_the_file_grouped_samplers(cache):
    ds = EncodedDataset(cache)
    assert len(ds.files) == 5 and ds.counts.max() > 1
    for seed, epoch in ((0, 0), (3, 2)):
        sampler = FileGroupedSampler(ds, seed=seed)
        sampler.set_epoch(epoch)
        assert epoch_order(ds.counts, seed, epoch, "files").tolist() == list(sampler)
    assert sorted(epoch_order(ds.counts, 1, 1, "uniform")) == list(range(len(ds)))


@pytest.mark.parametrize("n", [16, 9, 1])
def test_each_step_the_processes_read_the_global_batch_between_them(n):
    order = np.random.default_rng(0).permutation(n)
    single = step_batches(order, 4)
    split = [step_batches(order, 4, rank, 2) for rank in range(2)]
    assert len(split[0]) == len(split[1]) == len(single) == -(-n // 4)
    for k, batch in enumerate(single):
        union = np.concatenate([split[0][k], split[1][k]])
        assert len(split[0][k]) == len(split[1][k])  # equal shares: DDP's mean of means is the global mean
        assert set(batch) <= set(union) and len(union) - len(batch) <= 1  # at most one padded sample
    with pytest.raises(ValueError, match="batch_size"):
        step_batches(order, 5, 0, 2)


# ---- baselines --------------------------------------------------------------------------------
def _state_batch(velocity, yaw_rate=0.0, t_h=4, t_f=30):
    b = len(velocity)
    agents = np.zeros((b, 2, t_h, 5))
    agents[:, 0, -1, 2:4] = velocity
    agents[:, 0, -2, 4] = -yaw_rate * 0.1  # heading one step ago: the target turned by yaw_rate * dt since
    agents[:, 0, -2, 0] = -0.1  # a present row
    return {"agents": agents, "future": np.zeros((b, t_f, 2))}


def test_constant_velocity_and_the_turn_rate_rollout():
    v = np.array([[10.0, 0.0], [3.0, -4.0]])
    traj, prob = constant_velocity(_state_batch(v))
    t = 0.1 * np.arange(1, 31)
    assert traj.shape == (2, 1, 30, 2) and np.all(prob == 1)
    np.testing.assert_allclose(traj[:, 0], v[:, None, :] * t[None, :, None], atol=1e-12)
    # the closed form against a fine Euler integration of x' = s|v| (cos theta, sin theta), theta' = w
    w, s = np.array([0.3, -0.2]), 0.8
    closed = turn_rate_trajectory(np.zeros((2, 2)), v, w, s, 30)
    dt, pos, theta = 1e-4, np.zeros((2, 2)), np.arctan2(v[:, 1], v[:, 0])
    speed = s * np.hypot(v[:, 0], v[:, 1])
    euler = []
    for step in range(1, 30001):
        mid = theta + 0.5 * w * dt
        pos = pos + dt * speed[:, None] * np.stack([np.cos(mid), np.sin(mid)], -1)
        theta = theta + w * dt
        if step % 1000 == 0:
            euler.append(pos)
    np.testing.assert_allclose(closed, np.stack(euler, 1), atol=1e-6)


def test_physics_modes_and_their_fitted_probabilities():
    batch = _state_batch(np.array([[8.0, 0.0]] * 7), yaw_rate=0.2)
    traj, prob = PhysicsBaseline()(batch)
    assert traj.shape == (7, 6, 30, 2) and np.allclose(prob, 1 / 6)
    np.testing.assert_allclose(traj[:, 0], constant_velocity(batch)[0][:, 0])  # mode 0 is constant velocity
    names = [m[0] for m in PHYSICS_MODES]
    left = names.index("left")
    batch["future"] = traj[:, left]  # every sample took the left turn
    p = fit_physics_probabilities([batch])
    np.testing.assert_allclose(p, [(1 + 7 * (m == left)) / (7 + 6) for m in range(6)])
    with pytest.raises(ValueError, match="probabilities"):
        PhysicsBaseline(np.ones(6))


# ---- conventions and the submission reader ---------------------------------------------------
def test_argoverse2_scores_modes_in_the_readers_order(tmp_path):
    """Two modes with the same FDE: Argoverse 2 takes the first in the order the reader builds
    (descending probability), whatever order they were submitted in."""
    future = np.cumsum(np.ones((1, 60, 2)), axis=1)
    same = future[:, None].repeat(2, axis=1) + np.array([0.0, 1.0])  # both 1 m off at every step
    probabilities = np.array([[0.3, 0.7]])
    record = {"scenario_id": "s", "track_id": "t", "current_step": 49, "probabilities": probabilities[0],
              "trajectories": same[0]}
    write_submission([record], tmp_path / "sub.parquet")
    traj_read, prob_read = read_submission(tmp_path / "sub.parquet")["s"]["t"]
    assert prob_read.tolist() == [0.7, 0.3]
    expected_brier = 1.0 + (1 - prob_read[0]) ** 2  # first minimum in the reader's order: p = 0.7
    data = [s for s in synthetic_samples(Config(history_steps=20, future_steps=60), 1, 0)]
    data[0].future[...] = future[0]
    out = evaluate_predictors({"m": lambda b: (same, probabilities)}, data, Config(history_steps=20, future_steps=60),
                              conventions=("argoverse2", "argoverse1"), ks=(6,))
    assert out["argoverse2"]["m"]["K=6"]["brier-minFDE"] == pytest.approx(expected_brier)
    assert out["argoverse2"]["m"]["K=6"]["brier-minFDE"] != pytest.approx(1.0 + (1 - 0.3) ** 2)  # submitted order


def test_submission_parquet_schema(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(0)
    records = []
    for k in range(3):
        p = rng.random(6).astype(np.float32).astype(np.float64)
        records.append({"scenario_id": f"s{k}", "track_id": "42", "current_step": 49, "probabilities": p / p.sum(),
                        "trajectories": rng.normal(size=(6, 60, 2)) * 1000})
    assert write_submission(records, tmp_path / "s.parquet") == 3
    table = pq.read_table(tmp_path / "s.parquet")
    # av2's SUBMISSION_COL_NAMES, one row per mode, per-track probabilities summing to 1
    assert table.column_names == ["scenario_id", "track_id", "probability", "predicted_trajectory_x",
                                  "predicted_trajectory_y"]
    assert table.schema.field("predicted_trajectory_x").type == pa.list_(pa.float64())
    assert table.num_rows == 18
    d = table.to_pydict()
    for k in range(3):
        rows = [i for i, s in enumerate(d["scenario_id"]) if s == f"s{k}"]
        assert np.isclose(sum(d["probability"][i] for i in rows), 1.0)
        assert all(len(d["predicted_trajectory_x"][i]) == 60 for i in rows)
        written = np.array([d["predicted_trajectory_y"][i] for i in rows])
        assert np.array_equal(written, records[k]["trajectories"][..., 1])
    with pytest.raises(ValueError, match="60 future steps"):
        write_submission([dict(records[0], trajectories=records[0]["trajectories"][:, :30])], tmp_path / "x.parquet")
    with pytest.raises(ValueError, match="predicted twice"):
        write_submission([records[0], records[0]], tmp_path / "x.parquet")


# ---- the city frame ---------------------------------------------------------------------------
def _oracle(samples):
    """A predictor returning each sample's own float64 future (looked up by its provenance)."""
    table = {(s.scene_id, s.target_id, s.current_step): np.asarray(s.future, np.float64) for s in samples}

    def predict(batch):
        futures = [table[(sid, tid, int(c))] for sid, tid, c in
                   zip(batch["scene_id"], batch["target_id"], batch["current_step"])]
        return np.stack(futures)[:, None], np.ones((len(futures), 1))

    return predict


def test_predictions_return_to_the_city_frame_of_the_raw_tracks():
    config = Config(history_steps=20, future_steps=30)
    scene = generate_scene(11, 50, 20)
    samples = encode_scene(scene, config, EncodingOptions(targets="all"))
    assert len(samples) > 2
    for record, s in zip(predictions(_oracle(samples), samples, config), samples):
        row = scene.tracks.ids.index(s.target_id)
        raw = scene.tracks.states[row, s.current_step + 1: s.current_step + 31, :2]
        assert np.abs(record["trajectories"][0] - raw).max() < 1e-6  # raw rows are ~3 km from the origin
        assert record["track_id"] == s.target_id and record["scenario_id"] == scene.scene_id


def _argoverse2_dir() -> Path:
    value = os.environ.get("MMTP_ARGOVERSE2_DIR")
    if not value:
        pytest.skip("MMTP_ARGOVERSE2_DIR is not set (the variable only: set it to the folder of the real Argoverse 2 samples to run this test)")
    return Path(value)


@pytest.mark.argoverse
def test_submission_round_trip_against_the_raw_scenario_rows(tmp_path):
    import pyarrow.parquet as pq

    from mmtp.scenes import load_scenario, windows_config

    folder = next((_argoverse2_dir() / "scenarios").iterdir())
    config = windows_config("av2")
    samples = encode_scene(load_scenario(folder), config)  # the focal track at step 49, 60 steps ahead
    assert len(samples) == 1
    write_submission(predictions(_oracle(samples), samples, config), tmp_path / "sub.parquet")
    (scenario_id, tracks), = read_submission(tmp_path / "sub.parquet").items()
    (track_id, (traj, prob)), = tracks.items()
    raw = pq.read_table(next(folder.glob("scenario_*.parquet")),
                        columns=["track_id", "timestep", "position_x", "position_y", "focal_track_id",
                                 "scenario_id"]).to_pydict()
    assert scenario_id == raw["scenario_id"][0] and track_id == raw["focal_track_id"][0]
    rows = sorted((t, x, y) for tid, t, x, y in zip(raw["track_id"], raw["timestep"], raw["position_x"],
                                                    raw["position_y"]) if tid == track_id and t >= 50)
    assert [r[0] for r in rows] == list(range(50, 110))
    assert np.abs(traj[0] - np.array([r[1:] for r in rows])).max() < 1e-6 and prob.tolist() == [1.0]


# ---- checkpoints, exported weights, the reference --------------------------------------------
class _NotWeights:
    pass


def test_checkpoints_refuse_other_configurations_and_anything_but_weights(run, tmp_path):
    path = run / "run" / "last.pt"
    with pytest.raises(ValueError, match="embed_dim"):
        load_checkpoint(path, SMALL.replace(embed_dim=32))
    evil = tmp_path / "evil.pt"
    torch.save({"format": "mmtp-checkpoint", "obj": _NotWeights()}, evil)
    with pytest.raises(ValueError, match="not a readable mmtp checkpoint"):
        load_checkpoint(evil)
    torn = tmp_path / "torn.pt"
    torn.write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError, match="torn.pt"):
        load_checkpoint(torn)
    assert not [p.name for p in (run / "run").iterdir() if ".tmp-" in p.name]  # temporaries renamed away


def test_reference_agrees_with_torch_on_trained_weights(run, tmp_path):
    from mmtp.reference import forward
    from mmtp.scenes import synthetic_batch

    assert main(["export-weights", str(run / "run" / "best.pt"), str(tmp_path / "w.npz")]) == 0
    weights, config = load_weights(tmp_path / "w.npz")
    assert config == SMALL
    start = init_weights(SMALL, 0)
    assert max(float(np.abs(weights[n] - start[n]).max()) for n in weights) > 1e-3  # trained, not initial
    batch = synthetic_batch(SMALL, 6, seed=5)
    ref = forward(weights, batch, SMALL)
    for dtype, tolerance in ((torch.float64, 1e-10), (torch.float32, 1e-5)):
        for source in (run / "run" / "best.pt", tmp_path / "w.npz"):
            model = load_model(source, dtype=dtype)
            x = {k: torch.as_tensor(v) for k, v in batch.items() if k != "future"}
            with torch.no_grad():
                out = model(x["agents"].to(dtype), x["agents_mask"], x["lanes"].to(dtype), x["lane_attributes"],
                            x["lanes_mask"])
            for key in ("trajectories", "probabilities", "scores"):
                gap = np.abs(out[key].double().numpy() - ref[key]).max() / np.abs(ref[key]).max()
                assert gap <= tolerance, (dtype, source.name, key, gap)


# ---- the commands -----------------------------------------------------------------------------
def test_evaluate_and_predict_commands(run, cache, tmp_path, capsys):
    capsys.readouterr()
    assert main(["evaluate", str(run / "run" / "best.pt"), str(cache), "--train", str(cache), "--json",
                 "--convention", "both", "--no-progress"]) == 0
    results = json.loads(capsys.readouterr().out)
    n = len(EncodedDataset(cache))
    assert results["samples"] == n
    for convention in ("argoverse1", "argoverse2"):
        for name in ("model", "constant_velocity", "physics"):
            for k in ("K=6", "K=1"):
                assert set(results[convention][name][k]) == {"minADE", "minFDE", "brier-minFDE", "MR"}
    cv = results["argoverse1"]["constant_velocity"]
    assert cv["K=6"] == cv["K=1"]  # one mode
    assert main(["evaluate", str(run / "run" / "best.pt"), str(cache), "--no-progress"]) == 0
    table = capsys.readouterr().out
    assert "constant_velocity" in table and "physics" in table and "uniform" in table
    assert main(["predict", str(run / "run" / "best.pt"), str(cache), str(tmp_path / "p.jsonl")]) == 0
    lines = [json.loads(s) for s in (tmp_path / "p.jsonl").read_text().splitlines()]
    assert len(lines) == n and np.isclose(sum(lines[0]["probabilities"]), 1.0)
    assert np.shape(lines[0]["trajectories"]) == (SMALL.num_modes, SMALL.future_steps, 2)


def test_commands_name_what_is_wrong(run, tmp_path, capsys):
    assert main(["train", "--out", str(tmp_path / "x")]) == 2
    assert "--synthetic" in capsys.readouterr().err
    assert main(["evaluate", str(tmp_path / "missing.pt"), str(tmp_path)]) == 2
    assert "missing.pt" in capsys.readouterr().err
    assert main(["train", "--synthetic", "4", "--out", str(run / "run"), "--config", str(run / "small.json"),
                 "--batch-size", "4", "--resume", "--no-progress"]) == 2  # other settings than the checkpoint's
    assert "batch_size" in capsys.readouterr().err


def test_train_and_predict_help_state_the_contracts_recipe_and_windows(monkeypatch):
    """The recipe's defaults and the av2 horizon in --help are read from the contract (PAPER,
    WINDOWS), not written into the command line: other values there show up in the help."""
    import argparse
    import importlib

    import mmtp.spec
    import mmtp.training_cli as training_cli

    def helps():
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers()
        training_cli.register(sub)
        return {name: " ".join(p.format_help().split()) for name, p in sub.choices.items()}

    other = Config(epochs=7, batch_size=3, learning_rate=0.0042, lr_halving_epochs=11, gradient_clip_norm=2.5,
                   loss_alpha=0.75, dropout=0.3)
    monkeypatch.setattr(mmtp.spec, "PAPER", other)
    monkeypatch.setattr(mmtp.spec, "WINDOWS", {**mmtp.spec.WINDOWS, "av2": (50, 61)})
    try:
        importlib.reload(training_cli)
        text = helps()
    finally:
        monkeypatch.undo()
        importlib.reload(training_cli)
    for flag, value in (("--epochs", "7"), ("--batch-size", "3"), ("--lr", "0.0042"), ("--lr-halving-epochs", "11"),
                        ("--clip", "2.5"), ("--alpha", "0.75"), ("--dropout", "0.3")):
        assert f"the paper's {value})" in text["train"].split(f"{flag} ")[-1].split(" --")[0], flag
    assert "T_f != 61" in text["predict"]
    assert "the paper's 100)" in helps()["train"]  # and back to the paper's own


def test_a_new_run_does_not_overwrite_an_old_one(run, capsys):
    assert main(["train", "--synthetic", "4", "--out", str(run / "run"), "--config", str(run / "small.json"),
                 "--no-progress"]) == 2
    assert "already holds a run" in capsys.readouterr().err


def test_a_consolidated_folder_holds_the_caches_samples_in_order(cache, run, tmp_path):
    from mmtp.scenes.consolidated import ConsolidatedDataset

    assert main(["consolidate", str(cache), str(cache), str(tmp_path / "c")]) == 0  # the same cache twice
    merged = ConsolidatedDataset(tmp_path / "c")
    plain = EncodedDataset(cache)
    assert len(merged) == 2 * len(plain)
    for i in list(range(len(plain))) + [len(plain), 2 * len(plain) - 1]:
        a, b = merged[i], plain[i % len(plain)]
        assert a.keys() == b.keys()
        for key in a:
            assert np.array_equal(a[key], b[key]) if isinstance(b[key], np.ndarray) else a[key] == b[key], key
    assert main(["consolidate", str(cache), str(tmp_path / "c")]) == 2  # never over an existing folder
    with pytest.raises(ValueError, match="num_lanes"):
        ConsolidatedDataset(tmp_path / "c", config=SMALL.replace(num_lanes=9))
    # the trainer reads it like a cache folder
    out = train(SMALL, TrainSettings(epochs=1, batch_size=16, threads=1), str(tmp_path / "c"), progress=False)
    assert out.step == -(-len(merged) // 16)


@pytest.mark.argoverse
def test_evaluate_on_a_shared_sensor_log_prints_the_model_and_both_baselines(run, tmp_path, capsys):
    log = sorted((_argoverse2_dir() / "sensor_logs").iterdir())[0]
    cache = tmp_path / "log"
    assert main(["scenes", "encode", str(log), str(cache), "--config", str(run / "small.json"), "--stride", "20",
                 "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(run / "run" / "best.pt"), str(cache), "--train", str(cache), "--no-progress"]) == 0
    rows = [line.split() for line in capsys.readouterr().out.splitlines()]
    table = {(r[1], r[2]): [float(v) for v in r[3:7]] for r in rows if len(r) == 7 and r[0] == "argoverse1"}
    assert set(table) == {(p, k) for p in ("model", "constant_velocity", "physics") for k in ("6", "1")}
    assert all(np.isfinite(v).all() and v[3] <= 1 for v in table.values())
    assert rows[-1][0] == str(len(EncodedDataset(cache)))  # "N samples; ..."


def test_bf16_autocast_trains_and_cuda_is_refused_where_there_is_none():
    """The bf16 path runs (on the CPU here: CUDA was never available to this project)."""
    from mmtp.torch_impl.training.settings import TrainSettings as S

    data = synthetic_samples(SMALL, 8, 0)
    result = train(SMALL, S(epochs=1, batch_size=4, amp="bf16", learning_rate=1e-3, threads=1), data, progress=False)
    start = init_weights(SMALL, 0)
    trained = result.model.canonical_weights()
    assert all(np.isfinite(trained[n]).all() for n in trained)
    assert max(float(np.abs(trained[n] - start[n]).max()) for n in trained) > 1e-4
    assert S(amp="auto").uses_bf16(torch.device("cpu")) is False and S(amp="bf16").uses_bf16(torch.device("cpu"))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA device"):
            train(SMALL, S(epochs=1, device="cuda"), data, progress=False)
