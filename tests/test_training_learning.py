"""The model learns: it overfits a handful of synthetic scenes, and on a three-way junction its
modes split over the branches (the paper's mechanism: winner-takes-all keeps the heads apart)."""

from __future__ import annotations

import numpy as np
import pytest

from mmtp.scenes import synthetic_samples
from mmtp.scenes.dataset import SampleDataset, collate
from mmtp.spec import init_weights
from mmtp.torch_impl import MultiModalTransformer
from mmtp.torch_impl.training import ModelPredictor, TrainSettings, evaluate_predictors, train
from training_scenes import BRANCHES, junction_config, junction_samples


def _batch(samples):
    items = collate([SampleDataset(samples)[i] for i in range(len(samples))])
    return {k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in items.items()}


def _fde(traj, future):
    """(B, M) final displacement errors, written out: sqrt(dx^2 + dy^2) at the last step."""
    d = traj[:, :, -1, :] - future[:, None, -1, :]
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)


@pytest.mark.slow
def test_overfits_a_handful_of_synthetic_scenes():
    config = junction_config(history_steps=8, future_steps=6, max_neighbours=3, num_lanes=5, waypoints_per_lane=4)
    scenes = synthetic_samples(config, 8, seed=0)
    result = train(config, TrainSettings(epochs=12, batch_size=8, learning_rate=3e-3, lr_halving_epochs=3, threads=1),
                   scenes * 25, progress=False)  # 25 passes over the 8 samples per epoch: 300 steps
    traj, _ = ModelPredictor(result.model)(_batch(scenes))
    future = np.stack([s.future for s in scenes])
    min_fde = _fde(traj, future).min(axis=1)
    assert min_fde.mean() < 0.1, min_fde
    # and through the metrics pipeline, the same number
    metrics = evaluate_predictors({"model": ModelPredictor(result.model)}, scenes, config)
    assert abs(metrics["argoverse1"]["model"]["K=6"]["minFDE"] - min_fde.mean()) < 1e-5


@pytest.mark.slow
def test_modes_split_over_the_branches_of_a_junction():
    config = junction_config()
    pairs = junction_samples(config)
    samples = [s for _, s in pairs]
    names = np.array([n for n, _ in pairs])
    batch = _batch(samples)
    untrained = MultiModalTransformer(config).load_canonical(init_weights(config, 0))
    result = train(config, TrainSettings(epochs=300, batch_size=len(samples), learning_rate=3e-3,
                                         lr_halving_epochs=100, threads=1), samples, progress=False)
    future = batch["future"].astype(np.float64)

    def endpoint_distances(model):
        traj, _ = ModelPredictor(model)(batch)
        end = traj[:, :, -1, :]  # [B, M, 2]
        d = np.sqrt(((end[:, :, None, :] - end[:, None, :, :]) ** 2).sum(-1))  # [B, M, M]
        iu = np.triu_indices(config.num_modes, 1)
        return d[:, iu[0], iu[1]], traj  # [B, M (M - 1) / 2] every pair of modes, per sample

    before, _ = endpoint_distances(untrained)
    after, traj = endpoint_distances(result.model)
    # six distinct modes: no two endpoints coincide (the modes no branch needs drift, but stay apart),
    # and the modes are spread over metres, five times more than at initialisation
    assert after.min() > 0.2, after.min(axis=1)
    assert np.median(after) > 1.0 and np.median(after) > 5 * np.median(before), (np.median(after), np.median(before))
    best = _fde(traj, future).argmin(axis=1)  # [B] the winning mode of each sample
    winners = {name: np.bincount(best[names == name], minlength=config.num_modes).argmax() for name in BRANCHES}
    assert len(set(winners.values())) == 3, (winners, best)  # a different mode wins on each branch
    assert _fde(traj, future).min(axis=1).mean() < 0.5  # and the winners are close to the branch taken
