"""Evaluation metrics with the official Argoverse semantics, in torch.

The same rules, keys and reductions as `mmtp.reference.metrics.evaluate` (read its module
docstring for the full statement). In short, for Argoverse 1 (the paper's): rank the modes by
probability with a stable descending sort, keep the top K, renormalise their probabilities;
the best mode is the first kept one with the smallest FDE; minADE is that mode's ADE;
brier-minFDE = minFDE + (1 - p)^2; a miss is minFDE > threshold (strict). Argoverse 2
scores all submitted modes (at most K) in submitted order, probabilities in [0, 1].
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from ._checks import as_float_tensor, check_finite, check_trajectories_future, decision_dtype

CONVENTIONS = ("argoverse1", "argoverse2")


def displacement_errors(trajectories: Tensor, future: Tensor) -> Tensor:
    """d_mt = || Y_m[t] - Y_gt[t] ||_2:  (B, M, T, 2), (B, T, 2) -> (B, M, T)."""
    return torch.linalg.vector_norm(trajectories - future[:, None, :, :], dim=-1)


def _validate(trajectories, future, probabilities, k, miss_threshold, convention):
    trajectories = as_float_tensor("trajectories", trajectories)
    trajectories = trajectories.detach().to(decision_dtype(trajectories.device))  # as the reference: float64
    future = as_float_tensor("future", future, like=trajectories)
    check_trajectories_future(trajectories, future)
    b, m = trajectories.shape[:2]
    check_finite("trajectories", trajectories)
    check_finite("future", future)
    if not isinstance(k, int) or isinstance(k, bool) or k < 1:
        raise ValueError(f"k: expected an int >= 1, got {k!r}")
    if (not isinstance(miss_threshold, (int, float)) or isinstance(miss_threshold, bool)
            or not math.isfinite(miss_threshold) or miss_threshold < 0):
        raise ValueError(f"miss_threshold: expected a finite number >= 0, got {miss_threshold!r}")
    if convention not in CONVENTIONS:
        raise ValueError(f"convention: expected one of {CONVENTIONS}, got {convention!r}")
    if probabilities is not None:
        probabilities = as_float_tensor("probabilities", probabilities, like=trajectories)
        if tuple(probabilities.shape) != (b, m):
            raise ValueError(f"probabilities: expected shape ({b}, {m}) to match trajectories, "
                             f"got {tuple(probabilities.shape)}")
        if not bool(torch.isfinite(probabilities).all()) or bool((probabilities < 0).any()):
            raise ValueError("probabilities: expected finite values >= 0")
    if convention == "argoverse2":
        if m > k:
            raise ValueError(f"trajectories: Argoverse 2 scores at most k = {k} modes, got {m}")
        if probabilities is not None and bool((probabilities > 1).any()):
            raise ValueError("probabilities: Argoverse 2 expects values in [0, 1]")
    return trajectories, future, probabilities


@torch.no_grad()
def evaluate(trajectories: Tensor, future: Tensor, probabilities: Tensor | None = None, k: int = 6,
             miss_threshold: float = 2.0, convention: str = "argoverse1") -> dict:
    """minADE, minFDE, brier-minFDE and miss rate, as `mmtp.reference.metrics.evaluate`.

    Args:
        trajectories: (B, M, T, 2); future: (B, T, 2); probabilities: (B, M) or None
            (tensors, or arrays, which are converted). Everything is computed in float64, as
            in the reference, so rankings, best modes and misses are the reference's on the
            same numbers (float32 only on a device without float64).
        k: modes allowed (6); miss_threshold: metres (2.0); convention: "argoverse1" | "argoverse2"

    Returns:
        per sample, tensors on the trajectories' device: "min_ade", "min_fde" (float64),
        "miss" (bool), "best_mode" (int64, index into the submitted modes), and with
        probabilities "best_probability", "brier_min_fde"; their means as Python floats:
        "minADE", "minFDE", "MR", and with probabilities "brier-minFDE".
    """
    trajectories, future, probabilities = _validate(trajectories, future, probabilities, k, miss_threshold,
                                                    convention)
    b, m = trajectories.shape[:2]
    device = trajectories.device
    if convention == "argoverse1":
        kept = min(k, m)
        if probabilities is not None:
            order = torch.argsort(-probabilities, dim=1, stable=True)[:, :kept]  # [B, K'] ranked by probability
        else:
            order = torch.arange(kept, device=device).expand(b, kept)  # [B, K'] first K as submitted
    else:
        order = torch.arange(m, device=device).expand(b, m)  # [B, M] all, as submitted
    rows = torch.arange(b, device=device)
    candidates = trajectories[rows[:, None], order]  # [B, K', T, 2]
    errors = displacement_errors(candidates, future)  # [B, K', T]
    fde = errors[:, :, -1]  # [B, K']
    position = torch.argmin(fde, dim=1)  # [B] first smallest, in candidate order
    min_fde = fde[rows, position]
    min_ade = errors.mean(dim=2)[rows, position]
    miss = min_fde > miss_threshold
    out = {
        "min_ade": min_ade, "min_fde": min_fde, "miss": miss, "best_mode": order[rows, position],
        "minADE": float(min_ade.mean()), "minFDE": float(min_fde.mean()), "MR": float(miss.double().mean()),
    }
    if probabilities is not None:
        p = probabilities[rows[:, None], order]  # [B, K']
        total = p.sum(dim=1, keepdim=True)
        if bool((total <= 0).any()):
            bad = torch.nonzero(total[:, 0] <= 0).flatten().tolist()
            raise ValueError(f"probabilities: the scored modes' probabilities sum to 0 in samples {bad}; "
                             f"cannot renormalise")
        p = p / total  # renormalised over the kept modes
        best_p = p[rows, position]
        out["best_probability"] = best_p
        out["brier_min_fde"] = min_fde + (1.0 - best_p) ** 2
        out["brier-minFDE"] = float(out["brier_min_fde"].mean())
    return out


__all__ = ["CONVENTIONS", "displacement_errors", "evaluate"]
