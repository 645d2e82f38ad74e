"""The training choices beyond the paper's recipe: the uniform order by default (cache files of many
samples read once, into memory), the weights' moving average (its equation, what checkpoints
serve), starting from given weights, best.pt by a speed-stratified validation, augmentation that
resumes bit-identical, and the score head's diagnostics in metrics.jsonl."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from mmtp.cli import main
from mmtp.scenes import synthetic_samples
from mmtp.spec import Config, small_config
from mmtp.torch_impl.training import TrainSettings, evaluate_predictors, load_checkpoint, load_model, train
from mmtp.torch_impl.training import data as data_module
from mmtp.torch_impl.training.data import as_dataset, batch_loader, epoch_order, step_batches
from mmtp.torch_impl.training.evaluate import SPEED_STRATA, stratified_metric
from mmtp.torch_impl.training.state import TrainState

SMALL = small_config()
QUICK = TrainSettings(epochs=2, batch_size=4, learning_rate=1e-3, threads=1)


def _tensors_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A cache of 4 synthetic scenes, every eligible target: files of several samples each."""
    out = tmp_path_factory.mktemp("cache") / "synthetic"
    assert main(["scenes", "encode", "synthetic", str(out), "--synthetic", "4", "--targets", "all", "--config",
                 "small", "--no-progress"]) == 0
    return out


# ---- the order ------------------------------------------------------------------------------------
def test_uniform_is_the_default_and_reads_each_file_of_many_samples_once(cache, monkeypatch):
    assert TrainSettings().shuffle == "uniform"
    opened = []
    real = data_module.EncodedDataset.__init__.__globals__["load_cache_file"]
    monkeypatch.setitem(data_module.EncodedDataset.__init__.__globals__, "load_cache_file",
                        lambda path: opened.append(path) or real(path))
    for random_access in (True, False):
        opened.clear()
        data = as_dataset(str(cache), SMALL, random_access=random_access)
        files = len(data.group_sizes)
        assert data.group_sizes.min() > 1  # several samples per file: the case a random order thrashes
        order = epoch_order(data.group_sizes, 0, 0, "uniform")
        n = sum(len(b["future"]) for b in batch_loader(data, step_batches(order, 4)))
        assert n == len(data)
        if random_access:
            assert len(opened) == files  # read once each, into memory
        else:
            assert len(opened) > 2 * files  # on disk, two files kept: reopened again and again


def test_a_split_too_large_for_memory_is_refused_with_what_to_do(cache, monkeypatch):
    monkeypatch.setattr(data_module, "IN_MEMORY_BYTES", 1)
    with pytest.raises(ValueError, match=r"mmtp consolidate.*--shuffle files"):
        as_dataset(str(cache), SMALL, random_access=True)
    as_dataset(str(cache), SMALL)  # the file-grouped order needs no memory


# ---- the moving average ---------------------------------------------------------------------------
def test_the_average_follows_its_equation():
    state = TrainState.fresh(SMALL, TrainSettings(ema_decay=0.9).resolve(SMALL), [], torch.device("cpu"), torch.float32)
    assert state.served_model is state.model  # nothing averaged yet
    for value in (1.0, 3.0, 5.0):
        with torch.no_grad():
            for p in state.model.parameters():
                p.fill_(value)
        state.update_average()
    # the first update copies; the n-th after it: d = min(0.9, (1 + n) / (10 + n)), theta_ema = d theta_ema + (1 - d) theta
    want = 1.0
    for n, value in ((1, 3.0), (2, 5.0)):
        d = min(0.9, (1 + n) / (10 + n))
        want = d * want + (1 - d) * value  # 1 -> 2.636 -> 4.409
    for p in state.served_model.parameters():
        torch.testing.assert_close(p, torch.full_like(p, want), rtol=1e-6, atol=1e-6)
    for _ in range(2000):  # warmed up: the plain average at 0.9
        state.update_average()
    before = next(state.served_model.parameters()).detach().clone()
    with torch.no_grad():
        for p in state.model.parameters():
            p.fill_(15.0)
    state.update_average()
    torch.testing.assert_close(next(state.served_model.parameters()), 0.9 * before + 0.1 * 15.0, rtol=1e-6, atol=1e-6)
    assert TrainState.fresh(SMALL, TrainSettings(ema_decay=0.0).resolve(SMALL), [], torch.device("cpu"),
                            torch.float32).ema is None


