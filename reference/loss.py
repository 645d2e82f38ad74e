"""The training objective (paper, Sec. III-C): L = L_score + alpha * L_traj."""

from __future__ import annotations

import numpy as np

from mmtp.spec import PAPER
from mmtp.spec.arguments import loss_arguments, prediction_arrays, temperature_argument
from mmtp.spec.schema import BEST_MODE, FINAL_DISPLACEMENT_ERRORS, LOSS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS

from .layers import softmax


def final_displacement_errors(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """FDE_m = || Y_m[T] - Y_gt[T] ||_2 for every mode: (B, M, T, 2), (B, T, 2) -> (B, M).

    The norm is `hypot`, which never squares its arguments, so it is exact at 1e-300 and
    finite at 1e200 where x^2 + y^2 would underflow or overflow."""
    d = trajectories[:, :, -1, :] - future[:, None, -1, :]  # [B, M, 2]
    return np.hypot(d[..., 0], d[..., 1])  # [B, M]


def best_mode(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """j* = argmin_m FDE_m, the first such m on ties (NumPy's argmin): (B,) int."""
    trajectories, future, _, _ = prediction_arrays(trajectories, future)
    return np.argmin(final_displacement_errors(trajectories, future), axis=1)


def smooth_l1(x: np.ndarray, beta: float = 1.0) -> np.ndarray:
    """SmoothL1_beta(x) = 0.5 x^2 / beta if |x| < beta else |x| - 0.5 beta   (element-wise)."""
    ax = np.abs(x)
    with np.errstate(over="ignore"):  # x * x may overflow where |x| >= beta; that branch is not taken there
        return np.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta)


def log_softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """log softmax(x) = x - max x - log sum exp(x - max x)."""
    shifted = x - np.max(x, axis=axis, keepdims=True)
    return shifted - np.log(np.sum(np.exp(shifted), axis=axis, keepdims=True))


def loss(trajectories: np.ndarray, scores: np.ndarray, future: np.ndarray, alpha: float = PAPER.loss_alpha,
         beta: float = PAPER.smooth_l1_beta, temperature: float = PAPER.score_temperature) -> dict[str, np.ndarray]:
    """L = L_score + alpha * L_traj, with these reductions:

        FDE_bm    = || Y_bm[T_f] - Y_gt,b[T_f] ||_2
        j*_b      = argmin_m FDE_bm                      (first index on ties)
        L_traj    = 1/B sum_b 1/(2 T_f) sum_{t, c} SmoothL1_beta(Y_b,j*_b[t, c] - Y_gt,b[t, c])
                    -- mean over every step and both coordinates of the best mode, then over the batch
        p_gt,b    = softmax_m(-FDE_bm / tau)             a label: it carries no gradient; tau = temperature
                    (metres; the paper's softmax(-FDE) is tau = 1, the default)
        L_score   = 1/B sum_b ( - sum_m p_gt,bm log p_bm ),  log p = log_softmax(scores)
                    -- cross entropy summed over modes, mean over the batch

    Only mode j* enters L_traj, so its gradient reaches only that mode's path (winner
    takes all); every mode enters L_score.

    Args:
        trajectories: (B, M, T_f, 2); scores: (B, M) logits (the model's "scores");
        future: (B, T_f, 2); alpha: weight of L_traj (0.5); beta: smooth-L1 transition (1.0 m);
        temperature: tau of the soft targets (`Config.score_temperature`, 1.0 m).

    Returns:
        {"loss", "score_loss", "trajectory_loss"} (scalars), "best_mode" (B,), "soft_targets" (B, M),
        "final_displacement_errors" (B, M).
    """
    alpha, beta = loss_arguments(alpha, beta)  # the checks: mmtp.spec.arguments
    temperature = temperature_argument(temperature)
    trajectories, future, scores, _ = prediction_arrays(trajectories, future, scores=scores)
    b = trajectories.shape[0]
    fde = final_displacement_errors(trajectories, future)  # [B, M]
    j = np.argmin(fde, axis=1)  # [B]
    best = trajectories[np.arange(b), j]  # [B, T_f, 2]
    trajectory_loss = np.mean(smooth_l1(best - future, beta))  # mean over B, T_f and 2 at once (equal counts)
    soft_targets = softmax(-fde / temperature, axis=1)  # [B, M]
    score_loss = np.mean(-np.sum(soft_targets * log_softmax(scores, axis=1), axis=1))
    return {
        LOSS: score_loss + alpha * trajectory_loss,
        SCORE_LOSS: score_loss,
        TRAJECTORY_LOSS: trajectory_loss,
        BEST_MODE: j,
        SOFT_TARGETS: soft_targets,
        FINAL_DISPLACEMENT_ERRORS: fde,
    }
