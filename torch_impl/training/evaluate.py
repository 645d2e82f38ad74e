"""The model and the baselines, scored alike: minADE, minFDE, brier-minFDE, MR at K = 6 and K = 1.

    evaluate_model(model, data, config, train_data=...)  -> {"model": {...}, "constant_velocity": ..., "physics": ...}
    format_table(results)                                 -> the text table `mmtp evaluate` prints
    stratified_metric(results, fractions, ...)           -> a metric with the samples reweighted by speed stratum

Speed strata (`SPEED_STRATA`): a sample's stratum is the distance its target travels over the
predicted horizon, d = ||Y_gt[T_f]|| (the target starts at the origin of its frame): "still"
d < 1 m, "slow" 1 <= d < 10 m, "fast" d >= 10 m. On the shared real logs the fast fifth of the
samples carries most of the error, and logs differ in how many they hold, so a validation log's
plain mean says as much about its mix of speeds as about the model. `evaluate_predictors(...,
strata=SPEED_STRATA)` also returns every metric per stratum, and `stratified_metric` recombines
them with other weights (the training split's fractions: what the trainer selects best.pt by):

    m_strat = sum_s w_s m_s / sum_{s: n_s > 0} w_s        (strata the validation set lacks are left out)

A predictor is any `batch -> (trajectories (B, K, T_f, 2), probabilities (B, K))` on NumPy
batches: `ModelPredictor(model)` wraps the torch model; `baselines.constant_velocity` and
`baselines.PhysicsBaseline` are predictors too. The metrics are `mmtp.torch_impl.evaluate`
(the reference's semantics), per convention:

- "argoverse1" (the paper's): modes ranked by probability (stable), the top K kept and their
  probabilities renormalised, best mode = the first smallest FDE among them.
- "argoverse2": what the official pipeline scores after `ChallengeSubmission.from_parquet`,
  which re-sorts each track's rows by descending probability before it builds the arrays; so
  the modes are first put in that order (`argoverse2_order`, a stable sort: on exactly equal
  probabilities pandas' default quicksort may order them either way, and then only a tie in FDE
  as well could change the score), then the first K are scored as submitted, best mode = the
  first smallest FDE, probabilities as given (no renormalisation). The re-sort matters because
  av2's best mode is the first minimum: two modes with the same FDE but different probabilities
  give a different brier-minFDE in submitted order than in the reader's order.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch

from mmtp.spec import Config
from mmtp.spec.schema import (BRIER_MIN_FDE, MIN_ADE, MIN_FDE, MISS_RATE, SAMPLE_BRIER_MIN_FDE, SAMPLE_MIN_ADE,
                              SAMPLE_MIN_FDE, SAMPLE_MISS)
from mmtp.spec.arguments import CONVENTIONS

from .baselines import PhysicsBaseline, constant_velocity, fit_physics_probabilities
from .data import TrainingData, as_dataset, batch_loader, epoch_order, numpy_batch, step_batches

Predictor = Callable[[Mapping[str, np.ndarray]], tuple[np.ndarray, np.ndarray]]
KS = (6, 1)
SPEED_STRATA = (1.0, 10.0)  # metres travelled over the future: the edges of "still", "slow", "fast"
STRATUM_NAMES = ("still", "slow", "fast")
METRIC_KEYS = (MIN_ADE, MIN_FDE, BRIER_MIN_FDE, MISS_RATE)  # the order of the results and the table's columns
SAMPLE_KEYS = (SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_BRIER_MIN_FDE, SAMPLE_MISS)  # what each of them averages


def k_label(k: int) -> str:
    """How the results name the number of modes kept: "K=6"."""
    return f"K={k}"


class ModelPredictor:
    """A torch model as a predictor: eval mode, no gradient, outputs as float64 NumPy."""

    def __init__(self, model, device="cpu", dtype: torch.dtype = torch.float32, amp: str = "none") -> None:
        self.model, self.device, self.dtype, self.amp = model.eval(), torch.device(device), dtype, amp

    @torch.no_grad()
    def __call__(self, batch: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        from mmtp.spec import INPUT_KEYS

        inputs = []
        for key in INPUT_KEYS:
            t = torch.as_tensor(batch[key])
            inputs.append((t.to(self.dtype) if t.is_floating_point() else t).to(self.device))
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp == "bf16"):
            out = self.model(*inputs)
        return (out["trajectories"].double().cpu().numpy(), out["probabilities"].double().cpu().numpy())


def argoverse2_order(probabilities: np.ndarray) -> np.ndarray:
    """Per sample, the modes by descending probability, stable: (B, M) -> (B, M) indices."""
    return np.argsort(-np.asarray(probabilities), axis=1, kind="stable")


def score(trajectories: np.ndarray, probabilities: np.ndarray, future: np.ndarray, k: int, convention: str,
          miss_threshold: float) -> dict[str, Any]:
    """Per-sample metrics of one predictor on one batch, under `convention` (module docstring)."""
    from mmtp.torch_impl import evaluate

    if convention == "argoverse2":
        order = argoverse2_order(probabilities)[:, :k]  # [B, K'] the reader's order, first K
        trajectories = np.take_along_axis(trajectories, order[:, :, None, None], axis=1)
        probabilities = np.take_along_axis(probabilities, order, axis=1)
    out = evaluate(torch.from_numpy(np.ascontiguousarray(trajectories)), torch.from_numpy(future),
                   torch.from_numpy(np.ascontiguousarray(probabilities)), k=k, miss_threshold=miss_threshold,
                   convention=convention)
    return {key: out[key].numpy() for key in SAMPLE_KEYS}


def travel_distance(future: np.ndarray) -> np.ndarray:
    """d = ||Y_gt[T_f]||: how far each target travels over the future, (B, T_f, 2) -> (B,) metres."""
    future = np.asarray(future, dtype=np.float64)
    return np.hypot(future[:, -1, 0], future[:, -1, 1])


def speed_stratum(future: np.ndarray, edges: tuple[float, ...] = SPEED_STRATA) -> np.ndarray:
    """The stratum index of each sample: #{edges <= d} (0 still, 1 slow, 2 fast), (B,) int."""
    return np.searchsorted(np.asarray(edges, dtype=np.float64), travel_distance(future), side="right")