def test_checkpoints_serve_the_average_and_keep_the_weights_for_resuming(tmp_path):
    result = train(SMALL, QUICK.replace(ema_decay=0.8), synthetic_samples(SMALL, 12, 0), synthetic_samples(SMALL, 4, 1),
                   out_dir=tmp_path / "run", progress=False)
    ckpt = load_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt.ema_updates == ckpt.step == 6 and not _tensors_equal(ckpt.ema, ckpt.model)
    assert _tensors_equal(load_model(tmp_path / "run" / "last.pt").state_dict(), ckpt.ema)
    assert _tensors_equal(result.model.state_dict(), ckpt.ema)
    assert main(["export-weights", str(tmp_path / "run" / "last.pt"), str(tmp_path / "w.npz")]) == 0
    served = load_model(tmp_path / "w.npz")
    assert _tensors_equal(served.state_dict(), ckpt.ema)


def test_init_starts_from_the_given_weights(tmp_path):
    data = synthetic_samples(SMALL, 12, 0)
    first = train(SMALL, QUICK, data, out_dir=tmp_path / "first", progress=False)
    # a step of 1e-12 leaves the weights where they started, to float32 rounding
    second = train(SMALL, QUICK.replace(init=str(tmp_path / "first" / "last.pt"), learning_rate=1e-12, max_steps=1,
                                        ema_decay=0.0), data, progress=False)
    for name, p in second.model.state_dict().items():
        torch.testing.assert_close(p, first.model.state_dict()[name], rtol=0, atol=1e-9)
    other = Config.named("small").replace(embed_dim=8)
    with pytest.raises(ValueError, match=r"init: .*embed_dim"):
        train(other, QUICK.replace(init=str(tmp_path / "first" / "last.pt")), synthetic_samples(other, 4, 0),
              progress=False)


# ---- the selection --------------------------------------------------------------------------------
def test_stratified_metrics_are_the_strata_means_reweighted(tmp_path):
    """A predictor whose one mode ends `offset_b` metres from the truth has FDE_b = offset_b: the
    per-stratum and reweighted values are written out from the offsets and the travel distances."""
    config = Config.named("small")
    samples = synthetic_samples(config, 24, 3)
    future = np.stack([s.future for s in samples]).astype(np.float64)
    rng = np.random.default_rng(0)
    offsets = rng.uniform(0.0, 3.0, len(samples))
    future[:4] *= 0.0  # some targets standing still, in the first stratum
    for s, f in zip(samples, future):
        s.future = f
    seen = [0]  # evaluate_predictors reads the samples in order

    def predictor(batch):
        b = len(batch["future"])
        traj = np.asarray(batch["future"], np.float64)[:, None].copy()
        traj[:, 0, -1, 0] += offsets[seen[0]:seen[0] + b]
        seen[0] += b
        return traj, np.ones((b, 1))

    results = evaluate_predictors({"model": predictor}, samples, config, ks=(1,), strata=SPEED_STRATA, batch_size=7)
    d = np.hypot(future[:, -1, 0], future[:, -1, 1])
    stratum = (d >= 1.0).astype(int) + (d >= 10.0)
    counts = np.bincount(stratum, minlength=3)
    assert results["strata"]["samples"] == counts.tolist() and counts[0] >= 4
    means = [offsets[stratum == s].mean() if counts[s] else 0.0 for s in range(3)]
    got = [row["minFDE"] for row in results["by_stratum"]["argoverse1"]["model"]["K=1"]]
    np.testing.assert_allclose(got, means, rtol=1e-12)
    w = np.array([0.5, 0.3, 0.2])
    want = sum(w[s] * means[s] for s in range(3) if counts[s]) / sum(w[s] for s in range(3) if counts[s])
    assert math.isclose(stratified_metric(results, w, k=1), want, rel_tol=1e-12)
    own = counts / counts.sum()  # the validation's own mix: the plain mean
    assert math.isclose(stratified_metric(results, own, k=1), offsets.mean(), rel_tol=1e-12)


