"""`mmtp train`, `mmtp evaluate`, `mmtp predict`, `mmtp export-weights`, `mmtp consolidate`, `mmtp curves`:
the command line of `mmtp.torch_impl.training`.

It lives here, not inside `mmtp.torch_impl`, because importing any module of that package
imports torch (its `__init__` does), and building the `mmtp` parser must not
(tests/test_torch_bridge.py); every import of torch or of the package is inside a command.

    mmtp train --train DIR [DIR ...] [--val DIR ...] --out RUN [--settings FILE.json] [--epochs N] ...
               [--resume] [--plot]
    mmtp train --synthetic 512 --val-synthetic 128 --out RUN --config small.json
    torchrun --nproc-per-node 4 -m mmtp train --train ... --out RUN --device cuda      (DDP, one process per GPU)
    mmtp evaluate RUN/best.pt|WEIGHTS.npz DATA [DATA ...] [--train DIR ...] [--convention argoverse2] [--json]
    mmtp predict RUN/best.pt DATA [DATA ...] OUT.parquet|OUT.jsonl [--layout multi-agent] [--latest-per-track]
    mmtp export-weights RUN/best.pt OUT.npz
    mmtp consolidate CACHE [CACHE ...] OUT                 one memory-mapped .npy per array (any folder argument
                                                           above may be such a folder)
    mmtp curves RUN/metrics.jsonl OUT.png

Settings: defaults are the paper's recipe from the configuration; a JSON file (`--settings`)
overrides them, and flags override the file. With `--resume` (and no file) the run's own settings
from RUN/last.pt are the base instead. The effective settings go to RUN/settings.json.
"""

from __future__ import annotations

import json
from pathlib import Path

from mmtp.spec import CONFIG_METAVAR, PAPER, WINDOWS, named_configs_help, windows_help
from mmtp.spec.flags import (COUNT, DEVICE, OPTIONAL_COUNT, OPTIONAL_PROCESSES, SEED, ConfigArg, InputFile,
                             InputFolder, Integer, NewFolder, OutputFile, OutputFolder, Real, Text)
from mmtp.spec.arguments import CONVENTIONS

MAX_SYNTHETIC = 10_000_000  # synthetic samples are drawn into memory: 10^7 small ones fit, 10^20 never would
DATA = InputFolder(("cache folder", "consolidated folder"))
MODEL = InputFile(("checkpoint", "weights"))
SETTING_FLAGS = {  # flag -> (TrainSettings field, kind, help); the recipe's defaults are the configuration's
    "--epochs": ("epochs", COUNT, f"epochs (Config.epochs; the paper's {PAPER.epochs})"),
    "--batch-size": ("batch_size", COUNT, f"global batch (Config.batch_size; the paper's {PAPER.batch_size})"),
    "--lr": ("learning_rate", Real(0, open_low=True), f"NAdam learning rate (Config.learning_rate; the paper's {PAPER.learning_rate:g})"),
    "--lr-halving-epochs": ("lr_halving_epochs", COUNT, f"halve the learning rate every N epochs "
                                                      f"(Config.lr_halving_epochs; the paper's {PAPER.lr_halving_epochs})"),
    "--clip": ("gradient_clip_norm", Real(0), f"gradient-norm clip, 0 = none (Config.gradient_clip_norm; the paper's "
                                            f"{PAPER.gradient_clip_norm:g})"),
    "--alpha": ("loss_alpha", Real(0), f"L = L_score + alpha L_traj (Config.loss_alpha; the paper's {PAPER.loss_alpha:g})"),
    "--score-temperature": ("score_temperature", Real(0, open_low=True),
                            f"tau of L_score's soft targets softmax(-FDE / tau), metres (Config.score_temperature; "
                            f"the paper's {PAPER.score_temperature:g})"),
    "--ema-decay": ("ema_decay", Real(0, 1, open_high=True),
                    "per-step decay of the weights' moving average, which validation scores and checkpoints serve; "
                    "0 = none (0.999)"),
    "--selection": ("selection", Text("stratified, plain or last", r"stratified|plain|last", "plain"),
                    "best.pt: stratified (validation minFDE@6 reweighted to the training split's speed strata) | "
                    "plain | last (stratified)"),
    "--mirror": ("mirror_probability", Real(0, 1),
                 "mirror each training sample across the target's heading with this probability (0)"),
    "--heading-noise": ("heading_noise", Real(0), "turn each training sample by N(0, s^2) radians (0)"),
    "--init": ("init", MODEL, "start from these weights: a checkpoint (its served weights) or .npz (fine-tuning)"),
    "--seed": ("seed", SEED, "weights, order and dropout seed (0)"),
    "--device": ("device", DEVICE, "cpu | cuda | cuda:N (cpu)"),
    "--dtype": ("dtype", Text("float32 or float64", r"float32|float64", "float32"), "float32 | float64"),
    "--amp": ("amp", Text("auto, none or bf16", r"auto|none|bf16", "none"),
              "auto | none | bf16: bf16 autocast around the forward pass (auto: on CUDA)"),
    "--workers": ("workers", OPTIONAL_PROCESSES, "DataLoader workers (0)"),
    "--shuffle": ("shuffle", Text("uniform, files or none", r"uniform|files|none", "uniform"),
                  "uniform | files | none (uniform)"),
    "--checkpoint-every": ("checkpoint_every", OPTIONAL_COUNT, "also checkpoint every N steps (0: per epoch)"),
    "--max-steps": ("max_steps", OPTIONAL_COUNT, "stop after N optimiser steps (0: none)"),
    "--threads": ("threads", OPTIONAL_PROCESSES, "torch threads (0: torch's default)"),
    "--eval-batch-size": ("eval_batch_size", COUNT, "validation batch (256)"),
}


