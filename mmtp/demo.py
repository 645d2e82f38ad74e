"""`mmtp demo`: the project's main job in one command, on the embedded synthetic scenes.

    mmtp demo                      synthetic junctions, no data, no downloads
    mmtp demo --data PATH          the same on real Argoverse 2 files (scenarios, sensor logs)
    mmtp demo --out DIR            the output folder (default: a fresh ./mmtp-demo-<time>)

Six steps, each with a progress bar or a one-line status:

1. scenes: training, validation and held-out synthetic junction scenes (where the futures
   branch), encoded by `mmtp.scenes` (with --data: the items under PATH, the last one held out);
2. training: `DEMO_CONFIG` (a small model, six modes) with `mmtp train`'s own trainer
   (`mmtp.torch_impl.training.train`), 10 epochs of 201 steps; best checkpoint by validation
   minFDE;
3. evaluation on the held-out scenes: minADE, minFDE, brier-minFDE and MR at K = 6 and K = 1
   for the model, constant velocity and the six-mode physics baseline (probabilities fitted on
   the training scenes), all by `mmtp evaluate`'s code (`evaluate_model`);
4. agreement: the trained weights through the NumPy reference (`mmtp.reference.forward`) and
   the torch model (float32 as trained, and float64) on held-out samples; the largest
   |torch - reference| per output;
5. conformance: the suite's CI profile on the torch model (`mmtp.conformance.run_suite`) and
   its verdict;
6. report: Fig. 3 and Fig. 4 (`mmtp.viz`) of a held-out sample, the learning curves,
   summary.json (metrics, baselines, agreement, verdict, timings) and summary.md, in the
   output folder, whose path is printed last.

Deterministic: every seed is fixed (the scenes, the weights, the sample order, the suite's
examples) and everything runs on one thread (torch, and NumPy's BLAS), so the same version
prints the same numbers on every run of a machine of the same kind; only the times and the
folder's name change. Measured on a 2-core CPU machine shared with other jobs (load average
about 12): 3 min of CPU (2 min 10 s of it training), 22 min wall; without other work it
takes about the CPU time.

`run_demo(...)` is the same as a function; its size arguments let a test run it shorter.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.spec import OUTPUT_KEYS, Config
from mmtp.spec.files import folder_lock, write_text
from mmtp.spec.flags import InputPath, OutputFolder
from mmtp.spec.schema import MIN_FDE

# The contract's named configuration "demo" (`mmtp params --config demo` counts it): the paper's
# windows and six modes, narrow layers, no dropout, so that a minute of CPU training shows what
# the model learns (spec/config.py says why).
DEMO_CONFIG = Config.named("demo")
PREDICTORS = ("model", "constant_velocity", "physics")  # the names `evaluate_model` gives them
STEPS = 6


@dataclass(frozen=True)
class DemoSize:
    """How much the demo generates and trains (the defaults: about a minute of training)."""

    train_scenes: int = 300  # synthetic scenes; every eligible target at the current step is a sample
    val_scenes: int = 20
    test_scenes: int = 60
    epochs: int = 10
    batch_size: int = 16
    learning_rate: float = 1e-3  # the paper's 1e-4 (batch 64) is for 100 epochs on 200k scenarios
    agreement_samples: int = 32
    seed: int = 0  # scenes (seed + 1, + 2, + 3), weights, sample order, the suite's examples
    threads: int = 1  # torch and BLAS threads for the whole demo (see run_demo)
    suite_checks: tuple[str, ...] | None = None  # the suite's checks to run (None: the whole CI profile)


def _status(step: int, text: str) -> None:
    """The one status line of demo step `step`."""
    print(f"[{step}/{STEPS}] {text}", flush=True)


def _shown(path: str | Path) -> str:
    """A path as printed: relative to the working directory when inside it."""
    path = Path(path)
    try:
        return str(path.resolve().relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)


def _fresh_out_dir() -> Path:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    path = Path.cwd() / f"mmtp-demo-{stamp}"
    k = 1
    while path.exists():
        k += 1
        path = Path.cwd() / f"mmtp-demo-{stamp}-{k}"
    return path


# ---- step 1: scenes ---------------------------------------------------------------------------

def synthetic_split(config: Config, scenes: int, seed: int, desc: str, progress: bool) -> list:
    """Samples of `scenes` synthetic scenes, each scene's seed `mmtp.scenes.synthetic.scene_seed(seed, k)`."""
    from tqdm import tqdm

    from mmtp.scenes import EncodingOptions, SceneEncoder, generate_scene
    from mmtp.scenes.synthetic import scene_seed

    options = EncodingOptions(targets="all")
    samples = []
    for k in tqdm(range(scenes), desc=desc, unit="scene", disable=not progress, leave=False, dynamic_ncols=True):
        scene = generate_scene(scene_seed(seed, k), config.history_steps + config.future_steps, config.history_steps)
        samples.extend(SceneEncoder(scene, config, options).samples())
    return samples


