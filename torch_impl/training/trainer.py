"""`train`: the paper's recipe on `MultiModalTransformer`, resumable at any step, on one or many processes.

Per step (paper, Sec. III-C and IV-A), `_take_step`:

    batch = augment(batch)                                 mmtp.scenes.augment: mirror, heading noise (if set)
    out   = model(batch)                                   (bf16 autocast around it: amp "bf16", or "auto" on CUDA)
    L     = L_score + alpha * L_traj                       mmtp.torch_impl.loss (winner takes all),
                                                           p_gt = softmax(-FDE / score_temperature)
    g     = dL/dtheta                                      averaged over processes by DDP
    g     = g * min(1, c / ||g||_2)                        clip_grad_norm_(c = gradient_clip_norm)
    theta = NAdam(theta, g, lr(epoch))                     lr(epoch) = lr_0 * 0.5 ** floor(epoch / 20)
    theta_ema = d theta_ema + (1 - d) theta                d = ema_decay (if > 0)

After every epoch (`_end_epoch`): the served weights (the EMA's, if kept) validated at K = 6 and
K = 1 (`evaluate.evaluate_predictors`, Argoverse 1 convention), one JSON line in `metrics.jsonl`
(metrics_log.py), `last.pt`, and `best.pt` when the selection value improved (`selection`:
validation minFDE at K = 6 reweighted to the training split's speed strata, or plain, or every
epoch; the training minFDE when there is no validation set). With `checkpoint_every` the run
also writes `last.pt` every that many steps, mid-epoch.

The run's state is one `TrainState` (state.py), which is what a checkpoint holds; what it runs
on and writes to (data, devices, the run folder) is one `Run`. The loop:

    train          -> _start_state (fresh, or restored from a checkpoint), _prepare_folder, _train
    _train         -> per epoch: _run_epoch (-> _take_step, _add_to_sums per batch), _end_epoch
    _end_epoch     -> _training_line, _validate, the best epoch, metrics.jsonl, the checkpoints

Where to extend: per step, after the optimiser's step in `_take_step`; the weights or split
validated and the selection value, in `_validate` and `_selection_value`; the batches of an
epoch, in `_epoch_batches`; what is done to a batch before the forward pass, in `_augmented`.

Resumption (`resume=True`, or a checkpoint path): model, optimiser, scheduler, every RNG and the
sampler position are restored and the steps already taken in the epoch are skipped, so the run
continues with the same batches and the same dropout masks: an interrupted and resumed run ends
bit-identical to one that was never interrupted (tests/test_training_resume.py, SIGKILL
mid-epoch, at whatever step the run has reached). `metrics.jsonl` keeps only the lines of
epochs the checkpoint had finished.

Files in `out_dir`: settings.json (resolved settings, config, data), metrics.jsonl, last.pt,
best.pt, and, with `plot=True`, learning_curves.png; each written atomically, and the folder
held by one run at a time (`mmtp.spec.files.folder_lock`: a second run into it is refused, naming
the first; the lock of a killed run is taken over by the next, `--resume` included).
"""

from __future__ import annotations

import math
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

import numpy as np

from mmtp.spec import Config
from mmtp.spec.files import folder_lock, write_json
from mmtp.spec.schema import BEST_MODE, FINAL_DISPLACEMENT_ERRORS, LOSS, SAMPLE_MIN_FDE, SOFT_TARGETS

from . import distributed as dist_
from .checkpoint import load_checkpoint
from .data import TrainingData, as_dataset, batch_loader, epoch_order, model_inputs, step_batches
from .evaluate import (KS, METRIC_KEYS, SPEED_STRATA, ModelPredictor, evaluate_predictors, k_label, stratified_metric,
                       stratum_fractions)
from .metrics_log import (BEST_EPOCH, BEST_MODE_PROBABILITY, EPOCH, LOSS_KEYS, LR, SAMPLES, SAMPLES_PER_S, SECONDS,
                          SELECTION_KEY, SOFT_TARGET_ENTROPY, STEP, TRAIN_MIN_FDE, VAL_SECONDS, VAL_SELECTION,
                          append_line, keep_epochs_before, val_key)
from .settings import TrainSettings
from .state import FREE_ON_RESUME, TrainState, zero_sums

