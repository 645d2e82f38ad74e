"""Evaluation metrics with the official Argoverse semantics, for any number of modes K.

Argoverse 1 (`argoverse-api`, `get_displacement_errors_and_miss_rate`), the paper's:

    1. With probabilities: rank the modes by probability, descending, with a stable sort
       (equal probabilities keep their submitted order); keep the top K; renormalise the
       kept probabilities to sum to one. Without: keep the first K modes as submitted.
    2. Among the kept modes, in that order, the best mode is the first with the smallest FDE.
    3. minFDE = its FDE; minADE = its ADE (not the smallest ADE of any mode);
       brier-minFDE = minFDE + (1 - p)^2 with p its renormalised probability;
       a miss is minFDE > 2.0 m (strictly greater: exactly 2.0 m is a hit).
    4. Each is averaged over the samples; the miss rate is the fraction of misses.

Argoverse 2 (`av2-api`, `av2.datasets.motion_forecasting.eval.metrics`) differs:

    - no ranking or pruning: all submitted modes are scored, and more than K is an error
      (the AV2 challenge accepts at most K = 6 forecasts);
    - probabilities must lie in [0, 1] and are used as given: brier-minFDE = minFDE +
      (1 - p)^2 with p the best mode's probability as submitted, at every K (K = 1 included:
      the kept mode keeps its probability, it is not renormalised to 1). This is what av2's
      own code computes: `compute_brier_fde(..., normalize=False)`, its default, and no caller
      in av2 passes `normalize=True`; its submission reader (`ChallengeSubmission`) only
      checks that each track's probabilities sum to 1 and never rescales them. On a valid
      submission (probabilities summing to 1 over the modes scored) "as given" and
      "normalised" agree; they differ for confidences that do not sum to 1 and for the first
      K < M modes of a forecast, where normalising would make brier-minFDE at K = 1 equal
      minFDE whatever the model's confidence. The best mode is still the first with the
      smallest FDE in submitted order, and a miss is still FDE > 2.0 m;
    - horizons are 6 s (60 steps) after 5 s of history, a matter of the data configuration.

ADE_m = 1/T sum_t || Y_m[t] - Y_gt[t] ||_2,   FDE_m = || Y_m[T] - Y_gt[T] ||_2.
"""

from __future__ import annotations

import numpy as np

from mmtp.spec import PAPER
from mmtp.spec.arguments import (check_probabilities, check_renormalisable, metric_arguments,
                                 prediction_arrays)
from mmtp.spec.schema import (BEST_MODE, BEST_PROBABILITY, BRIER_MIN_FDE, MIN_ADE, MIN_FDE, MISS_RATE,
                             SAMPLE_BRIER_MIN_FDE, SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_MISS)


def displacement_errors(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """d_mt = || Y_m[t] - Y_gt[t] ||_2:  (B, M, T, 2), (B, T, 2) -> (B, M, T).

    `hypot` never squares its arguments: exact at 1e-300, finite at 1e200."""
    d = trajectories - future[:, None, :, :]  # [B, M, T, 2]
    return np.hypot(d[..., 0], d[..., 1])  # [B, M, T]


def evaluate(trajectories: np.ndarray, future: np.ndarray, probabilities: np.ndarray | None = None,
             k: int = PAPER.num_modes, miss_threshold: float = PAPER.miss_threshold,
             convention: str = "argoverse1") -> dict[str, np.ndarray]:
    """minADE, minFDE, brier-minFDE and miss rate (see the module docstring for the rules).

    Args:
        trajectories: (B, M, T, 2) predictions; future: (B, T, 2) ground truth
        probabilities: (B, M) or None (then no brier-minFDE, and AV1 keeps the first K modes)
        k: modes allowed (K = 6); miss_threshold: metres (2.0)
        convention: "argoverse1" (default, the paper's) or "argoverse2"

    Returns:
        per sample: "min_ade", "min_fde", "miss" (bool), "best_mode" (index into the submitted
        modes), "brier_min_fde" and "best_probability" (with probabilities); and their means
        "minADE", "minFDE", "MR", "brier-minFDE" (floats).
    """
    trajectories, future, _, probabilities = prediction_arrays(trajectories, future, probabilities=probabilities)
    b, m = trajectories.shape[:2]
    k, miss_threshold, convention = metric_arguments(k, miss_threshold, convention, m)  # mmtp.spec.arguments
    if probabilities is not None:
        check_probabilities(probabilities, convention)
    if convention == "argoverse1":
        kept = min(k, m)
        if probabilities is not None:
            order = np.argsort(-probabilities, axis=1, kind="stable")[:, :kept]  # [B, K'] ranked by probability
        else:
            order = np.broadcast_to(np.arange(kept), (b, kept))  # [B, K'] first K as submitted
    else:
        order = np.broadcast_to(np.arange(m), (b, m))  # [B, M] all, as submitted
    rows = np.arange(b)[:, None]
    candidates = trajectories[rows, order]  # [B, K', T, 2]
    errors = displacement_errors(candidates, future)  # [B, K', T]
    fde = errors[:, :, -1]  # [B, K']
    position = np.argmin(fde, axis=1)  # [B] first smallest, in candidate order
    min_fde = fde[np.arange(b), position]  # [B]
    min_ade = np.mean(errors, axis=2)[np.arange(b), position]  # [B, K', T] -> [B, K'] -> [B]
    miss = min_fde > miss_threshold  # [B] bool, strictly greater
    out = {
        SAMPLE_MIN_ADE: min_ade, SAMPLE_MIN_FDE: min_fde, SAMPLE_MISS: miss,
        BEST_MODE: order[np.arange(b), position],
        MIN_ADE: float(np.mean(min_ade)), MIN_FDE: float(np.mean(min_fde)), MISS_RATE: float(np.mean(miss)),
    }
    if probabilities is not None:
        p = probabilities[rows, order]  # [B, K'] in candidate order
        if convention == "argoverse1":
            with np.errstate(over="ignore"):  # an overflowing sum is reported below, not warned about
                total = np.sum(p, axis=1, keepdims=True)  # [B, 1]
            check_renormalisable(total)
            p = p / total  # [B, K'] renormalised over the kept modes
        # argoverse2: as given (each in [0, 1]), K = 1 included (the module docstring says why)
        best_p = p[np.arange(b), position]  # [B]
        out[BEST_PROBABILITY] = best_p
        out[SAMPLE_BRIER_MIN_FDE] = min_fde + (1.0 - best_p) ** 2
        out[BRIER_MIN_FDE] = float(np.mean(out[SAMPLE_BRIER_MIN_FDE]))
    return out