def real_split(path: str | Path, config: Config, progress: bool) -> tuple[list, list, list, list[str]]:
    """(train, val, test samples, item names) from the items under `path`: the last item is held
    out, the second last validates (with two items, a tenth of the first item's samples does)."""
    from tqdm import tqdm

    from mmtp.scenes import EncodingOptions, SceneEncoder
    from mmtp.scenes.sources import discover, load_item

    items = list(discover(path))
    if len(items) < 2:
        raise ValueError(f"--data {path}: expected at least two scenarios or sensor logs (one is held out), "
                         f"found {len(items)}")
    options = EncodingOptions(targets="all", steps="all", step_stride=10, max_samples_per_scene=400)
    per_item = []
    for item in tqdm(items, desc="encode", unit="item", disable=not progress, leave=False, dynamic_ncols=True):
        per_item.append(SceneEncoder(load_item(item, config, on_bad_lane="skip"), config, options).samples())
    test = per_item[-1]
    if len(items) >= 3:
        val, train = per_item[-2], [s for p in per_item[:-2] for s in p]
    else:
        first = per_item[0]
        cut = max(1, len(first) // 10)
        val, train = first[:cut], first[cut:]
    if not train or not val or not test:
        raise ValueError(f"--data {path}: an empty split (train {len(train)}, val {len(val)}, test {len(test)} "
                         f"samples); give items with more observed tracks")
    return train, val, test, [i.key for i in items]


# ---- step 4: reference vs torch ---------------------------------------------------------------

def reference_agreement(weights: dict[str, np.ndarray], config: Config, samples: list) -> dict[str, Any]:
    """max |torch - reference| per output (and relative to max |reference|), torch in float32 and
    in float64, the reference on the same canonical weights and samples."""
    import torch

    from mmtp.reference import forward
    from mmtp.scenes import stack_samples
    from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

    batch = stack_samples(samples)
    ref = forward(weights, batch, config)
    out: dict[str, Any] = {"samples": len(samples)}
    for name, dtype in (("float32", torch.float32), ("float64", torch.float64)):
        model = MultiModalTransformer(config).to(dtype).load_canonical(weights).eval()
        with torch.no_grad():
            got = model.forward_batch(batch_to_tensors(batch, dtype=dtype, config=config))
        per = {}
        for key in OUTPUT_KEYS:
            diff = float(np.max(np.abs(got[key].double().numpy() - ref[key])))
            scale = float(np.max(np.abs(ref[key])))
            per[key] = {"max_abs": diff, "max_rel": diff / scale if scale > 0 else diff}
        worst = max(per, key=lambda k: per[k]["max_abs"])
        out[name] = {"outputs": per, "largest": {"output": worst, **per[worst]}}
    return out


# ---- step 6: report ---------------------------------------------------------------------------

FIGURE_CHOICE = ("the held-out sample whose six predicted endpoints spread widest, among those whose ground truth "
                 "turns (its final point more than 20 deg off the target's heading, over more than 10 m) and whose "
                 "best mode ends within 2 m of it (else among all turning ones)")


def figure_sample(futures: np.ndarray, trajectories: np.ndarray) -> int:
    """The sample drawn in the figures (`FIGURE_CHOICE`): futures (B, T_f, 2), trajectories
    (B, M, T_f, 2), target frame. Without a turning sample, the widest spread of all."""
    end = futures[:, -1]  # [B, 2]
    turns = (np.degrees(np.abs(np.arctan2(end[:, 1], end[:, 0]))) > 20.0) & (np.linalg.norm(end, axis=-1) > 10.0)
    ends = trajectories[:, :, -1]  # [B, M, 2]
    hit = np.linalg.norm(ends - end[:, None], axis=-1).min(axis=1) < 2.0  # [B] minFDE below 2 m
    spread = np.linalg.norm(ends[:, :, None] - ends[:, None, :], axis=-1).max(axis=(1, 2))  # [B]
    for pool in (np.flatnonzero(turns & hit), np.flatnonzero(turns), np.arange(len(end))):
        if len(pool):
            return int(pool[np.argmax(spread[pool])])
    raise ValueError("figure_sample: no samples")


def _min_fde_at_6(metrics: dict[str, Any]) -> dict[str, float]:
    """minFDE at K = 6, Argoverse 1 convention, of each predictor in `evaluate_model`'s results."""
    from mmtp.torch_impl.training.evaluate import k_label

    return {name: metrics["argoverse1"][name][k_label(6)][MIN_FDE] for name in PREDICTORS}


def _markdown(summary: dict[str, Any]) -> str:
    """summary.md: the summary's numbers as a page."""
    from mmtp.torch_impl.training.evaluate import KS, METRIC_KEYS, k_label

    m = summary["metrics"]["argoverse1"]
    lines = ["# mmtp demo", "",
             f"Data: {summary['data']}. Model: `DEMO_CONFIG` ({summary['parameters']:,} parameters), trained "
             f"{summary['training']['epochs']} epochs ({summary['training']['steps']} steps, "
             f"{summary['training']['seconds']:.0f} s) on {summary['scenes']['train_samples']} samples; "
             f"best epoch {summary['training']['best_epoch']} by validation minFDE.", "",
             f"Held-out: {summary['metrics']['samples']} samples (Argoverse 1 convention, miss = minFDE > "
             f"{summary['metrics']['miss_threshold']} m).", "",
             "| predictor | K | " + " | ".join(METRIC_KEYS) + " |", "|---|---|" + "---|" * len(METRIC_KEYS)]
    for name in PREDICTORS:
        for k in map(k_label, KS):
            if k in m[name]:
                lines.append(f"| {name} | {k[2:]} | " + " | ".join(f"{m[name][k][q]:.3f}" for q in METRIC_KEYS) + " |")
    a = summary["agreement"]
    fde = _min_fde_at_6(summary["metrics"])
    lines += ["", f"minFDE at K = 6: the model {fde['model']:.2f} m, constant velocity {fde['constant_velocity']:.2f} m "
              f"(beaten: **{'yes' if summary['beats_constant_velocity'] else 'no'}**), the six-mode physics baseline "
              f"{fde['physics']:.2f} m (beaten: {'yes' if fde['model'] < fde['physics'] else 'no'}).",
              "", f"Reference vs torch on the trained weights ({a['samples']} held-out samples): largest |difference| "
              f"{a['float32']['largest']['max_abs']:.2e} (float32, {a['float32']['largest']['output']}), "
              f"{a['float64']['largest']['max_abs']:.2e} (float64, {a['float64']['largest']['output']}).", ""]
    s = summary["conformance"]
    if s is not None:
        counts = ", ".join(f"{n} {status}" for status, n in s["counts"].items())
        lines += [f"Conformance suite, CI profile, torch model: **{s['verdict']}** ({counts}; {s['seconds']:.0f} s).",
                  ""]
    lines += ["Figures: " + ", ".join(f"`{Path(f).name}`" for f in summary["figures"]) +
              f" ({summary['figure_choice']}).", "",
              "Step times, wall-clock (CPU) seconds: " + ", ".join(
                  f"{k} {v:.1f} ({summary['cpu_seconds'][k]:.1f})" for k, v in summary["seconds"].items()) + "."]
    return "\n".join(lines) + "\n"


# ---- the demo ---------------------------------------------------------------------------------

@dataclass
class Splits:
    """The demo's samples: training, validation, held out; and where they come from, in words."""

    train: list
    val: list
    test: list
    label: str


@dataclass
class DemoRun:
    """What every step of one demo reads: where it writes, its size, the model's configuration,
    and each step's wall-clock and CPU seconds (`timed`)."""

    out: Path
    size: DemoSize
    config: Config
    progress: bool
    seconds: dict[str, float] = field(default_factory=dict)  # wall-clock per step
    cpu: dict[str, float] = field(default_factory=dict)  # this process's CPU time per step

    @contextmanager
    def timed(self, step: str):
        """Time the block as `step` (wall-clock and this process's CPU seconds)."""
        tick, cpu_tick = time.perf_counter(), time.process_time()
        try:
            yield
        finally:
            self.seconds[step] = time.perf_counter() - tick
            self.cpu[step] = time.process_time() - cpu_tick


def run_demo(out: str | Path | None = None, data: str | Path | None = None, *, size: DemoSize = DemoSize(),
             config: Config = DEMO_CONFIG, suite: bool = True, progress: bool = True) -> dict[str, Any]:
    """Run the six steps (module docstring); write everything into `out`; return the summary.

    Torch and the BLAS / OpenMP pools (NumPy's, SciPy's: `threadpoolctl`) run on `size.threads`
    threads (1 by default) for the demo's duration, and every seed is `size.seed` (or derived
    from it): the printed numbers are then the same on every run. One thread is also the faster
    choice here: this model's operations are small, and on a 2-core machine shared with other
    work a second intra-op thread spins more than it computes (measured: 0.06 s of CPU per
    training step on one thread, 0.48 s on two, this project's 2-core dev machine under load).
    """
    import torch
    from threadpoolctl import threadpool_limits

    threads = torch.get_num_threads()
    torch.set_num_threads(size.threads)
    try:
        with threadpool_limits(limits=size.threads):
            demo = DemoRun(Path(out) if out is not None else _fresh_out_dir(), size, config, progress)
            with folder_lock(demo.out, what="demo folder"):  # one demo writes a folder at a time
                return _run_demo(demo, data, suite)
    finally:
        torch.set_num_threads(threads)


def _run_demo(demo: DemoRun, data, suite: bool) -> dict[str, Any]:
    """The steps in order, each timed and reported on one status line; the summary."""
    splits = _scenes(demo, data)
    settings, result, model = _training(demo, splits)
    metrics = _evaluation(demo, model, splits)
    weights, agreement = _agreement(demo, model, splits)
    conformance = None
    if suite:
        conformance = _conformance(demo)
    else:
        _status(5, "conformance suite: not run (suite=False)")
    figures, chosen = _figures(demo, model, weights, splits)
    summary = _summary(demo, splits, settings, result, model, metrics, agreement, conformance, figures, chosen)
    _write_summary(demo, summary)
    summary["out"] = str(demo.out)
    return summary


def _scenes(demo: DemoRun, data) -> Splits:
    """Step 1: synthetic junction scenes, seeded from `size.seed` (or the items under `data`), encoded."""
    size, config, progress = demo.size, demo.config, demo.progress
    with demo.timed("scenes"):
        if data is None:
            splits = Splits(synthetic_split(config, size.train_scenes, size.seed + 1, "training scenes", progress),
                            synthetic_split(config, size.val_scenes, size.seed + 2, "validation scenes", progress),
                            synthetic_split(config, size.test_scenes, size.seed + 3, "held-out scenes", progress),
                            f"synthetic junctions, scenes seeded {size.seed + 1} (train, {size.train_scenes}), "
                            f"{size.seed + 2} (validation, {size.val_scenes}), {size.seed + 3} (held out, "
                            f"{size.test_scenes})")
        else:
            train_s, val_s, test_s, names = real_split(data, config, progress)
            splits = Splits(train_s, val_s, test_s,
                            f"{data}: {', '.join(names[:-1])} (train/validation), {names[-1]} (held out)")
    _status(1, f"scenes: {len(splits.train)} training, {len(splits.val)} validation, {len(splits.test)} held-out "
               f"samples ({demo.seconds['scenes']:.1f} s)")
    return splits


def _training(demo: DemoRun, splits: Splits):
    """Step 2: `mmtp train`'s trainer on the training split, validated on the validation split;
    (settings, TrainResult, the best checkpoint's model)."""
    from mmtp.torch_impl.training import TrainSettings, load_model, train

    size = demo.size
    with demo.timed("training"):
        settings = TrainSettings(epochs=size.epochs, batch_size=size.batch_size, learning_rate=size.learning_rate,
                                 lr_halving_epochs=max(1, size.epochs // 2), seed=size.seed, eval_batch_size=256,
                                 threads=size.threads)
        result = train(demo.config, settings, splits.train, val_data=splits.val, out_dir=demo.out / "run",
                       progress=demo.progress)
        model = load_model(result.best_checkpoint)
    _status(2, f"training: {result.epoch} epochs, {result.step} steps in {demo.seconds['training']:.0f} s "
               f"({demo.cpu['training']:.0f} s of CPU); best epoch "
               f"{result.best_epoch + 1} (validation minFDE {result.best_min_fde:.2f} m); {_shown(result.best_checkpoint)}")
    return settings, result, model


def _evaluation(demo: DemoRun, model, splits: Splits) -> dict[str, Any]:
    """Step 3: the model and both baselines on the held-out split (physics probabilities fitted
    on the training split), by `mmtp evaluate`'s code; printed as its table."""
    from mmtp.torch_impl.training import evaluate_model, format_table

    with demo.timed("evaluation"):
        metrics = evaluate_model(model, splits.test, demo.config, train_data=splits.train)
    _status(3, f"held-out evaluation ({demo.seconds['evaluation']:.1f} s):")
    print(format_table(metrics), flush=True)
    return metrics


def _agreement(demo: DemoRun, model, splits: Splits) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Step 4: the trained weights (canonical, float64) and their `reference_agreement` on held-out samples."""
    with demo.timed("agreement"):
        weights = {k: np.asarray(v, dtype=np.float64) for k, v in model.canonical_weights().items()}
        agreement = reference_agreement(weights, demo.config, splits.test[: demo.size.agreement_samples])
    a32, a64 = agreement["float32"]["largest"], agreement["float64"]["largest"]
    _status(4, f"reference vs torch on the trained weights, {agreement['samples']} samples: largest |difference| "
               f"{a32['max_abs']:.1e} (float32, {a32['output']}), {a64['max_abs']:.1e} (float64, {a64['output']})")
    return weights, agreement


def _conformance(demo: DemoRun) -> dict[str, Any]:
    """Step 5: the suite's CI profile (or `size.suite_checks` of it) on the torch model;
    conformance.json, and the verdict for the summary."""
    from tqdm import tqdm

    from mmtp.conformance import all_checks, run_suite

    checks = demo.size.suite_checks
    with demo.timed("conformance"):
        bar = tqdm(total=len(all_checks()) if checks is None else None, desc="conformance (ci)", unit="check",
                   disable=not demo.progress, leave=False, dynamic_ncols=True)
        report = run_suite("torch", "ci", seed=demo.size.seed, checks=checks, progress=lambda r: bar.update(1),
                           blas_threads=demo.size.threads)
        bar.close()
        report.write_json(demo.out / "conformance.json")
    conformance = {"verdict": "passed" if report.passed else "failed", "counts": report.counts(),
                   "failed": sorted(report.failing_checks()), "checks": "all" if checks is None else list(checks),
                   "seconds": report.seconds, "report": "conformance.json"}
    failed = f"; failing: {', '.join(conformance['failed'])}" if conformance["failed"] else ""
    _status(5, f"conformance suite, CI profile, torch model: {conformance['verdict'].upper()} "
               f"({', '.join(f'{n} {s}' for s, n in report.counts().items())}{failed}; "
               f"{demo.seconds['conformance']:.0f} s)")
    return conformance


def _figures(demo: DemoRun, model, weights: dict[str, np.ndarray], splits: Splits) -> tuple[list[Path], int]:
    """Step 6, first half: Fig. 3 and Fig. 4 of the `figure_sample` of the held-out split and the
    learning curves; (their paths, the sample's index)."""
    from mmtp.scenes import stack_samples
    from mmtp.torch_impl.training import ModelPredictor, plot_learning_curves
    from mmtp.viz import Predictor, fig3, fig4, save

    test_s, out = splits.test, demo.out
    with demo.timed("report"):
        traj, _ = ModelPredictor(model)(stack_samples(test_s))
        chosen = figure_sample(np.stack([t.future for t in test_s]), traj)
        viz = Predictor(weights, demo.config, "trained by mmtp demo")
        outputs = viz.predict(test_s[chosen])
        figures = [save(fig3(test_s[chosen], outputs, viz.label), out / "fig3.png"),
                   save(fig4(test_s[chosen], outputs, viz.label), out / "fig4.png"),
                   plot_learning_curves(out / "run" / "metrics.jsonl", out / "learning_curves.png")]
    return figures, chosen


def _summary(demo: DemoRun, splits: Splits, settings, result, model, metrics, agreement, conformance, figures,
             chosen: int) -> dict[str, Any]:
    """summary.json's content: what each step found, and the steps' times."""
    import torch

    out, test_s = demo.out, splits.test
    fde = _min_fde_at_6(metrics)
    return {
        "format": "mmtp-demo-summary/1",
        "data": splits.label, "config": demo.config.to_dict(),
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "size": demo.size.__dict__, "settings": settings.resolve(demo.config).to_dict(),
        "scenes": {"train_samples": len(splits.train), "val_samples": len(splits.val), "test_samples": len(test_s)},
        "training": {"epochs": result.epoch, "steps": result.step,
                     "best_epoch": result.best_epoch + 1,  # counted from 1, as the learning curves; metrics.jsonl from 0
                     f"best_val_{MIN_FDE}": result.best_min_fde, "seconds": demo.seconds["training"],
                     "checkpoint": str(Path(result.best_checkpoint).relative_to(out)), "history": result.history},
        "metrics": metrics, "beats_constant_velocity": bool(fde["model"] < fde["constant_velocity"]),
        "agreement": agreement, "conformance": conformance,
        "figures": [str(Path(f).relative_to(out)) for f in figures],
        "figure_sample": {"index": chosen, "scene_id": test_s[chosen].scene_id, "target_id": test_s[chosen].target_id},
        "figure_choice": FIGURE_CHOICE,
        "seconds": demo.seconds, "cpu_seconds": demo.cpu, "torch_threads": torch.get_num_threads(),
    }


def _write_summary(demo: DemoRun, summary: dict[str, Any]) -> None:
    """summary.json and summary.md into the output folder, and the last status line."""
    write_text(demo.out / "summary.json", json.dumps(summary, indent=2, allow_nan=False, default=_json_default) + "\n")
    write_text(demo.out / "summary.md", _markdown(summary))
    fde = _min_fde_at_6(summary["metrics"])
    _status(6, f"figures, summary.json and summary.md written ({demo.seconds['report']:.1f} s); the model "
               f"{'beats' if summary['beats_constant_velocity'] else 'does NOT beat'} constant velocity's minFDE at "
               f"K = 6 ({fde['model']:.2f} m vs {fde['constant_velocity']:.2f} m)")


def _json_default(value):
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def _demo(args: argparse.Namespace) -> int:
    summary = run_demo(args.out, args.data)
    print(_shown(summary["out"]))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("demo", help="the main job in one command: train, evaluate, check, draw",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=InputPath(("scene",)), metavar="PATH", help="real Argoverse 2 scenarios / sensor logs instead of synthetic "
                                                  "scenes (the last item is held out)")
    p.add_argument("--out", type=OutputFolder(), metavar="DIR", help="output folder (default: a fresh ./mmtp-demo-<time>)")
    p.set_defaults(func=_demo)
