"""`TrainSettings`: every setting of a training run, with the paper's recipe as defaults.

The recipe (paper, Sec. IV-A) lives in `mmtp.spec.Config` (learning_rate, lr_halving_epochs,
gradient_clip_norm, batch_size, epochs, loss_alpha, smooth_l1_beta, score_temperature; dropout is
a model size, `Config.dropout`). A recipe field left at None here means "the configuration's value";
`resolve(config)` fills them in, and the resolved settings are what a run writes beside itself
(`settings.json`) and into every checkpoint.

    NAdam(lr = learning_rate * 0.5 ** floor(epoch / lr_halving_epochs))
    clip_grad_norm_(parameters, gradient_clip_norm)                  every step
    L = L_score + loss_alpha * L_traj                                mmtp.torch_impl.loss
        p_gt = softmax(-FDE / score_temperature)                     L_score's soft targets
    theta_ema = d_n theta_ema + (1 - d_n) theta, d_n = min(ema_decay, (1 + n) / (10 + n))   after step n + 1 (ema_decay > 0)

Beyond the paper (each measured in benchmarks/real_cv.md): the uniform sample order (the
paper's framework shuffles the whole split), the EMA of the weights (what validation scores and
checkpoints serve), best.pt chosen by a speed-stratified validation (`selection`), the
augmentations of `mmtp.scenes.augment` (off by default: the paper uses none) and starting from
pretrained weights (`init`).

A settings object is data: `to_dict` / `from_dict` / `to_json` / `from_json` / `from_file`
round-trip it; unknown or ill-typed fields are a ValueError naming them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from mmtp.spec import Config
from mmtp.spec.records import JsonRecord

RECIPE_FIELDS = ("learning_rate", "lr_halving_epochs", "gradient_clip_norm", "batch_size", "epochs", "loss_alpha",
                 "smooth_l1_beta", "score_temperature")
SHUFFLES = ("files", "uniform", "none")
SELECTIONS = ("stratified", "plain", "last")
AMP = ("auto", "none", "bf16")
DTYPES = ("float32", "float64")


@dataclass(frozen=True)
class TrainSettings(JsonRecord):
    FILE_KIND = "settings file"

    # --- the recipe: None = the Config's value (the paper's by default) ---
    learning_rate: float | None = None  # NAdam's learning rate at epoch 0
    lr_halving_epochs: int | None = None  # the learning rate is halved every this many epochs
    gradient_clip_norm: float | None = None  # global gradient-norm clip; 0 = no clipping
    batch_size: int | None = None  # the GLOBAL batch: split evenly over the processes of a DDP run
    epochs: int | None = None
    loss_alpha: float | None = None  # L = L_score + alpha * L_traj
    smooth_l1_beta: float | None = None
    score_temperature: float | None = None  # tau of L_score's soft targets softmax(-FDE / tau), metres
    # --- beyond the paper's recipe ---
    ema_decay: float = 0.999  # per-step decay of the weights' exponential moving average; 0 = none. With one,
    #                           validation, best.pt and every checkpoint's served weights are the average's
    selection: str = "stratified"  # best.pt: "stratified", the best validation minFDE at K = 6 with the
    #                                validation samples reweighted to the training split's speed strata
    #                                (evaluate.SPEED_STRATA); "plain", the best plain validation minFDE;
    #                                "last", the last epoch. Without validation: the training minFDE
    mirror_probability: float = 0.0  # mirror each training sample across the target's heading with this
    #                                  probability (mmtp.scenes.augment; the paper uses no augmentation)
    heading_noise: float = 0.0  # turn each training sample by an angle ~ N(0, heading_noise^2), radians
    init: str = ""  # start from these weights (a checkpoint's served weights or a canonical .npz): fine-tuning
    # --- the run ---
    seed: int = 0  # weights (mmtp.spec.init_weights), sample order, dropout
    device: str = "cpu"  # "cpu", "cuda", "cuda:1"; under torchrun each process takes cuda:LOCAL_RANK
    dtype: str = "float32"  # parameters' dtype
    amp: str = "auto"  # "bf16": torch.autocast(bfloat16) around the forward pass; "auto": bf16 on a CUDA
    #                    device that supports it, none elsewhere
    attention: str = "fast"  # MultiModalTransformer's formulation
    workers: int = 0  # DataLoader worker processes
    shuffle: str = "uniform"  # "uniform": one permutation of all samples per epoch (cache folders whose files
    #                           hold many samples are read into memory, or give a consolidated folder);
    #                           "files": cache files in random order, samples shuffled within each
    #                           (locality, for splits too large for memory); "none": in order
    checkpoint_every: int = 0  # also checkpoint every this many steps (0: at the end of every epoch only)
    max_steps: int = 0  # stop after this many optimiser steps in all (0: no limit); for smoke runs
    eval_batch_size: int = 256
    miss_threshold: float | None = None  # metres; None = Config.miss_threshold
    threads: int = 0  # torch.set_num_threads (0: leave torch's default)

    def __post_init__(self) -> None:
        def positive_int(name, allow_zero=False, optional=False):
            v = getattr(self, name)
            if optional and v is None:
                return
            if not isinstance(v, int) or isinstance(v, bool) or v < (0 if allow_zero else 1):
                raise ValueError(f"TrainSettings.{name}: expected an int >= {0 if allow_zero else 1}, got {v!r}")

        def real(name, positive=False):
            v = getattr(self, name)
            if v is None:
                return
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0) or (
                    positive and v == 0):
                raise ValueError(f"TrainSettings.{name}: expected a finite number {'>' if positive else '>='} 0, "
                                 f"got {v!r}")

        for name in ("lr_halving_epochs", "batch_size", "epochs"):
            positive_int(name, optional=True)
        for name in ("workers", "checkpoint_every", "max_steps", "threads", "seed"):
            positive_int(name, allow_zero=True)
        positive_int("eval_batch_size")
        real("learning_rate", positive=True)
        real("smooth_l1_beta", positive=True)
        real("score_temperature", positive=True)
        real("heading_noise")
        for name in ("ema_decay", "mirror_probability"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and 0.0 <= v <= 1.0) or (
                    name == "ema_decay" and v == 1.0):
                raise ValueError(f"TrainSettings.{name}: expected a number in [0, {'1)' if name == 'ema_decay' else '1]'}"
                                 f", got {v!r}")
        if not isinstance(self.init, str):
            raise ValueError(f"TrainSettings.init: expected a path (a checkpoint or .npz weights) or '', got {self.init!r}")
        real("gradient_clip_norm")
        real("loss_alpha")
        real("miss_threshold")
        for name, allowed in (("shuffle", SHUFFLES), ("selection", SELECTIONS), ("amp", AMP), ("dtype", DTYPES),
                              ("attention", ("fast", "literal"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"TrainSettings.{name}: expected one of {allowed}, got {getattr(self, name)!r}")
        if not isinstance(self.device, str) or not self.device:
            raise ValueError(f"TrainSettings.device: expected a device name such as 'cpu' or 'cuda', "
                             f"got {self.device!r}")

    def resolve(self, config: Config) -> "TrainSettings":
        """These settings with every recipe field that is None taken from `config`."""
        changes = {name: getattr(config, name) for name in RECIPE_FIELDS if getattr(self, name) is None}
        if self.miss_threshold is None:
            changes["miss_threshold"] = config.miss_threshold
        return dataclasses.replace(self, **changes)

    def uses_bf16(self, device) -> bool:
        """Whether the forward pass runs under bf16 autocast on `device` (a torch.device)."""
        import torch

        if self.amp == "auto":
            return device.type == "cuda" and torch.cuda.is_bf16_supported()
        return self.amp == "bf16"

    def learning_rate_at(self, epoch: int) -> float:
        """lr(epoch) = learning_rate * 0.5 ** floor(epoch / lr_halving_epochs) (resolved settings)."""
        return float(self.learning_rate) * 0.5 ** (epoch // int(self.lr_halving_epochs))

    # serialisation (to_dict, to_json, from_dict, from_json, from_file, replace): mmtp.spec.JsonRecord


__all__ = ["AMP", "RECIPE_FIELDS", "SELECTIONS", "SHUFFLES", "TrainSettings"]
