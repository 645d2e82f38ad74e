"""The training objective (paper, Sec. III-C): L = L_score + alpha * L_traj, in torch."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from mmtp.spec import PAPER
from mmtp.spec.arguments import loss_arguments, prediction_shapes, temperature_argument
from mmtp.spec.schema import BEST_MODE, FINAL_DISPLACEMENT_ERRORS, LOSS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS

from ._checks import as_float_tensor, check_finite_tensor, decision_dtype, hypot_norm


def final_displacement_errors(trajectories: Tensor, future: Tensor) -> Tensor:
    """FDE_m = || Y_m[T] - Y_gt[T] ||_2 for every mode: (B, M, T, 2), (B, T, 2) -> (B, M)."""
    return hypot_norm(trajectories[:, :, -1, :] - future[:, None, -1, :])


def loss(trajectories: Tensor, scores: Tensor, future: Tensor, alpha: float = PAPER.loss_alpha,
         beta: float = PAPER.smooth_l1_beta, temperature: float = PAPER.score_temperature, *,
         validate: bool = True) -> dict[str, Tensor]:
    """L = L_score + alpha * L_traj, with exactly the reference's reductions
    (`mmtp.reference.loss.loss`):

        FDE_bm    = || Y_bm[T_f] - Y_gt,b[T_f] ||_2
        j*_b      = argmin_m FDE_bm                      (first index on ties)
        L_traj    = 1/B sum_b 1/(2 T_f) sum_{t, c} SmoothL1_beta(Y_b,j*_b[t, c] - Y_gt,b[t, c])
        p_gt,b    = softmax_m(-FDE_bm / tau)             a label: computed without gradient; tau = temperature
        L_score   = 1/B sum_b ( - sum_m p_gt,bm log p_bm ),  log p = log_softmax(scores)

    Winner takes all: L_traj reads the trajectories only at the best mode (a gather), so its
    gradient is exactly zero for every other mode's trajectory, and hence for everything that
    feeds only that mode (its attention head, its decoder input). FDE, j* and p_gt are
    computed without gradient and in float64 (as the reference computes everything), so that
    float32 predictions get the reference's best mode on the same numbers; the loss terms
    are in the trajectories' dtype.

    Args:
        trajectories: (B, M, T_f, 2); scores: (B, M) logits (the model's "scores");
        future: (B, T_f, 2) (moved to the trajectories' device);
        alpha: weight of L_traj (0.5); beta: smooth-L1 transition (1.0 m);
        temperature: tau of the soft targets (`Config.score_temperature`; the paper's 1.0 m);
        validate: check that the inputs are finite (one device sync; turn off in a compiled loop).
            Shapes and alpha, beta are checked always.

    Returns:
        "loss", "score_loss", "trajectory_loss": 0-d tensors in the autograd graph;
        "best_mode" (B,) int64, "soft_targets" (B, M) (the scores' dtype),
        "final_displacement_errors" (B, M) (the trajectories' dtype): tensors without gradient.
    """
    alpha, beta = loss_arguments(alpha, beta)  # the contract's checks, as in the reference
    temperature = temperature_argument(temperature)
    trajectories = as_float_tensor("trajectories", trajectories)
    future = as_float_tensor("future", future).to(trajectories.device)
    scores = as_float_tensor("scores", scores)
    b, m, _ = prediction_shapes(trajectories.shape, future.shape, scores=scores.shape)
    if validate:
        for name, x in (("trajectories", trajectories), ("future", future), ("scores", scores)):
            check_finite_tensor(name, x)
    with torch.no_grad():
        exact = decision_dtype(trajectories.device)
        fde = final_displacement_errors(trajectories.detach().to(exact), future.to(exact))  # [B, M]
        j = torch.argmin(fde, dim=1)  # [B], the first minimum on ties
        soft_targets = torch.softmax(-fde / temperature, dim=1)  # [B, M]
    rows = torch.arange(b, device=trajectories.device)
    best = trajectories[rows, j]  # [B, T_f, 2]: only mode j* is read
    trajectory_loss = F.smooth_l1_loss(best, future.to(best.dtype), reduction="mean", beta=beta)  # mean over B, T_f, 2
    log_p = torch.log_softmax(scores, dim=1)  # [B, M]
    score_loss = (-(soft_targets.to(log_p.dtype) * log_p).sum(dim=1)).mean()
    return {
        LOSS: score_loss + alpha * trajectory_loss,
        SCORE_LOSS: score_loss,
        TRAJECTORY_LOSS: trajectory_loss,
        BEST_MODE: j,
        SOFT_TARGETS: soft_targets.to(log_p.dtype),
        FINAL_DISPLACEMENT_ERRORS: fde.to(trajectories.dtype),
    }


__all__ = [FINAL_DISPLACEMENT_ERRORS, "loss"]