DTYPES = {"float32": torch.float32, "float64": torch.float64}
LAST, BEST, LOG = "last.pt", "best.pt", "metrics.jsonl"  # the run folder's files
AUGMENT_STREAM = 0x617567  # the augmentation's generator: default_rng((seed, epoch, step in epoch, rank, this))
SUMMED_KEYS = LOSS_KEYS + (SAMPLE_MIN_FDE, SOFT_TARGET_ENTROPY, BEST_MODE_PROBABILITY)  # per-sample sums of a line


@dataclass
class TrainResult:
    model: Any  # the trained MultiModalTransformer (unwrapped; the EMA's weights if kept), in eval mode
    out_dir: Path | None
    history: list[dict[str, Any]] = field(default_factory=list)  # the metrics.jsonl lines of this run's epochs
    epoch: int = 0  # epochs completed
    step: int = 0  # optimiser steps taken
    best_min_fde: float = math.inf
    best_epoch: int = -1
    stopped_early: bool = False  # max_steps reached

    @property
    def last_checkpoint(self) -> Path | None:
        return None if self.out_dir is None else self.out_dir / LAST

    @property
    def best_checkpoint(self) -> Path | None:
        return None if self.out_dir is None else self.out_dir / BEST


@dataclass
class Run:
    """What a run trains on, where it computes and where it writes: everything besides its
    `TrainState`, and none of it checkpointed."""

    data: TrainingData
    val: TrainingData | None
    out_dir: Path | None  # None: nothing on disk
    context: dist_.Context  # this process's place among the run's processes
    device: torch.device
    dtype: torch.dtype  # the parameters'
    bf16: bool  # autocast the forward pass to bfloat16
    progress: bool
    net: torch.nn.Module | None = None  # the model as it is stepped: DDP-wrapped under torchrun (`_train`)
    train_strata: np.ndarray | None = None  # the training split's speed-stratum fractions (selection "stratified")
    history: list[dict[str, Any]] = field(default_factory=list)  # this call's metrics.jsonl lines

    @property
    def writes(self) -> bool:
        """Whether this process writes the run folder (rank 0, given an out_dir)."""
        return self.out_dir is not None and self.context.is_main

    def checkpoint(self, state: TrainState, name: str) -> None:
        """`state` into the run folder's `name`, if this process writes the folder."""
        if self.writes:
            state.save(self.out_dir / name)


def train(config: Config, settings: TrainSettings | None = None, train_data=None, val_data=None,
          out_dir: str | Path | None = None, progress: bool = True, *, resume: bool | str | Path = False,
          plot: bool = False) -> TrainResult:
    """Train a MultiModalTransformer of `config` on `train_data` (see `data.as_dataset`:
    synthetic Samples, cache folder(s), a Dataset), validating on `val_data` each epoch.

    `settings` default to the paper's recipe read from `config` (when resuming, to the
    checkpoint's settings: `resume_settings`). `out_dir` None keeps nothing on
    disk (no checkpoints, no resumption). Under torchrun (WORLD_SIZE in the environment) each
    process runs this same call: DDP, the rank's share of each global batch, validation,
    logging and checkpoints on rank 0. `settings.threads` sets torch's thread count for the run
    and the previous count is restored at the end. Returns a TrainResult.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
    if settings is None:
        settings = resume_settings(_resume_source(resume, None if out_dir is None else Path(out_dir)))
    settings = settings.resolve(config)
    if train_data is None:
        raise ValueError("train_data: expected Samples or cache folder(s), got None")
    context = dist_.from_environment()
    device = dist_.resolve_device(settings.device, context)
    threads = torch.get_num_threads()
    dist_.setup(context, device)
    try:
        data = as_dataset(train_data, config, random_access=settings.shuffle == "uniform")
        val = None if val_data is None else as_dataset(val_data, config)
        if settings.threads:
            torch.set_num_threads(settings.threads)
        if settings.batch_size % context.world_size:
            raise ValueError(f"batch_size: the global batch {settings.batch_size} does not split over "
                             f"{context.world_size} processes")
        run = Run(data, val, None if out_dir is None else Path(out_dir), context, device, DTYPES[settings.dtype],
                  settings.uses_bf16(device), progress)
        if val is not None and settings.selection == "stratified" and context.is_main:
            run.train_strata = stratum_fractions(data, config)
        with folder_lock(run.out_dir, what="run folder") if run.writes else nullcontext():  # one writer
            state = _start_state(run, config, settings, resume)
            _prepare_folder(run, state)
            return _train(state, run, plot)
    finally:
        dist_.teardown(context)
        torch.set_num_threads(threads)  # `settings.threads` holds for this run only


def resume_settings(source: str | Path | None) -> TrainSettings:
    """The settings a resumed run continues with when none are given: the checkpoint's at `source`
    (settings a version lacked read at the values its runs used: `checkpoint.SETTINGS_BEFORE`)
    but those free to change on resume (`state.FREE_ON_RESUME`: epochs, max_steps, threads...),
    which are the defaults; all the defaults for a fresh start (None)."""
    if source is None or not Path(source).exists():
        return TrainSettings()
    stored = load_checkpoint(source).settings
    return TrainSettings.from_dict({k: v for k, v in stored.items() if k not in FREE_ON_RESUME})


def _resume_source(resume, out_dir: Path | None) -> Path | None:
    """The checkpoint `resume` names: None (a fresh start), out_dir's last.pt (if any), or a path."""
    if resume is False or resume is None:
        return None
    if resume is True:
        if out_dir is None:
            raise ValueError("resume: give out_dir (its last.pt is resumed) or a checkpoint path")
        path = out_dir / LAST
        return path if path.exists() else None  # nothing to resume: start fresh
    return Path(resume)