def _config(args):
    from mmtp.spec import Config

    config = Config.resolve(getattr(args, "config", None))
    if getattr(args, "windows", None):
        config = config.with_windows(args.windows)
    if getattr(args, "dropout", None) is not None:
        config = config.replace(dropout=args.dropout)
    return config


def _settings(args):
    """--settings FILE, else (with --resume) the checkpoint's settings, else the defaults; the flags over them."""
    from mmtp.torch_impl.training.settings import TrainSettings
    from mmtp.torch_impl.training.trainer import resume_settings

    if args.settings:
        settings = TrainSettings.from_file(args.settings)
    elif getattr(args, "resume", False):
        settings = resume_settings(Path(args.out) / "last.pt")
    else:
        settings = TrainSettings()
    changes = {field: getattr(args, flag[2:].replace("-", "_")) for flag, (field, _, _) in SETTING_FLAGS.items()
               if getattr(args, flag[2:].replace("-", "_")) is not None}
    return settings.replace(**changes)


def _data(paths, synthetic, seed, config):
    from mmtp.scenes import synthetic_samples

    if paths:
        return [str(p) for p in paths]
    if synthetic:
        return synthetic_samples(config, synthetic, seed)
    return None


def cmd_train(args) -> int:
    from mmtp.spec.schema import LOSS, MIN_ADE, MIN_FDE
    from mmtp.torch_impl.training.evaluate import KS
    from mmtp.torch_impl.training.metrics_log import EPOCH, SAMPLES_PER_S, SELECTION_KEY, STEP, val_key
    from mmtp.torch_impl.training.trainer import train

    config = _config(args)
    settings = _settings(args)
    train_data = _data(args.train, args.synthetic, 0, config)
    if train_data is None:
        raise ValueError("give --train DIR... (caches from `mmtp scenes encode`) or --synthetic N")
    val_data = _data(args.val, args.val_synthetic, 1, config)
    result = train(config, settings, train_data, val_data, out_dir=args.out, progress=not args.no_progress,
                   resume=args.resume, plot=args.plot)
    last = result.history[-1] if result.history else {}
    shown = (EPOCH, STEP, LOSS, SELECTION_KEY, val_key(MIN_ADE, KS[0]), SAMPLES_PER_S)
    summary = {k: v for k, v in last.items() if k in shown}
    best = (f"best epoch {result.best_epoch + 1} ({MIN_FDE} {result.best_min_fde:.4f})" if result.best_epoch >= 0
            else "no epoch finished")
    stopped = " (stopped at --max-steps)" if result.stopped_early else ""
    print(f"trained {result.epoch} epochs, {result.step} steps{stopped}; {best}; last epoch: {json.dumps(summary)}; "
          f"-> {args.out}")
    return 0


def _load(path, args):
    import torch

    from mmtp.torch_impl.training.checkpoint import load_model

    return load_model(path, device=args.device, dtype=torch.float32)