@pytest.mark.parametrize("selection", ["plain", "last", "stratified"])
def test_best_pt_follows_the_selection_rule(tmp_path, selection):
    result = train(SMALL, QUICK.replace(epochs=3, selection=selection), synthetic_samples(SMALL, 12, 0),
                   synthetic_samples(SMALL, 6, 1), out_dir=tmp_path / "run", progress=False)
    lines = result.history
    if selection == "last":
        want = 2
    else:
        key = "val_minFDE_K=6" if selection == "plain" else "val_selection"
        values = [line[key] for line in lines]
        want = int(np.argmin(values))
    assert result.best_epoch == want and load_checkpoint(tmp_path / "run" / "best.pt").epoch == want + 1
    for line in lines:
        if selection != "stratified":
            assert line["val_selection"] == line["val_minFDE_K=6"]


# ---- augmentation and the score head's diagnostics ------------------------------------------------
def test_augmented_runs_resume_bit_identical_and_differ_from_plain_ones(tmp_path):
    data = synthetic_samples(SMALL, 12, 0)
    augmented = QUICK.replace(mirror_probability=0.5, heading_noise=0.1)
    straight = train(SMALL, augmented, data, out_dir=tmp_path / "straight", progress=False)
    train(SMALL, augmented.replace(max_steps=4), data, out_dir=tmp_path / "run", progress=False)
    resumed = train(SMALL, augmented, data, out_dir=tmp_path / "run", progress=False, resume=True)
    assert _tensors_equal(resumed.model.state_dict(), straight.model.state_dict())
    plain = train(SMALL, QUICK, data, progress=False)
    assert not _tensors_equal(plain.model.state_dict(), straight.model.state_dict())


def test_the_log_holds_the_score_losss_floor_and_the_best_modes_probability():
    result = train(SMALL, QUICK.replace(epochs=3), synthetic_samples(SMALL, 12, 0), progress=False)
    for line in result.history:
        h, p = line["soft_target_entropy"], line["best_mode_probability"]
        assert 0.0 <= h <= math.log(SMALL.num_modes) + 1e-12 and 0.0 < p < 1.0
        assert line["score_loss"] >= h - 1e-6  # Gibbs: the cross entropy is at least the targets' entropy
    cold = train(SMALL, QUICK.replace(epochs=1, score_temperature=1e-3), synthetic_samples(SMALL, 12, 0),
                 progress=False)
    assert cold.history[0]["soft_target_entropy"] < 0.05 < result.history[0]["soft_target_entropy"]


def test_the_new_settings_have_flags_and_are_checked(tmp_path, capsys):
    assert main(["train", "--help"]) == 0
    text = capsys.readouterr().out
    for flag in ("--score-temperature", "--ema-decay", "--selection", "--mirror", "--heading-noise", "--init"):
        assert flag in text
    for field, bad in (("ema_decay", 1.0), ("ema_decay", -0.1), ("mirror_probability", 1.5), ("heading_noise", -1.0),
                       ("selection", "best"), ("score_temperature", 0.0), ("init", 3)):
        with pytest.raises(ValueError, match=field):
            TrainSettings(**{field: bad})
    assert main(["train", "--synthetic", "8", "--config", "small", "--epochs", "1", "--batch-size", "4",
                 "--score-temperature", "0.5", "--mirror", "0.5", "--ema-decay", "0.9", "--threads", "1",
                 "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    written = json.loads((tmp_path / "run" / "settings.json").read_text())["settings"]
    assert (written["score_temperature"], written["mirror_probability"], written["ema_decay"]) == (0.5, 0.5, 0.9)