def _start_state(run: Run, config: Config, settings: TrainSettings, resume) -> TrainState:
    """The state the run starts from: fresh (seeded, the contract's initial weights), then, when
    resuming, everything the checkpoint holds. A fresh start refuses a folder that holds a run."""
    state = TrainState.fresh(config, settings, run.data.encoding, run.device, run.dtype)
    source = _resume_source(resume, run.out_dir)
    if source is None and not resume and run.out_dir is not None and (run.out_dir / LAST).exists():
        raise ValueError(f"{run.out_dir}: already holds a run ({LAST}); resume it (--resume) or train into a new "
                         f"folder")
    if source is not None:
        state.restore(load_checkpoint(source, config))
    elif settings.init:
        _load_initial_weights(state, settings.init)
    return state


def _load_initial_weights(state: TrainState, path: str) -> None:
    """Start from the weights at `path` (a checkpoint's served weights, or canonical .npz weights
    of the same configuration): fine-tuning. The optimiser starts fresh."""
    from .checkpoint import load_model

    try:
        weights = load_model(path, state.config).state_dict()
    except ValueError as exc:
        raise ValueError(f"init: {exc}") from None
    state.model.load_state_dict(weights)


def _prepare_folder(run: Run, state: TrainState) -> None:
    """settings.json (settings, config, data, processes, encoding) and metrics.jsonl with only
    the epochs `state` has finished."""
    if not run.writes:
        return
    run.out_dir.mkdir(parents=True, exist_ok=True)
    write_json(run.out_dir / "settings.json", {
        "settings": state.settings.to_dict(), "config": state.config.to_dict(), "train": run.data.sources,
        "val": None if run.val is None else run.val.sources, "world_size": run.context.world_size,
        "encoding": run.data.encoding}, indent=2, sort_keys=True)
    keep_epochs_before(run.out_dir / LOG, state.epoch)


def _train(state: TrainState, run: Run, plot: bool) -> TrainResult:
    """The epochs from the state's position to `settings.epochs`, or to `settings.max_steps`
    (then mid-epoch, with last.pt written there); the learning curves with `plot`."""
    settings = state.settings
    run.net = state.model
    if run.context.distributed:
        from torch.nn.parallel import DistributedDataParallel
        run.net = DistributedDataParallel(state.model, device_ids=[run.device.index] if run.device.type == "cuda"
                                          else None)
    mid_epoch = False
    while state.epoch < settings.epochs:
        mid_epoch = not _run_epoch(state, run)
        if mid_epoch:
            break
        _end_epoch(state, run)
        if settings.max_steps and state.step >= settings.max_steps:
            break
    if plot and run.writes and not mid_epoch:
        from .curves import plot_learning_curves
        plot_learning_curves(run.out_dir / LOG, run.out_dir / "learning_curves.png")
    state.model.eval()
    stopped = mid_epoch or (bool(settings.max_steps) and state.step >= settings.max_steps
                            and state.epoch < settings.epochs)
    return TrainResult(state.served_model.eval(), run.out_dir, run.history, state.epoch, state.step, state.best_min_fde,
                       state.best_epoch, stopped)