def cmd_evaluate(args) -> int:
    from mmtp.torch_impl.training.evaluate import evaluate_model, format_table

    model = _load(args.model, args)
    conventions = CONVENTIONS if args.convention == "both" else (args.convention,)
    results = evaluate_model(model, [str(p) for p in args.data], model.config,
                             train_data=[str(p) for p in args.train] if args.train else None,
                             conventions=conventions, batch_size=args.batch_size, device=args.device,
                             progress=not args.no_progress)
    if args.train is None:
        results["note"] = "physics probabilities uniform: pass --train DIR to fit them on the training split"
    print(json.dumps(results, indent=2) if args.json else format_table(results))
    if not args.json and args.train is None:
        print(results["note"])
    return 0


def cmd_predict(args) -> int:
    from mmtp.torch_impl import Predictor
    from mmtp.torch_impl.training.predict import latest_per_track, predictions, write_jsonl, write_submission

    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    predictor = Predictor.from_checkpoint(args.model, device=args.device)
    records = predictions(predictor, [str(p) for p in args.data], predictor.config, args.batch_size)
    if args.latest_per_track:
        records = latest_per_track(records)
    out = Path(args.out)
    if out.suffix.lower() == ".parquet":
        n = write_submission(records, out, layout=args.layout, require_av2_horizon=not args.any_horizon)
        print(f"{n} tracks -> {out} (Argoverse 2 submission parquet, {args.layout} layout)")
    else:  # .jsonl: the only other suffix the argument admits
        n = write_jsonl(records, out)
        print(f"{n} predictions -> {out} (JSON lines, city frame)")
    return 0


def cmd_export(args) -> int:
    from mmtp.torch_impl.training.checkpoint import export_weights

    print(f"-> {export_weights(args.checkpoint, args.out)} (canonical weights; mmtp.spec.load_weights reads them)")
    return 0


def cmd_curves(args) -> int:
    from mmtp.torch_impl.training.curves import plot_learning_curves

    print(f"-> {plot_learning_curves(args.metrics, args.out)}")
    return 0


def cmd_consolidate(args) -> int:
    from mmtp.scenes.consolidated import ConsolidatedDataset, consolidate

    out = consolidate(args.caches, args.out)
    print(f"{len(ConsolidatedDataset(out))} samples -> {out} (one memory-mapped .npy per array)")
    return 0


def register(subparsers) -> None:
    """Add train, evaluate, predict, export-weights, consolidate and curves to `mmtp`'s subparsers."""
    _add_train(subparsers)
    _add_evaluate_and_predict(subparsers)
    _add_file_commands(subparsers)


def _add_train(subparsers) -> None:
    """`mmtp train`: data, run folder, configuration, every setting flag, resumption."""
    p = subparsers.add_parser("train", help="train the model (the paper's recipe by default)",
                              description="Train MultiModalTransformer (the paper's recipe by default).")
    p.add_argument("--train", nargs="+", type=DATA, metavar="DIR", help="cache folders from `mmtp scenes encode`")
    p.add_argument("--val", nargs="+", type=DATA, metavar="DIR", help="validation cache folders")
    p.add_argument("--synthetic", type=Integer(1, MAX_SYNTHETIC), metavar="N",
                   help="train on N synthetic samples (seed 0)")
    p.add_argument("--val-synthetic", type=Integer(1, MAX_SYNTHETIC), metavar="N",
                   help="validate on N synthetic samples (seed 1)")
    p.add_argument("--out", required=True, type=OutputFolder(),
                   help="run folder: settings.json, metrics.jsonl, last.pt, best.pt")
    p.add_argument("--config", type=ConfigArg(), metavar=CONFIG_METAVAR, help=named_configs_help())
    p.add_argument("--windows", choices=tuple(WINDOWS), help=windows_help() + " (default: the configuration's)")
    p.add_argument("--dropout", type=Real(0, 1, open_high=True), help=f"Config.dropout (the paper's {PAPER.dropout:g})")
    p.add_argument("--settings", type=InputFile(("settings",)), metavar="FILE.json", help="TrainSettings JSON (flags override it)")
    for flag, (_, kind, text) in SETTING_FLAGS.items():
        p.add_argument(flag, type=kind, default=None, help=text)
    p.add_argument("--resume", action="store_true", help="continue from RUN/last.pt (a fresh start if none)")
    p.add_argument("--plot", action="store_true", help="draw RUN/learning_curves.png at the end")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (one line per epoch stays)")
    p.set_defaults(func=cmd_train)


