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
    - probabilities must lie in [0, 1] and are normalised over all submitted modes
      (`_compute_brier_score(..., normalize=True)`); the best mode is still the first with
      the smallest FDE in submitted order, and a miss is still FDE > 2.0 m;
    - horizons are 6 s (60 steps) after 5 s of history, a matter of the data configuration.

ADE_m = 1/T sum_t || Y_m[t] - Y_gt[t] ||_2,   FDE_m = || Y_m[T] - Y_gt[T] ||_2.
"""

from __future__ import annotations

import math

import numpy as np

from .batch import real_array

CONVENTIONS = ("argoverse1", "argoverse2")


def displacement_errors(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """d_mt = || Y_m[t] - Y_gt[t] ||_2:  (B, M, T, 2), (B, T, 2) -> (B, M, T)."""
    return np.linalg.norm(trajectories - future[:, None, :, :], axis=-1)


def _validate(trajectories, future, probabilities, k, miss_threshold, convention):
    """All inputs checked and converted (float64), or a ValueError naming the bad argument."""
    trajectories, future = real_array("trajectories", trajectories), real_array("future", future)
    if trajectories.ndim != 4 or trajectories.shape[-1] != 2 or min(trajectories.shape) < 1:
        raise ValueError(f"trajectories: expected shape (B, M, T, 2) with B, M, T >= 1, got {trajectories.shape}")
    b, m, t, _ = trajectories.shape
    if future.shape != (b, t, 2):
        raise ValueError(f"future: expected shape ({b}, {t}, 2) to match trajectories, got {future.shape}")
    for name, a in (("trajectories", trajectories), ("future", future)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: expected finite values, found NaN or inf")
    if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if not (isinstance(miss_threshold, (int, float, np.integer, np.floating))
            and not isinstance(miss_threshold, (bool, np.bool_))
            and math.isfinite(miss_threshold) and miss_threshold >= 0):
        raise ValueError(f"miss_threshold: expected a finite number >= 0, got {miss_threshold!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    if probabilities is not None:
        probabilities = real_array("probabilities", probabilities)
        if probabilities.shape != (b, m):
            raise ValueError(f"probabilities: expected shape ({b}, {m}) to match trajectories, got {probabilities.shape}")
        if not np.all(np.isfinite(probabilities)) or np.any(probabilities < 0):
            raise ValueError("probabilities: expected finite values >= 0")
    if convention == "argoverse2":
        if m > k:
            raise ValueError(f"trajectories: Argoverse 2 scores at most k = {k} modes, got {m}")
        if probabilities is not None and np.any(probabilities > 1):
            raise ValueError("probabilities: Argoverse 2 expects values in [0, 1]")
    return trajectories, future, probabilities


def evaluate(trajectories: np.ndarray, future: np.ndarray, probabilities: np.ndarray | None = None,
             k: int = 6, miss_threshold: float = 2.0, convention: str = "argoverse1") -> dict[str, np.ndarray]:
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
    trajectories, future, probabilities = _validate(trajectories, future, probabilities, k, miss_threshold, convention)
    b, m = trajectories.shape[:2]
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
        "min_ade": min_ade, "min_fde": min_fde, "miss": miss,
        "best_mode": order[np.arange(b), position],
        "minADE": float(np.mean(min_ade)), "minFDE": float(np.mean(min_fde)), "MR": float(np.mean(miss)),
    }
    if probabilities is not None:
        p = probabilities[rows, order]  # [B, K'] in candidate order
        with np.errstate(over="ignore"):  # an overflowing sum is reported below, not warned about
            total = np.sum(p, axis=1, keepdims=True)  # [B, 1]
        if np.any(total <= 0):
            bad = np.flatnonzero(total[:, 0] <= 0).tolist()
            raise ValueError(f"probabilities: the scored modes' probabilities sum to 0 in samples {bad}; cannot renormalise")
        if not np.all(np.isfinite(total)):
            bad = np.flatnonzero(~np.isfinite(total[:, 0])).tolist()
            raise ValueError(f"probabilities: the scored modes' probabilities sum to more than the largest float "
                             f"in samples {bad}; cannot renormalise")
        p = p / total  # [B, K'] renormalised over the kept modes
        best_p = p[np.arange(b), position]  # [B]
        out["best_probability"] = best_p
        out["brier_min_fde"] = min_fde + (1.0 - best_p) ** 2
        out["brier-minFDE"] = float(np.mean(out["brier_min_fde"]))
    return out