def _epoch_batches(state: TrainState, run: Run) -> list:
    """This process's batches (index arrays) of the state's epoch, all of them, in order: a
    function of (seed, epoch) only, so a resumed run skips the first `batch_in_epoch`."""
    order = epoch_order(run.data.group_sizes, state.settings.seed, state.epoch, state.settings.shuffle)
    return step_batches(order, state.settings.batch_size, run.context.rank, run.context.world_size)


def _run_epoch(state: TrainState, run: Run) -> bool:
    """The state's epoch from its position, step by step, with last.pt every `checkpoint_every`
    steps; False if it stopped at `max_steps` before the epoch's last batch (last.pt written)."""
    from tqdm import tqdm

    settings = state.settings
    batches = _epoch_batches(state, run)
    loader = batch_loader(run.data, batches[state.batch_in_epoch:], settings.workers,
                          seed=settings.seed * 1000 + state.epoch, pin_memory=run.device.type == "cuda")
    bar = tqdm(total=len(batches), initial=state.batch_in_epoch, disable=not (run.progress and run.context.is_main),
               unit="batch", desc=f"epoch {state.epoch + 1}/{settings.epochs}", dynamic_ncols=True, leave=False)
    state.model.train()
    tick = time.perf_counter()
    for batch in loader:
        terms, n = _take_step(state, run, batch)
        now = time.perf_counter()
        _add_to_sums(state, terms, n, now - tick)
        tick = now
        bar.update(1)
        bar.set_postfix(loss=f"{float(terms[LOSS].detach()):.3f}", lr=f"{state.learning_rate:.2e}", refresh=False)
        done = bool(settings.max_steps) and state.step >= settings.max_steps
        inside = state.batch_in_epoch < len(batches)
        if inside and (done or (settings.checkpoint_every and state.step % settings.checkpoint_every == 0)):
            run.checkpoint(state, LAST)
        if done and inside:
            bar.close()
            return False
    bar.close()
    return True


def _take_step(state: TrainState, run: Run, batch: dict[str, Any]) -> tuple[dict[str, torch.Tensor], int]:
    """One optimiser step on `batch` (module docstring's equations): (the loss's terms, samples).

    Anything that follows every step (an EMA of the weights) goes after `optimizer.step()`."""
    from mmtp.torch_impl import loss

    settings = state.settings
    if settings.mirror_probability > 0 or settings.heading_noise > 0:
        batch = _augmented(batch, state, run)
    inputs, future = model_inputs(batch, run.device, run.dtype)
    with torch.autocast(run.device.type, dtype=torch.bfloat16, enabled=run.bf16):
        out = run.net(*inputs)
    scores = out["scores"].to(run.dtype)
    terms = loss(out["trajectories"].to(run.dtype), scores, future, settings.loss_alpha,
                 settings.smooth_l1_beta, settings.score_temperature, validate=False)
    with torch.no_grad():  # the score head's diagnostics: L_score's floor and the best mode's probability
        p_gt = terms[SOFT_TARGETS].double()
        terms[SOFT_TARGET_ENTROPY] = -torch.special.xlogy(p_gt, p_gt).sum(dim=1).mean()
        p = torch.softmax(scores.detach().double(), dim=1)
        terms[BEST_MODE_PROBABILITY] = p.gather(1, terms[BEST_MODE][:, None]).mean()
    state.optimizer.zero_grad(set_to_none=True)
    terms[LOSS].backward()
    if settings.gradient_clip_norm > 0:
        torch.nn.utils.clip_grad_norm_(state.model.parameters(), settings.gradient_clip_norm)
    state.optimizer.step()
    state.update_average()
    state.step += 1
    state.batch_in_epoch += 1
    return terms, len(future)


def _augmented(batch: dict[str, Any], state: TrainState, run: Run) -> dict[str, Any]:
    """The batch through `mmtp.scenes.augment.augment_batch`, drawn from a generator seeded by the
    run's position (seed, epoch, step in the epoch, rank), so a resumed run draws the same."""
    from mmtp.scenes.augment import AUGMENTED_KEYS, augment_batch

    settings = state.settings
    rng = np.random.default_rng((settings.seed, state.epoch, state.batch_in_epoch, run.context.rank, AUGMENT_STREAM))
    arrays = {k: batch[k].numpy() for k in AUGMENTED_KEYS + ("agents_mask", "lanes_mask")}
    out = augment_batch(arrays, rng, settings.mirror_probability, settings.heading_noise)
    return {**batch, **{k: torch.from_numpy(np.ascontiguousarray(out[k])) for k in AUGMENTED_KEYS}}