def _add_evaluate_and_predict(subparsers) -> None:
    """`mmtp evaluate` and `mmtp predict`: a model on cache folders."""
    p = subparsers.add_parser("evaluate", help="metrics of a checkpoint or .npz weights and the two baselines")
    p.add_argument("model", type=MODEL, help="a checkpoint (.pt) or canonical weights (.npz)")
    p.add_argument("data", nargs="+", type=DATA, help="cache folders")
    p.add_argument("--train", nargs="+", type=DATA, metavar="DIR", help="fit the physics baseline's probabilities here")
    p.add_argument("--convention", choices=CONVENTIONS + ("both",), default=CONVENTIONS[0],
                   help="metric convention: argoverse1 (top-K by probability, renormalised; default), argoverse2 "
                        "(av2-api: every submitted mode), or both")
    p.add_argument("--batch-size", type=COUNT, default=256, help="samples per forward pass (default 256; memory only)")
    p.add_argument("--device", type=DEVICE, default="cpu", help="cpu (default), cuda or cuda:N")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON instead of the table")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_evaluate)

    p = subparsers.add_parser("predict", help="predictions in the city frame: .parquet (AV2 submission) or .jsonl",
                              description="Predict every sample of the cache folders (with or without a future) "
                                          "in the city frame.")
    p.add_argument("model", type=MODEL, help="a checkpoint (.pt) or canonical weights (.npz)")
    p.add_argument("data", nargs="+", type=DATA,
                   help="cache folders (a test split: `mmtp scenes encode ... --split test`)")
    p.add_argument("out", type=OutputFile((".parquet", ".jsonl")),
                   help="OUT.parquet (Argoverse 2 submission) or OUT.jsonl (one line per (track, step))")
    p.add_argument("--layout", choices=("single-agent", "multi-agent"), default="single-agent",
                   help="parquet: single-agent (one track per scenario, its own probabilities) or multi-agent (the "
                        "scenario's tracks share one probability vector over joint worlds, as av2's reader keeps it)")
    p.add_argument("--threads", type=OPTIONAL_PROCESSES, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--latest-per-track", action="store_true",
                   help="keep each track's sample at its latest step (the one a challenge scores): a sensor log "
                        "encodes every track at many steps, a submission holds one per track")
    p.add_argument("--batch-size", type=COUNT, default=256, help="samples per forward pass (default 256; memory only)")
    p.add_argument("--device", type=DEVICE, default="cpu", help="cpu (default), cuda or cuda:N")
    p.add_argument("--any-horizon", action="store_true",
                   help=f"write a parquet even if T_f != {WINDOWS['av2'][1]} (not submittable)")
    p.set_defaults(func=cmd_predict)


def _add_file_commands(subparsers) -> None:
    """`mmtp export-weights`, `mmtp consolidate`, `mmtp curves`: one file or folder into another."""
    p = subparsers.add_parser("export-weights", help="a checkpoint's model as canonical .npz weights")
    p.add_argument("checkpoint", type=InputFile(("checkpoint",)), help="a training checkpoint (RUN/best.pt or RUN/last.pt)")
    p.add_argument("out", type=OutputFile((".npz",)),
                   help="OUT.npz: canonical weights with their configuration (mmtp.spec.load_weights reads it)")
    p.set_defaults(func=cmd_export)

    p = subparsers.add_parser("consolidate", help="cache folders -> one memory-mappable folder (fast random access)")
    p.add_argument("caches", nargs="+", type=InputFolder(("cache folder",)), help="cache folders from `mmtp scenes encode`")
    p.add_argument("out", type=NewFolder(), help="a new folder")
    p.set_defaults(func=cmd_consolidate)

    p = subparsers.add_parser("curves", help="learning curves of a run as a PNG")
    p.add_argument("metrics", type=InputFile(("metrics log",)), help="RUN/metrics.jsonl")
    p.add_argument("out", type=OutputFile((".png", ".svg", ".pdf")), help="OUT.png (or .svg, .pdf)")
    p.set_defaults(func=cmd_curves)


__all__ = ["register"]
