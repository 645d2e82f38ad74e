"""`TrainState`: everything a training run carries from one step to the next, which is what a checkpoint holds.

    state = TrainState.fresh(config, settings, encoding, device, dtype)   seeds, weights from mmtp.spec.init_weights
    state.restore(load_checkpoint(path, config))                           a resumed run: every field and the RNGs
    state.save(path)                                                       = state.to_checkpoint().save(path)

The fields are the run's model, optimiser and scheduler (live torch objects), the exponential
moving average of the weights (`ema`, with `settings.ema_decay` > 0: what validation scores and
checkpoints serve, `served_model`), the sampler's
position (`epoch`, `batch_in_epoch`: the order of an epoch is a function of (seed, epoch), so
these two numbers say which batch comes next), the optimiser steps, the running sums of the
epoch in progress, the best epoch so far, and the settings, configuration and encoding the run
is made of. The RNG states are the process's global generators (python, NumPy, torch, CUDA):
`to_checkpoint` captures them and `restore` sets them, so a resumed run draws the same dropout
masks as one never interrupted.

New state (an EMA of the weights, a pretraining stage, an augmentation's generator) is a field
here, its entry in `to_checkpoint` and `restore` (and in `checkpoint.Checkpoint`, with a new
`checkpoint.VERSION`).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmtp.spec import Config, init_weights
from mmtp.spec.schema import LOSS, SAMPLE_MIN_FDE, SCORE_LOSS, TRAJECTORY_LOSS

from .checkpoint import Checkpoint, capture_rng, restore_rng
from .metrics_log import BEST_MODE_PROBABILITY, SAMPLES, SECONDS, SOFT_TARGET_ENTROPY
from .settings import TrainSettings

# The running sums of an epoch: loss terms, the best mode's FDE, the soft targets' entropy (L_score's
# floor) and the best mode's predicted probability summed over samples; samples; seconds.
RUNNING_KEYS = (LOSS, SCORE_LOSS, TRAJECTORY_LOSS, SAMPLE_MIN_FDE, SOFT_TARGET_ENTROPY, BEST_MODE_PROBABILITY,
                SAMPLES, SECONDS)
# Settings a resumed run may change: none of them changes the arithmetic of a step.
FREE_ON_RESUME = ("epochs", "max_steps", "workers", "checkpoint_every", "eval_batch_size", "threads", "device")


def zero_sums() -> dict[str, float]:
    """The running sums at the start of an epoch."""
    return {key: 0.0 for key in RUNNING_KEYS}


def warmed_up_ema(decay: float):
    """The moving average's update with a warm-up (TensorFlow's `ExponentialMovingAverage`
    with `num_updates`): after n earlier updates,

        d_n = min(decay, (1 + n) / (10 + n))        theta_ema <- d_n theta_ema + (1 - d_n) theta

    so a short run's average forgets its initial weights (with a fixed 0.999 the weights after
    100 steps would still be 90% the initial ones) and a long run's is the plain EMA at `decay`
    (from about 10 / (1 - decay) steps on). A `multi_avg_fn` of `torch.optim.swa_utils.AveragedModel`,
    which copies the weights at its first update (n = 0) and calls this from the second on."""
    def update(averaged: list[torch.Tensor], current: list[torch.Tensor], num_averaged) -> None:
        n = int(num_averaged)  # updates before this one
        d = min(decay, (1 + n) / (10 + n))
        torch._foreach_lerp_(averaged, current, 1 - d)  # averaged += (1 - d) (current - averaged)
    return update


@dataclass
class TrainState:
    """A training run's state (module docstring); `to_checkpoint` / `restore` are the checkpoint's two directions."""

    config: Config
    settings: TrainSettings  # resolved (`TrainSettings.resolve`)
    model: torch.nn.Module  # the MultiModalTransformer itself (never the DDP wrapper)
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.LRScheduler
    ema: torch.optim.swa_utils.AveragedModel | None = None  # the weights' EMA (settings.ema_decay > 0)
    encoding: list[dict[str, Any]] = field(default_factory=list)  # the training caches' manifests
    epoch: int = 0  # the epoch in progress, or the next one
    batch_in_epoch: int = 0  # the sampler's position: steps already taken in `epoch`
    step: int = 0  # optimiser steps in all
    running: dict[str, float] = field(default_factory=zero_sums)  # the sums of `epoch` so far (RUNNING_KEYS)
    best_min_fde: float = math.inf  # the best epoch's selection value (metrics_log.SELECTION_KEY)
    best_epoch: int = -1  # the best epoch (-1: none finished)
    metrics: dict[str, Any] = field(default_factory=dict)  # the last finished epoch's metrics.jsonl line

    @classmethod
    def fresh(cls, config: Config, settings: TrainSettings, encoding: list[dict[str, Any]], device: torch.device,
              dtype: torch.dtype) -> "TrainState":
        """The state before the first step: every global RNG seeded with `settings.seed`, the weights
        of `mmtp.spec.init_weights(config, seed)`, NAdam at the learning rate, halved every
        `lr_halving_epochs` epochs (StepLR, gamma 0.5), and with `ema_decay` > 0 the average
        (`torch.optim.swa_utils.AveragedModel`, EMA: it copies the weights at its first update)."""
        from mmtp.torch_impl import MultiModalTransformer

        random.seed(settings.seed)
        np.random.seed(settings.seed)
        torch.manual_seed(settings.seed)
        model = MultiModalTransformer(config, settings.attention).to(device=device, dtype=dtype)
        model.load_canonical(init_weights(config, settings.seed))  # cast once, from float64, to the run's dtype
        optimizer = torch.optim.NAdam(model.parameters(), lr=settings.learning_rate)
        scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=settings.lr_halving_epochs, gamma=0.5)
        ema = None
        if settings.ema_decay > 0:
            from torch.optim.swa_utils import AveragedModel

            ema = AveragedModel(model, multi_avg_fn=warmed_up_ema(settings.ema_decay))
        return cls(config, settings, model, optimizer, scheduler, ema, list(encoding))

    @property
    def served_model(self) -> torch.nn.Module:
        """The weights validation scores and a checkpoint serves: the EMA's once it has been
        updated, else the model's."""
        if self.ema is not None and int(self.ema.n_averaged) > 0:
            return self.ema.module
        return self.model

    def update_average(self) -> None:
        """theta_ema = d_n theta_ema + (1 - d_n) theta after an optimiser step (`warmed_up_ema`; the first copies)."""
        if self.ema is not None:
            self.ema.update_parameters(self.model)

    @property
    def learning_rate(self) -> float:
        """The optimiser's learning rate now."""
        return self.optimizer.param_groups[0]["lr"]

    def to_checkpoint(self) -> Checkpoint:
        """The checkpoint of this state, with the global RNGs as they are now (tensors shared, not copied)."""
        return Checkpoint(
            config=self.config, settings=self.settings.to_dict(), model=self.model.state_dict(),
            optimizer=self.optimizer.state_dict(), scheduler=self.scheduler.state_dict(), rng=capture_rng(),
            ema=self.ema.module.state_dict() if self.ema is not None and int(self.ema.n_averaged) > 0 else {},
            ema_updates=0 if self.ema is None else int(self.ema.n_averaged),
            sampler={"seed": self.settings.seed, "epoch": self.epoch, "batch_in_epoch": self.batch_in_epoch},
            epoch=self.epoch, step=self.step, running=dict(self.running), best_min_fde=self.best_min_fde,
            best_epoch=self.best_epoch, encoding=self.encoding,
            metrics=self.metrics if self.batch_in_epoch == 0 else {})

    def save(self, path: str | Path) -> Path:
        """Write `to_checkpoint()` to `path`, atomically."""
        return self.to_checkpoint().save(path)

    def restore(self, ckpt: Checkpoint) -> None:
        """Take every field from `ckpt` (of this state's configuration: `load_checkpoint(path, config)`)
        and set the global RNGs to its. Settings other than `FREE_ON_RESUME` must equal the
        checkpoint's (ValueError naming them, (given, checkpoint)); this state's settings and
        encoding are kept."""
        given = self.settings.to_dict()
        diff = {k: (v, ckpt.settings.get(k)) for k, v in given.items()
                if ckpt.settings.get(k) != v and k not in FREE_ON_RESUME}
        if diff:
            raise ValueError(f"resume {ckpt.path}: the settings differ from the checkpoint's: {diff} "
                             f"(given, checkpoint)")
        self.model.load_state_dict(ckpt.model)
        self.optimizer.load_state_dict(ckpt.optimizer)
        self.scheduler.load_state_dict(ckpt.scheduler)
        if self.ema is not None and ckpt.ema:
            self.ema.module.load_state_dict(ckpt.ema)
            self.ema.n_averaged.fill_(int(ckpt.ema_updates))
        restore_rng(ckpt.rng)
        self.epoch, self.batch_in_epoch, self.step = ckpt.epoch, int(ckpt.sampler.get("batch_in_epoch", 0)), ckpt.step
        self.running = {**zero_sums(), **ckpt.running}
        self.best_min_fde, self.best_epoch, self.metrics = ckpt.best_min_fde, ckpt.best_epoch, dict(ckpt.metrics)


__all__ = ["FREE_ON_RESUME", "RUNNING_KEYS", "TrainState", "zero_sums"]
