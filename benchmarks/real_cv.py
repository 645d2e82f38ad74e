"""Leave-one-source-out cross-validation on the shared real Argoverse 2 data (benchmarks/real_cv.md).

    python -m mmtp.benchmarks.real_cv OUT [--data DIR] [--seeds 0 1 2] [--holdout NAME ...] [training flags]

The four real sources of the shared data (one scenario, three sensor logs) are encoded once into
OUT/cache (every eligible target at every `--stride`-th eligible step). For each held-out source
and each seed, the model is trained on the other three with one torch thread and no validation
set, and its final served weights (the EMA of the weights, when kept: no checkpoint is chosen on
anything the held-out source could influence) are scored on the held-out source beside the two
baselines, whose physics probabilities are fitted on the same three training sources. Each
(fold, seed) appends one JSON line to OUT/results.jsonl, so an interrupted run continues where
it stopped (a line of other settings is not reused); the summary is printed at the end.
`--jobs N` runs N of them at once, each in its own process on one thread (the figures are the
same: every run is deterministic on its one thread).

With `--pretrain N`, one run first trains on N synthetic samples (`mmtp.scenes.synthetic_samples`,
seed 100) and every fold starts from its weights (`TrainSettings.init`); its cost is reported
apart, as it is paid once for all folds.

The summary, per predictor and K: the mean over held-out sources of each source's seed mean,
the spread of those source means (min-max), and the seed spread (the largest, over sources, of
the seeds' max - min); then every fold's seed mean and seed range, and the goals.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec.schema import BRIER_MIN_FDE, MIN_FDE
from mmtp.spec.files import append_line, write_json

SOURCES = {  # name -> path under MMTP_ARGOVERSE2_DIR (the shared data's README)
    "scenario": "scenarios/0a1e6f0a-1817-4a98-b02e-db8c9327d151",
    "log_3b3570b4": "sensor_logs/3b3570b4-7b0b-3268-a571-b0889dbf40b6",
    "log_7fab2350": "sensor_logs/7fab2350-7eaf-3b7e-a39d-6937a4c1bede",
    "log_adcf7d18": "sensor_logs/adcf7d18-0510-35b0-a2fa-b4cea13a6d76",
}
PREDICTORS = ("model", "constant_velocity", "physics")
GOAL_MIN_FDE_REDUCTION = 0.15  # minFDE@6 at least 15% below the six-mode physics baseline's
PRETRAIN_SEED = 100


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m mmtp.benchmarks.real_cv", description=__doc__.split("\n\n")[0])
    p.add_argument("out", help="folder for the caches, the runs and results.jsonl")
    p.add_argument("--data", default=os.environ.get("MMTP_ARGOVERSE2_DIR"),
                   help="the shared Argoverse 2 folder (default: $MMTP_ARGOVERSE2_DIR)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--holdout", nargs="+", choices=tuple(SOURCES), default=list(SOURCES),
                   help="the held-out sources (folds) to run")
    p.add_argument("--config", default="real_small", help="a named configuration or a Config JSON file")
    p.add_argument("--stride", type=int, default=1, help="every N-th eligible current step (1: every step)")
    p.add_argument("--epochs", type=int, default=8)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-halving-epochs", type=int, default=3)
    p.add_argument("--dropout", type=float, default=None, help="Config.dropout (default: the configuration's)")
    p.add_argument("--temperature", type=float, default=None,
                   help="Config.score_temperature, metres (default: the configuration's)")
    p.add_argument("--shuffle", default="uniform")
    p.add_argument("--ema-decay", type=float, default=0.999)
    p.add_argument("--mirror", type=float, default=0.0, help="TrainSettings.mirror_probability")
    p.add_argument("--heading-noise", type=float, default=0.0, help="TrainSettings.heading_noise, radians")
    p.add_argument("--pretrain", type=int, default=0, metavar="N", help="pretrain on N synthetic samples first")
    p.add_argument("--pretrain-epochs", type=int, default=4)
    p.add_argument("--jobs", type=int, default=1, help="runs at once, each in its own process on one thread (1)")
    p.add_argument("--summary-only", action="store_true", help="print the summary of OUT/results.jsonl and stop")
    return p


def _config(args):
    from mmtp.spec import Config

    config = Config.resolve(args.config)
    if args.dropout is not None:
        config = config.replace(dropout=args.dropout)
    if args.temperature is not None:
        config = config.replace(score_temperature=args.temperature)
    return config


def _settings(args, seed: int, init: str = ""):
    from mmtp.torch_impl.training import TrainSettings

    return TrainSettings(epochs=args.epochs, batch_size=args.batch_size, learning_rate=args.lr,
                         lr_halving_epochs=args.lr_halving_epochs, seed=seed, threads=1, shuffle=args.shuffle,
                         ema_decay=args.ema_decay, mirror_probability=args.mirror, heading_noise=args.heading_noise,
                         selection="last", init=init)


def _fingerprint(config, args) -> str:
    """What a results line was made with: the configuration, the data and the settings but the seed."""
    settings = _settings(args, 0).to_dict()
    settings.pop("seed")
    settings.pop("init")
    what = {"config": config.to_dict(), "stride": args.stride, "settings": settings, "pretrain": args.pretrain,
            "pretrain_epochs": args.pretrain_epochs if args.pretrain else 0}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()[:16]


def encode_sources(data: Path, out: Path, config, stride: int) -> dict[str, Path]:
    """Each source's cache folder (encoded unless already complete): every eligible target at every
    `stride`-th eligible step."""
    from mmtp.scenes import encode_dataset
    from mmtp.scenes.encoding import EncodingOptions

    options = EncodingOptions(targets="all", steps="all", step_stride=stride)
    folders = {}
    for name, rel in SOURCES.items():
        folder = out / "cache" / f"stride{stride}" / name
        if not (folder / "index.json").exists():
            encode_dataset(data / rel, folder, config, options, progress=False)
        folders[name] = folder
    return folders


def _pretrain(args, config, out: Path) -> tuple[str, dict[str, Any]]:
    """The synthetic pretraining run (once): its last.pt and what it cost."""
    from mmtp.scenes import synthetic_samples
    from mmtp.torch_impl.training import TrainSettings, train

    folder = out / "pretrain" / f"n{args.pretrain}-e{args.pretrain_epochs}-{_fingerprint(config, args)}"
    done = folder / "cost.json"
    if done.exists():
        return str(folder / "last.pt"), json.loads(done.read_text())
    start, cpu = time.perf_counter(), time.process_time()
    samples = synthetic_samples(config, args.pretrain, PRETRAIN_SEED)
    encoded = time.process_time() - cpu
    settings = TrainSettings(epochs=args.pretrain_epochs, batch_size=args.batch_size, learning_rate=args.lr,
                             lr_halving_epochs=max(1, args.pretrain_epochs), seed=PRETRAIN_SEED, threads=1,
                             ema_decay=args.ema_decay, selection="last")
    train(config, settings, samples, None, out_dir=folder, progress=False)
    cost = {"samples": args.pretrain, "epochs": args.pretrain_epochs, "encode_cpu_s": encoded,
            "cpu_s": time.process_time() - cpu, "wall_s": time.perf_counter() - start}
    write_json(done, cost)
    return str(folder / "last.pt"), cost


def run_fold(holdout: str, seed: int, folders: dict[str, Path], config, args, out: Path, init: str) -> dict[str, Any]:
    """Train on every source but `holdout` with `seed`; score the served weights on `holdout`
    (all of it on one torch thread)."""
    import torch

    from mmtp.torch_impl.training import evaluate_model, train

    torch.set_num_threads(1)

    train_dirs = [str(folders[n]) for n in SOURCES if n != holdout]
    run_dir = out / "runs" / _fingerprint(config, args) / holdout / f"seed{seed}"
    if (run_dir / "last.pt").exists():  # an unfinished run of a killed benchmark: start it again
        for name in ("last.pt", "best.pt", "metrics.jsonl"):
            (run_dir / name).unlink(missing_ok=True)
    start, cpu = time.perf_counter(), time.process_time()
    result = train(config, _settings(args, seed, init), train_dirs, None, out_dir=run_dir, progress=False)
    train_cpu, train_wall = time.process_time() - cpu, time.perf_counter() - start
    from mmtp.torch_impl.training.evaluate import SPEED_STRATA

    metrics = evaluate_model(result.model, str(folders[holdout]), config, train_data=train_dirs, strata=SPEED_STRATA)
    last = result.history[-1]
    return {"holdout": holdout, "seed": seed, "fingerprint": _fingerprint(config, args), "train_sources": train_dirs,
            "train_samples": last["samples"], "train_cpu_s": train_cpu, "train_wall_s": train_wall,
            "cpu_s": time.process_time() - cpu, "last_epoch": {k: v for k, v in last.items()},
            "metrics": metrics}


def _read_results(path: Path, fingerprint: str) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    lines = [json.loads(s) for s in path.read_text().splitlines() if s.strip()]
    return [d for d in lines if d.get("fingerprint") == fingerprint]


def _range(values) -> str:
    return f"{min(values):.3f}-{max(values):.3f}"


def summarise(results: list[dict[str, Any]], metric_keys=None) -> str:
    """The summary table (module docstring) of the results lines of one fingerprint."""
    from mmtp.torch_impl.training.evaluate import METRIC_KEYS, k_label

    metric_keys = metric_keys or METRIC_KEYS
    holdouts = [h for h in SOURCES if any(r["holdout"] == h for r in results)]
    seeds = sorted({r["seed"] for r in results})

    def values(h, name, k, m):
        return [r["metrics"]["argoverse1"][name][k_label(k)][m] for r in results if r["holdout"] == h]

    lines = [f"{len(holdouts)} held-out sources x seeds {seeds}; mean over sources of the seed means "
             f"[range of the source means] (largest seed range of a source)"]
    lines.append(f"{'predictor':<18} {'K':>2} " + " ".join(f"{m:>27}" for m in metric_keys))
    for name in PREDICTORS:
        for k in (6, 1):
            cells = []
            for m in metric_keys:
                fold_means = [float(np.mean(values(h, name, k, m))) for h in holdouts]
                seed_ranges = [max(values(h, name, k, m)) - min(values(h, name, k, m)) for h in holdouts]
                cells.append(f"{np.mean(fold_means):.3f} [{_range(fold_means)}] ({max(seed_ranges):.3f})")
            lines.append(f"{name:<18} {k:>2} " + " ".join(f"{c:>27}" for c in cells))
    lines.append("")
    lines.append("per held-out source: seed mean (seed min-max); baselines have no seed")
    lines.append(f"{'held out':<14} {'samples':>7} {'predictor':<18} {'K':>2} " + " ".join(f"{m:>21}" for m in metric_keys))
    for h in holdouts:
        n = next(r["metrics"]["samples"] for r in results if r["holdout"] == h)
        for name in PREDICTORS:
            for k in (6, 1):
                cells = []
                for m in metric_keys:
                    v = values(h, name, k, m)
                    cells.append(f"{np.mean(v):.3f}" + (f" ({_range(v)})" if name == "model" else ""))
                lines.append(f"{h:<14} {n:>7} {name:<18} {k:>2} " + " ".join(f"{c:>21}" for c in cells))
    lines.append("")
    lines.extend(_goals(results, holdouts))
    cpu = [r["cpu_s"] for r in results]
    lines.append(f"cost: {len(results)} runs, CPU per run (training + scoring, one thread) {min(cpu):.0f}-{max(cpu):.0f} s, "
                 f"per fold of {len(seeds)} seeds up to "
                 f"{max(sum(r['cpu_s'] for r in results if r['holdout'] == h) for h in holdouts) / 60:.1f} min")
    return "\n".join(lines)


def _goals(results, holdouts) -> list[str]:
    """The goals, each with its margin: model against the baselines, averaged over held-out sources."""
    from mmtp.torch_impl.training.evaluate import k_label

    def fold_mean(h, name, k, m):
        return float(np.mean([r["metrics"]["argoverse1"][name][k_label(k)][m] for r in results if r["holdout"] == h]))

    def mean(name, k, m):
        return float(np.mean([fold_mean(h, name, k, m) for h in holdouts]))

    out = ["goals (means over held-out sources):"]
    reduction = [1 - fold_mean(h, "model", 6, MIN_FDE) / fold_mean(h, "physics", 6, MIN_FDE) for h in holdouts]
    avg = float(np.mean(reduction))
    out.append(f"  {MIN_FDE}@6 below physics by {avg:+.1%} (per source {', '.join(f'{x:+.1%}' for x in reduction)}); "
               f"goal >= {GOAL_MIN_FDE_REDUCTION:.0%}: {'met' if avg >= GOAL_MIN_FDE_REDUCTION else 'missed'}")
    for label, name_a, k_a, m, name_b, k_b in (
            (f"{MIN_FDE}@1 vs constant velocity", "model", 1, MIN_FDE, "constant_velocity", 1),
            (f"{BRIER_MIN_FDE}@6 vs constant velocity", "model", 6, BRIER_MIN_FDE, "constant_velocity", 6),
            (f"{BRIER_MIN_FDE}@6 vs physics", "model", 6, BRIER_MIN_FDE, "physics", 6)):
        a, b = mean(name_a, k_a, m), mean(name_b, k_b, m)
        wins = sum(fold_mean(h, name_a, k_a, m) < fold_mean(h, name_b, k_b, m) for h in holdouts)
        out.append(f"  {label}: {a:.3f} against {b:.3f} ({a / b - 1:+.1%}; below on {wins} of {len(holdouts)} "
                   f"sources): {'met' if a < b else 'missed'}")
    return out


def main(argv: list[str] | None = None) -> int:
    from mmtp.torch_impl.training.evaluate import k_label

    args = _parser().parse_args(argv)
    out = Path(args.out)
    config = _config(args)
    fingerprint = _fingerprint(config, args)
    log = out / "results.jsonl"
    if args.summary_only:
        print(summarise(_read_results(log, fingerprint)))
        return 0
    if not args.data:
        raise SystemExit("--data: give the shared Argoverse 2 folder (or set MMTP_ARGOVERSE2_DIR)")
    out.mkdir(parents=True, exist_ok=True)
    print(f"settings {fingerprint}: config {args.config} (dropout {config.dropout}, score temperature "
          f"{config.score_temperature} m), stride {args.stride}, {json.dumps(_settings(args, 0).to_dict())}", flush=True)
    start, cpu = time.perf_counter(), time.process_time()
    folders = encode_sources(Path(args.data), out, config, args.stride)
    print(f"encoded in {time.perf_counter() - start:.0f} s: " + ", ".join(
        f"{n} {json.loads((f / 'index.json').read_text()) and sum(json.loads((f / 'index.json').read_text()).values())}"
        for n, f in folders.items()), flush=True)
    init = ""
    if args.pretrain:
        init, cost = _pretrain(args, config, out)
        print(f"pretrained on {args.pretrain} synthetic samples, {args.pretrain_epochs} epochs: "
              f"{cost['cpu_s']:.0f} s CPU ({cost['encode_cpu_s']:.0f} s of it generating them)", flush=True)
    done = {(r["holdout"], r["seed"]) for r in _read_results(log, fingerprint)}
    todo = [(h, seed) for h in args.holdout for seed in args.seeds if (h, seed) not in done]

    def record(line: dict[str, Any]) -> None:  # only this process writes the log
        append_line(log, json.dumps(line))
        m = line["metrics"]["argoverse1"]
        six, one = k_label(6), k_label(1)
        print(f"{line['holdout']} seed {line['seed']}: model {MIN_FDE}@6 {m['model'][six][MIN_FDE]:.3f} (physics "
              f"{m['physics'][six][MIN_FDE]:.3f}), {MIN_FDE}@1 {m['model'][one][MIN_FDE]:.3f} (cv "
              f"{m['constant_velocity'][one][MIN_FDE]:.3f}), {BRIER_MIN_FDE}@6 "
              f"{m['model'][six][BRIER_MIN_FDE]:.3f}; {line['cpu_s']:.0f} s CPU", flush=True)

    if args.jobs == 1:
        for holdout, seed in todo:
            record(run_fold(holdout, seed, folders, config, args, out, init))
    else:  # one process per run, each on one thread; spawned, as the parent has run torch already
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(args.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(run_fold, h, seed, folders, config, args, out, init) for h, seed in todo]
            for future in as_completed(futures):
                record(future.result())
    results = [r for r in _read_results(log, fingerprint) if r["holdout"] in args.holdout and r["seed"] in args.seeds]
    print()
    print(summarise(results))
    print(f"wall: {time.perf_counter() - start:.0f} s, CPU {time.process_time() - cpu:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