def stratum_fractions(data, config: Config, edges: tuple[float, ...] = SPEED_STRATA,
                      batch_size: int = 512) -> np.ndarray:
    """The fraction of `data`'s samples in each speed stratum: (len(edges) + 1,), summing to 1."""
    counts = np.zeros(len(edges) + 1)
    for batch in iterate_batches(as_dataset(data, config), batch_size):
        counts += np.bincount(speed_stratum(batch["future"], edges), minlength=len(counts))
    return counts / counts.sum()


def stratified_metric(results: Mapping[str, Any], fractions, metric: str = MIN_FDE, k: int = KS[0],
                      predictor: str = "model", convention: str = "argoverse1") -> float:
    """`metric` at K = k with each stratum weighted by `fractions` instead of its share of the
    samples (module docstring); `results` from `evaluate_predictors(..., strata=...)`."""
    counts = np.asarray(results["strata"]["samples"], dtype=np.float64)
    w = np.where(counts > 0, np.asarray(fractions, dtype=np.float64), 0.0)
    if w.sum() <= 0:
        raise ValueError("fractions: no weight on the strata the validation samples fall in")
    values = [s[metric] if n > 0 else 0.0 for s, n in
              zip(results["by_stratum"][convention][predictor][k_label(k)], counts)]
    return float(np.dot(w, values) / w.sum())


def iterate_batches(data: TrainingData, batch_size: int, workers: int = 0):
    """The samples of `data` in order, as NumPy batches with provenance."""
    order = epoch_order(data.group_sizes, 0, 0, "none")
    for batch in batch_loader(data, step_batches(order, batch_size), workers):
        yield numpy_batch(batch)


