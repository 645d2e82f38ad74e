"""Evaluation metrics with the official Argoverse semantics, in torch.

The same rules, keys and reductions as `mmtp.reference.metrics.evaluate` (read its module
docstring for the full statement). In short, for Argoverse 1 (the paper's): rank the modes by
probability with a stable descending sort, keep the top K, renormalise their probabilities;
the best mode is the first kept one with the smallest FDE; minADE is that mode's ADE;
brier-minFDE = minFDE + (1 - p)^2; a miss is minFDE > threshold (strict). Argoverse 2
scores all submitted modes (at most K) in submitted order, probabilities in [0, 1] used as
given, K = 1 included (av2's `compute_brier_fde(..., normalize=False)`: the reference's module
docstring says why).
"""

from __future__ import annotations

import torch
from torch import Tensor

from mmtp.spec import PAPER
from mmtp.spec.arguments import (check_probabilities, check_renormalisable, metric_arguments,
                                 prediction_shapes)
from mmtp.spec.schema import (BEST_MODE, BEST_PROBABILITY, BRIER_MIN_FDE, MIN_ADE, MIN_FDE, MISS_RATE,
                             SAMPLE_BRIER_MIN_FDE, SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_MISS)

from ._checks import as_float_tensor, as_numpy, check_finite_tensor, decision_dtype, hypot_norm


def displacement_errors(trajectories: Tensor, future: Tensor) -> Tensor:
    """d_mt = || Y_m[t] - Y_gt[t] ||_2:  (B, M, T, 2), (B, T, 2) -> (B, M, T)."""
    return hypot_norm(trajectories - future[:, None, :, :])


def _validate(trajectories, future, probabilities, k, miss_threshold, convention):
    """The contract's checks (`mmtp.spec.arguments`), on tensors converted to float64."""
    trajectories = as_float_tensor("trajectories", trajectories)
    exact = decision_dtype(trajectories.device)
    trajectories = trajectories.detach().to(exact)  # as the reference: float64
    future = as_float_tensor("future", future).to(dtype=exact, device=trajectories.device)
    if probabilities is not None:
        probabilities = as_float_tensor("probabilities", probabilities).to(dtype=exact, device=trajectories.device)
    b, m, _ = prediction_shapes(trajectories.shape, future.shape,
                                probabilities=None if probabilities is None else probabilities.shape)
    check_finite_tensor("trajectories", trajectories)
    check_finite_tensor("future", future)
    k, miss_threshold, convention = metric_arguments(k, miss_threshold, convention, m)
    if probabilities is not None:
        check_probabilities(as_numpy(probabilities), convention)
    return trajectories, future, probabilities, k, miss_threshold, convention


@torch.no_grad()
def evaluate(trajectories: Tensor, future: Tensor, probabilities: Tensor | None = None, k: int = PAPER.num_modes,
             miss_threshold: float = PAPER.miss_threshold, convention: str = "argoverse1") -> dict:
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
    trajectories, future, probabilities, k, miss_threshold, convention = _validate(
        trajectories, future, probabilities, k, miss_threshold, convention)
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
        SAMPLE_MIN_ADE: min_ade, SAMPLE_MIN_FDE: min_fde, SAMPLE_MISS: miss, BEST_MODE: order[rows, position],
        MIN_ADE: float(min_ade.mean()), MIN_FDE: float(min_fde.mean()), MISS_RATE: float(miss.double().mean()),
    }
    if probabilities is not None:
        p = probabilities[rows[:, None], order]  # [B, K']
        if convention == "argoverse1":
            total = p.sum(dim=1, keepdim=True)  # [B, 1]
            check_renormalisable(as_numpy(total))
            p = p / total  # renormalised over the kept modes
        best_p = p[rows, position]  # argoverse2: as given, K = 1 included (the module docstring)
        out[BEST_PROBABILITY] = best_p
        out[SAMPLE_BRIER_MIN_FDE] = min_fde + (1.0 - best_p) ** 2
        out[BRIER_MIN_FDE] = float(out[SAMPLE_BRIER_MIN_FDE].mean())
    return out


__all__ = ["displacement_errors", "evaluate"]
