"""`train`: the paper's recipe on `MultiModalTransformer`, resumable at any step, on one or many processes.

Per step (paper, Sec. III-C and IV-A):

    out   = model(batch)                                   (bf16 autocast around it: amp "bf16", or "auto" on CUDA)
    L     = L_score + alpha * L_traj                       mmtp.torch_impl.loss (winner takes all)
    g     = dL/dtheta                                      averaged over processes by DDP
    g     = g * min(1, c / ||g||_2)                        clip_grad_norm_(c = gradient_clip_norm)
    theta = NAdam(theta, g, lr(epoch))                     lr(epoch) = lr_0 * 0.5 ** floor(epoch / 20)

After every epoch: validation at K = 6 and K = 1 (`evaluate.evaluate_predictors`, Argoverse 1
convention), one JSON line in `metrics.jsonl`, `last.pt`, and `best.pt` when the validation
minFDE improved (training minFDE when there is no validation set). With `checkpoint_every`
the run also writes `last.pt` every that many steps, mid-epoch.

Resumption (`resume=True`, or a checkpoint path): model, optimiser, scheduler, every RNG and the
sampler position are restored and the steps already taken in the epoch are skipped, so the run
continues with the same batches and the same dropout masks: an interrupted and resumed run ends
bit-identical to one that was never interrupted (tests/test_training_resume.py, SIGKILL
mid-epoch, at whatever step the run has reached). `metrics.jsonl` keeps only the lines of
epochs the checkpoint had finished.

Files in `out_dir`: settings.json (resolved settings, config, data), metrics.jsonl, last.pt,
best.pt, and, with `plot=True`, learning_curves.png.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmtp.spec import Config, init_weights

from . import distributed as dist_
from .checkpoint import (FORMAT, VERSION, Checkpoint, atomic_torch_save, capture_rng, load_checkpoint, restore_rng)
from .data import TrainingData, as_dataset, batch_loader, epoch_order, model_inputs, step_batches
from .evaluate import ModelPredictor, evaluate_predictors
from .settings import TrainSettings

DTYPES = {"float32": torch.float32, "float64": torch.float64}
# Settings a resumed run may change: none of them changes the arithmetic of a step.
FREE_ON_RESUME = ("epochs", "max_steps", "workers", "checkpoint_every", "eval_batch_size", "threads", "device")


@dataclass
class TrainResult:
    model: Any  # the trained MultiModalTransformer (unwrapped), in eval mode
    out_dir: Path | None
    history: list[dict[str, Any]] = field(default_factory=list)  # the metrics.jsonl lines of this run's epochs
    epoch: int = 0  # epochs completed
    step: int = 0  # optimiser steps taken
    best_min_fde: float = math.inf
    best_epoch: int = -1
    stopped_early: bool = False  # max_steps reached

    @property
    def last_checkpoint(self) -> Path | None:
        return None if self.out_dir is None else self.out_dir / "last.pt"

    @property
    def best_checkpoint(self) -> Path | None:
        return None if self.out_dir is None else self.out_dir / "best.pt"


def _checkpoint(path, model, optimizer, scheduler, config, settings, data, epoch, batch_in_epoch, step, running,
                best, best_epoch, metrics) -> None:
    atomic_torch_save({
        "format": FORMAT, "version": VERSION,
        "config": config.to_json(), "settings": settings.to_json(), "encoding": json.dumps(data.encoding),
        "model": model.state_dict(), "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(),
        "rng": capture_rng(), "sampler": {"seed": settings.seed, "epoch": epoch, "batch_in_epoch": batch_in_epoch},
        "epoch": epoch, "step": step, "running": dict(running), "best_min_fde": float(best), "best_epoch": best_epoch,
        "metrics": json.dumps(metrics),
    }, path)


def _resume_source(resume, out_dir: Path | None) -> Path | None:
    if resume is False or resume is None:
        return None
    if resume is True:
        if out_dir is None:
            raise ValueError("resume: give out_dir (its last.pt is resumed) or a checkpoint path")
        path = out_dir / "last.pt"
        return path if path.exists() else None  # nothing to resume: start fresh
    return Path(resume)


def train(config: Config, settings: TrainSettings | None = None, train_data=None, val_data=None,
          out_dir: str | Path | None = None, progress: bool = True, *, resume: bool | str | Path = False,
          plot: bool = False) -> TrainResult:
    """Train a MultiModalTransformer of `config` on `train_data` (see `data.as_dataset`:
    synthetic Samples, cache folder(s), a Dataset), validating on `val_data` each epoch.

    `settings` default to the paper's recipe read from `config`. `out_dir` None keeps nothing on
    disk (no checkpoints, no resumption). Under torchrun (WORLD_SIZE in the environment) each
    process runs this same call: DDP, the rank's share of each global batch, validation,
    logging and checkpoints on rank 0. `settings.threads` sets torch's thread count for the run
    and the previous count is restored at the end. Returns a TrainResult.
    """
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
    settings = (settings or TrainSettings()).resolve(config)
    if train_data is None:
        raise ValueError("train_data: expected Samples or cache folder(s), got None")
    context = dist_.from_environment()
    device = dist_.resolve_device(settings.device, context)
    threads = torch.get_num_threads()
    dist_.setup(context, device)
    try:
        return _train(config, settings, as_dataset(train_data, config),
                      None if val_data is None else as_dataset(val_data, config),
                      None if out_dir is None else Path(out_dir), progress, resume, plot, context, device)
    finally:
        dist_.teardown(context)
        torch.set_num_threads(threads)  # `settings.threads` holds for this run only


def _train(config, settings, data: TrainingData, val: TrainingData | None, out_dir, progress, resume, plot, context,
           device) -> TrainResult:
    from torch.nn.parallel import DistributedDataParallel
    from tqdm import tqdm

    from mmtp.torch_impl import MultiModalTransformer, loss

    if settings.threads:
        torch.set_num_threads(settings.threads)
    dtype = DTYPES[settings.dtype]
    main = context.is_main
    bf16 = settings.uses_bf16(device)
    if settings.batch_size % context.world_size:
        raise ValueError(f"batch_size: the global batch {settings.batch_size} does not split over "
                         f"{context.world_size} processes")

    # --- a fresh start: seeds, weights from the contract's deterministic init ---------------
    import random
    random.seed(settings.seed)
    np.random.seed(settings.seed)
    torch.manual_seed(settings.seed)
    model = MultiModalTransformer(config, settings.attention).load_canonical(init_weights(config, settings.seed))
    model = model.to(device=device, dtype=dtype)
    optimizer = torch.optim.NAdam(model.parameters(), lr=settings.learning_rate)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=settings.lr_halving_epochs, gamma=0.5)
    epoch, skip, step, best, best_epoch = 0, 0, 0, math.inf, -1
    running = {"loss": 0.0, "score_loss": 0.0, "trajectory_loss": 0.0, "min_fde": 0.0, "samples": 0.0,
               "seconds": 0.0}

    source = _resume_source(resume, out_dir)
    if source is None and not resume and out_dir is not None and (out_dir / "last.pt").exists():
        raise ValueError(f"{out_dir}: already holds a run (last.pt); resume it (--resume) or train into a new folder")
    if source is not None:  # --- resumption: everything from the checkpoint ------------------
        ckpt: Checkpoint = load_checkpoint(source, config)
        have = ckpt.settings
        diff = {k: (v, have.get(k)) for k, v in settings.to_dict().items()
                if have.get(k) != v and k not in FREE_ON_RESUME}
        if diff:
            raise ValueError(f"resume {source}: the settings differ from the checkpoint's: {diff} (given, checkpoint)")
        model.load_state_dict(ckpt.model)
        optimizer.load_state_dict(ckpt.optimizer)
        scheduler.load_state_dict(ckpt.scheduler)
        restore_rng(ckpt.rng)
        epoch, skip, step = ckpt.epoch, int(ckpt.sampler.get("batch_in_epoch", 0)), ckpt.step
        best, best_epoch, running = ckpt.best_min_fde, ckpt.best_epoch, dict(ckpt.running)

    if out_dir is not None and main:
        out_dir.mkdir(parents=True, exist_ok=True)
        (out_dir / "settings.json").write_text(json.dumps({
            "settings": settings.to_dict(), "config": config.to_dict(), "train": data.sources,
            "val": None if val is None else val.sources, "world_size": context.world_size,
            "encoding": data.encoding}, indent=2, sort_keys=True))
        log = out_dir / "metrics.jsonl"
        kept = [line for line in (log.read_text().splitlines() if log.exists() else [])
                if line.strip() and json.loads(line)["epoch"] < epoch]
        log.write_text("".join(line + "\n" for line in kept))  # drop lines of epochs the checkpoint had not finished

    net = model
    if context.distributed:
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    result = TrainResult(model, out_dir, epoch=epoch, step=step, best_min_fde=best, best_epoch=best_epoch)

    def save(path_name, epoch_, batch_in_epoch, metrics):
        if out_dir is not None and main:
            _checkpoint(out_dir / path_name, model, optimizer, scheduler, config, settings, data, epoch_,
                        batch_in_epoch, step, running, best, best_epoch, metrics)

    while epoch < settings.epochs:
        order = epoch_order(data.group_sizes, settings.seed, epoch, settings.shuffle)
        batches = step_batches(order, settings.batch_size, context.rank, context.world_size)
        loader = batch_loader(data, batches[skip:], settings.workers, seed=settings.seed * 1000 + epoch,
                              pin_memory=device.type == "cuda")
        lr = optimizer.param_groups[0]["lr"]
        bar = tqdm(total=len(batches), initial=skip, disable=not (progress and main), unit="batch",
                   desc=f"epoch {epoch + 1}/{settings.epochs}", dynamic_ncols=True, leave=False)
        model.train()
        tick = time.perf_counter()
        position = skip
        for batch in loader:
            inputs, future = model_inputs(batch, device, dtype)
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                out = net(*inputs)
            terms = loss(out["trajectories"].to(dtype), out["scores"].to(dtype), future, settings.loss_alpha,
                         settings.smooth_l1_beta, validate=False)
            optimizer.zero_grad(set_to_none=True)
            terms["loss"].backward()
            if settings.gradient_clip_norm > 0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), settings.gradient_clip_norm)
            optimizer.step()
            step += 1
            position += 1
            n = len(future)
            with torch.no_grad():
                fde_best = terms["final_displacement_errors"].min(dim=1).values.sum()
            for key, value in (("loss", terms["loss"]), ("score_loss", terms["score_loss"]),
                               ("trajectory_loss", terms["trajectory_loss"])):
                running[key] += float(value.detach()) * n
            running["min_fde"] += float(fde_best)
            running["samples"] += n
            now = time.perf_counter()
            running["seconds"] += now - tick
            tick = now
            bar.update(1)
            bar.set_postfix(loss=f"{float(terms['loss'].detach()):.3f}", lr=f"{lr:.2e}", refresh=False)
            done = settings.max_steps and step >= settings.max_steps
            if (settings.checkpoint_every and step % settings.checkpoint_every == 0 and position < len(batches)) or (
                    done and position < len(batches)):
                save("last.pt", epoch, position, {})
            if done and position < len(batches):
                bar.close()
                result.stopped_early = True
                result.epoch, result.step = epoch, step
                model.eval()
                return result
        bar.close()
        sums = dist_.all_sum([running[k] for k in ("loss", "score_loss", "trajectory_loss", "min_fde", "samples")],
                             context, device)
        line: dict[str, Any] = {"epoch": epoch, "step": step, "lr": lr}
        for key, value in zip(("loss", "score_loss", "trajectory_loss", "train_minFDE_all_modes"), sums[:4]):
            line[key] = value / max(sums[4], 1)
        line["samples"] = int(sums[4])
        line["seconds"] = running["seconds"]
        line["samples_per_s"] = sums[4] / running["seconds"] if running["seconds"] > 0 else 0.0
        scheduler.step()
        epoch += 1
        if main and val is not None:
            start = time.perf_counter()
            predictor = ModelPredictor(model, device, dtype, "bf16" if bf16 else "none")
            metrics = evaluate_predictors({"model": predictor}, val, config, batch_size=settings.eval_batch_size,
                                          miss_threshold=settings.miss_threshold)["argoverse1"]["model"]
            model.train()
            for k, m in metrics.items():
                for name, value in m.items():
                    line[f"val_{name}_{k}"] = value
            line["val_seconds"] = time.perf_counter() - start
            criterion = metrics["K=6"]["minFDE"]
        else:
            criterion = line["train_minFDE_all_modes"]
        improved = main and criterion < best
        if improved:
            best, best_epoch = criterion, epoch - 1
        line["best_epoch"] = best_epoch
        running = {k: 0.0 for k in running}
        result.history.append(line)
        if out_dir is not None and main:
            with open(out_dir / "metrics.jsonl", "a") as f:
                f.write(json.dumps(line) + "\n")
        save("last.pt", epoch, 0, line)
        if improved:
            save("best.pt", epoch, 0, line)
        dist_.barrier(context)
        skip = 0
        if settings.max_steps and step >= settings.max_steps:
            result.stopped_early = epoch < settings.epochs
            break
    result.epoch, result.step, result.best_min_fde, result.best_epoch = epoch, step, best, best_epoch
    if plot and out_dir is not None and main:
        from .curves import plot_learning_curves
        plot_learning_curves(out_dir / "metrics.jsonl", out_dir / "learning_curves.png")
    model.eval()
    return result


__all__ = ["TrainResult", "train"]