def fit_physics(train_data, config: Config, batch_size: int = 512, limit: int | None = 20000) -> PhysicsBaseline:
    """The physics baseline with probabilities fitted on (at most `limit` samples of) `train_data`."""
    data = as_dataset(train_data, config)
    require_futures(data, "fitting the physics baseline's probabilities")

    def batches():
        seen = 0
        for b in iterate_batches(data, batch_size):
            yield b
            seen += len(b["future"])
            if limit is not None and seen >= limit:
                return

    return PhysicsBaseline(fit_physics_probabilities(batches()), config.future_steps)


def require_futures(data: TrainingData, purpose: str = "evaluation") -> None:
    """Refuse data holding samples without a future (a test split's), naming the folder: their
    future is zeros, not a ground truth, and no metric or loss may read it."""
    parts = getattr(data.dataset, "parts", [data.dataset])
    sources = data.sources if len(data.sources) == len(parts) else [str(s) for s in parts]
    for source, part in zip(sources, parts):
        count = part.without_future() if hasattr(part, "without_future") else 0
        if count:
            raise ValueError(f"{source}: {count} of {len(part)} samples have no future (a test split, or data "
                             f"encoded with --split test); {purpose} needs the ground truth: use a validation "
                             f"split, or `mmtp predict` to predict these")