def _add_to_sums(state: TrainState, terms: dict[str, torch.Tensor], n: int, seconds: float) -> None:
    """A step's `n` samples into the epoch's running sums: each loss term, the soft targets'
    entropy and the best mode's probability times n, the best mode's FDE over the batch, n, the
    step's seconds (data loading included)."""
    with torch.no_grad():
        fde_best = terms[FINAL_DISPLACEMENT_ERRORS].min(dim=1).values.sum()
    for key in LOSS_KEYS + (SOFT_TARGET_ENTROPY, BEST_MODE_PROBABILITY):
        state.running[key] += float(terms[key].detach()) * n
    state.running[SAMPLE_MIN_FDE] += float(fde_best)
    state.running[SAMPLES] += n
    state.running[SECONDS] += seconds


def _training_line(state: TrainState, run: Run) -> dict[str, Any]:
    """The epoch's metrics.jsonl line so far: the means of the running sums over every process's samples."""
    sums = dist_.all_sum([state.running[k] for k in SUMMED_KEYS + (SAMPLES,)], run.context, run.device)
    samples, seconds = sums[-1], state.running[SECONDS]
    line: dict[str, Any] = {EPOCH: state.epoch, STEP: state.step, LR: state.learning_rate}
    for key, value in zip(LOSS_KEYS + (TRAIN_MIN_FDE,), sums[:4]):
        line[key] = value / max(samples, 1)
    line[SAMPLES] = int(samples)
    line[SECONDS] = seconds
    line[SAMPLES_PER_S] = samples / seconds if seconds > 0 else 0.0
    for key, value in zip((SOFT_TARGET_ENTROPY, BEST_MODE_PROBABILITY), sums[4:6]):
        line[key] = value / max(samples, 1)
    return line


def _validate(state: TrainState, run: Run, line: dict[str, Any]) -> float:
    """The served weights (the EMA's, if kept) on the validation set at K = 6 and K = 1 (Argoverse 1
    convention) into `line`, with the selection value (`_selection_value`); returns that value."""
    start = time.perf_counter()
    predictor = ModelPredictor(state.served_model, run.device, run.dtype, "bf16" if run.bf16 else "none")
    results = evaluate_predictors({"model": predictor}, run.val, state.config, batch_size=state.settings.eval_batch_size,
                                  miss_threshold=state.settings.miss_threshold,
                                  strata=SPEED_STRATA if run.train_strata is not None else None)
    state.model.train()
    metrics = results["argoverse1"]["model"]
    for k in KS:
        for name in METRIC_KEYS:
            line[val_key(name, k)] = metrics[k_label(k)][name]
    line[VAL_SELECTION] = _selection_value(results, run, line)
    line[VAL_SECONDS] = time.perf_counter() - start
    return line[VAL_SELECTION]


def _selection_value(results: dict[str, Any], run: Run, line: dict[str, Any]) -> float:
    """minFDE at K = 6 of the validation samples, each speed stratum weighted by its share of the
    training split (selection "stratified"), or their plain mean ("plain", "last")."""
    if run.train_strata is None:
        return line[SELECTION_KEY]
    return stratified_metric(results, run.train_strata)


def _end_epoch(state: TrainState, run: Run) -> None:
    """Close the epoch: its line (training means, validation on rank 0, the best epoch) into
    metrics.jsonl and the history, the learning rate's schedule stepped, last.pt, and best.pt
    when the selection value improved (validation minFDE, else the training minFDE)."""
    line = _training_line(state, run)
    state.scheduler.step()
    state.epoch, state.batch_in_epoch = state.epoch + 1, 0
    main = run.context.is_main
    criterion = _validate(state, run, line) if main and run.val is not None else line[TRAIN_MIN_FDE]
    improved = main and (criterion < state.best_min_fde or state.settings.selection == "last")
    if improved:
        state.best_min_fde, state.best_epoch = criterion, state.epoch - 1
    line[BEST_EPOCH] = state.best_epoch
    state.running, state.metrics = zero_sums(), line
    run.history.append(line)
    if run.writes:
        append_line(run.out_dir / LOG, line)
    run.checkpoint(state, LAST)
    if improved:
        run.checkpoint(state, BEST)
    dist_.barrier(run.context)


__all__ = ["Run", "TrainResult", "resume_settings", "train"]