def evaluate_predictors(predictors: Mapping[str, Predictor], data, config: Config, *,
                        conventions: tuple[str, ...] = ("argoverse1",), ks: tuple[int, ...] = KS,
                        batch_size: int = 256, miss_threshold: float | None = None, workers: int = 0,
                        progress: bool = False, strata: tuple[float, ...] | None = None) -> dict[str, Any]:
    """{convention: {predictor name: {"K=k": {minADE, minFDE, brier-minFDE, MR}}}}, with
    "samples", over every sample of `data`. With `strata` (edges, e.g. `SPEED_STRATA`) also
    "strata": {"edges", "names", "samples": per stratum} and "by_stratum": {convention: {name:
    {"K=k": [the metrics of each stratum's samples]}}} (zeros for an empty stratum)."""
    for c in conventions:
        if c not in CONVENTIONS:
            raise ValueError(f"convention: expected one of {CONVENTIONS}, got {c!r}")
    data = as_dataset(data, config)
    require_futures(data)
    threshold = config.miss_threshold if miss_threshold is None else float(miss_threshold)
    sums: dict = {}
    by_stratum: dict = {}
    n = 0
    stratum_counts = np.zeros(0 if strata is None else len(strata) + 1)
    batches = iterate_batches(data, batch_size, workers)
    if progress:
        from tqdm import tqdm
        batches = tqdm(batches, total=-(-len(data) // batch_size), unit="batch", desc="evaluate", dynamic_ncols=True)
    for batch in batches:
        if "has_future" in batch and not np.all(batch["has_future"]):  # a dataset that cannot count them up front
            scenes = sorted({s for s, f in zip(batch["scene_id"], np.asarray(batch["has_future"])) if not f})
            raise ValueError(f"data {data.sources}: samples of scenes {scenes[:3]} have no future; evaluation needs "
                             f"the ground truth")
        future = np.asarray(batch["future"], dtype=np.float64)
        n += len(future)
        if strata is not None:
            which = speed_stratum(future, strata)  # [B]
            stratum_counts += np.bincount(which, minlength=len(stratum_counts))
        for name, predictor in predictors.items():
            traj, prob = predictor(batch)
            for convention in conventions:
                for k in ks:
                    per = score(traj, prob, future, min(k, traj.shape[1]), convention, threshold)
                    acc = sums.setdefault(convention, {}).setdefault(name, {}).setdefault(k_label(k), np.zeros(4))
                    acc += [per[key].sum() for key in SAMPLE_KEYS]
                    if strata is not None:
                        acc_s = by_stratum.setdefault(convention, {}).setdefault(name, {}).setdefault(
                            k_label(k), np.zeros((len(stratum_counts), 4)))
                        for j, key in enumerate(SAMPLE_KEYS):
                            acc_s[:, j] += np.bincount(which, weights=per[key].astype(np.float64),
                                                       minlength=len(stratum_counts))
    out: dict[str, Any] = {"samples": n, "miss_threshold": threshold}
    for convention, by_name in sums.items():
        out[convention] = {name: {k: dict(zip(METRIC_KEYS, (v / n).tolist())) for k, v in by_k.items()}
                           for name, by_k in by_name.items()}
    if strata is not None:
        names = STRATUM_NAMES if len(strata) == len(STRATUM_NAMES) - 1 else tuple(
            f"stratum {i}" for i in range(len(stratum_counts)))
        out["strata"] = {"edges": [float(e) for e in strata], "names": list(names),
                         "samples": stratum_counts.astype(int).tolist()}
        safe = np.maximum(stratum_counts, 1)[:, None]
        out["by_stratum"] = {c: {name: {k: [dict(zip(METRIC_KEYS, row)) for row in (v / safe).tolist()]
                                        for k, v in by_k.items()} for name, by_k in by_name.items()}
                             for c, by_name in by_stratum.items()}
    return out


def evaluate_model(model, data, config: Config | None = None, *, train_data=None,
                   physics: PhysicsBaseline | None = None,
                   conventions: tuple[str, ...] = ("argoverse1",), batch_size: int = 256, device="cpu",
                   dtype: torch.dtype = torch.float32, baselines: bool = True, progress: bool = False,
                   workers: int = 0, strata: tuple[float, ...] | None = None) -> dict[str, Any]:
    """The model (None: baselines only) and both baselines at K = 6 and K = 1 on `data`.

    The physics baseline's probabilities are fitted on `train_data` when given (else `physics`
    as given, else uniform). Returns `evaluate_predictors`' dict (per speed stratum too, with
    `strata`) plus "physics_probabilities".
    """
    config = config or (model.config if model is not None else Config())
    predictors: dict[str, Predictor] = {}
    if model is not None:
        predictors["model"] = ModelPredictor(model, device, dtype)
    if baselines:
        if physics is None:
            physics = fit_physics(train_data, config) if train_data is not None else PhysicsBaseline(
                future_steps=config.future_steps)
        predictors["constant_velocity"] = lambda b: constant_velocity(b, config.future_steps)
        predictors["physics"] = physics
    out = evaluate_predictors(predictors, data, config, conventions=conventions, batch_size=batch_size,
                              progress=progress, workers=workers, strata=strata)
    if baselines:
        out["physics_probabilities"] = physics.to_dict()
    return out


def format_table(results: Mapping[str, Any]) -> str:
    """The results as aligned text, one row per (convention, predictor, K)."""
    lines = [f"{'convention':<11} {'predictor':<18} {'K':>2} " + " ".join(f"{k:>12}" for k in METRIC_KEYS)]
    for convention in CONVENTIONS:
        for name, by_k in results.get(convention, {}).items():
            for k, metrics in by_k.items():
                lines.append(f"{convention:<11} {name:<18} {k[2:]:>2} " +
                             " ".join(f"{metrics[m]:>12.4f}" for m in METRIC_KEYS))
    lines.append(f"{results.get('samples', 0)} samples; a miss is minFDE > {results.get('miss_threshold')} m")
    return "\n".join(lines)


__all__ = ["KS", "METRIC_KEYS", "SAMPLE_KEYS", "SPEED_STRATA", "STRATUM_NAMES", "ModelPredictor", "Predictor",
           "argoverse2_order", "evaluate_model", "evaluate_predictors", "fit_physics", "format_table",
           "iterate_batches", "k_label", "require_futures", "score", "speed_stratum", "stratified_metric",
           "stratum_fractions", "travel_distance"]
