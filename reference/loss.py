"""The training objective (paper, Sec. III-C): L = L_score + alpha * L_traj."""

from __future__ import annotations

import math

import numpy as np

from .batch import real_array
from .layers import softmax


def _check(trajectories: np.ndarray, future: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both as float64 arrays, or a ValueError naming the one with a wrong dtype, shape or value."""
    trajectories, future = real_array("trajectories", trajectories), real_array("future", future)
    if trajectories.ndim != 4 or trajectories.shape[-1] != 2:
        raise ValueError(f"trajectories: expected shape (B, M, T, 2), got {trajectories.shape}")
    b, m, t, _ = trajectories.shape
    if future.shape != (b, t, 2):
        raise ValueError(f"future: expected shape ({b}, {t}, 2) to match trajectories, got {future.shape}")
    if b < 1 or m < 1 or t < 1:
        raise ValueError(f"trajectories: expected at least one sample, one mode and one step, got {trajectories.shape}")
    for name, a in (("trajectories", trajectories), ("future", future)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: expected finite values, found NaN or inf")
    return trajectories, future


def _is_real_number(value) -> bool:
    """A finite int or float (bool excluded)."""
    return (isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
            and math.isfinite(value))


def final_displacement_errors(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """FDE_m = || Y_m[T] - Y_gt[T] ||_2 for every mode: (B, M, T, 2), (B, T, 2) -> (B, M)."""
    return np.linalg.norm(trajectories[:, :, -1, :] - future[:, None, -1, :], axis=-1)  # [B, M, 2] -> [B, M]


def best_mode(trajectories: np.ndarray, future: np.ndarray) -> np.ndarray:
    """j* = argmin_m FDE_m, the first such m on ties (NumPy's argmin): (B,) int."""
    trajectories, future = _check(trajectories, future)
    return np.argmin(final_displacement_errors(trajectories, future), axis=1)


def smooth_l1(x: np.ndarray, beta: float = 1.0) -> np.ndarray:
    """SmoothL1_beta(x) = 0.5 x^2 / beta if |x| < beta else |x| - 0.5 beta   (element-wise)."""
    ax = np.abs(x)
    return np.where(ax < beta, 0.5 * x * x / beta, ax - 0.5 * beta)


def log_softmax(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """log softmax(x) = x - max x - log sum exp(x - max x)."""
    shifted = x - np.max(x, axis=axis, keepdims=True)
    return shifted - np.log(np.sum(np.exp(shifted), axis=axis, keepdims=True))


def loss(trajectories: np.ndarray, scores: np.ndarray, future: np.ndarray, alpha: float = 0.5,
         beta: float = 1.0) -> dict[str, np.ndarray]:
    """L = L_score + alpha * L_traj, with these reductions:

        FDE_bm    = || Y_bm[T_f] - Y_gt,b[T_f] ||_2
        j*_b      = argmin_m FDE_bm                      (first index on ties)
        L_traj    = 1/B sum_b 1/(2 T_f) sum_{t, c} SmoothL1_beta(Y_b,j*_b[t, c] - Y_gt,b[t, c])
                    -- mean over every step and both coordinates of the best mode, then over the batch
        p_gt,b    = softmax_m(-FDE_bm)                   a label: it carries no gradient
        L_score   = 1/B sum_b ( - sum_m p_gt,bm log p_bm ),  log p = log_softmax(scores)
                    -- cross entropy summed over modes, mean over the batch

    Only mode j* enters L_traj, so its gradient reaches only that mode's path (winner
    takes all); every mode enters L_score.

    Args:
        trajectories: (B, M, T_f, 2); scores: (B, M) logits (the model's "scores");
        future: (B, T_f, 2); alpha: weight of L_traj (0.5); beta: smooth-L1 transition (1.0 m).

    Returns:
        {"loss", "score_loss", "trajectory_loss"} (scalars), "best_mode" (B,), "soft_targets" (B, M),
        "final_displacement_errors" (B, M).
    """
    if not (_is_real_number(alpha) and alpha >= 0):
        raise ValueError(f"alpha: expected a finite number >= 0, got {alpha!r}")
    if not (_is_real_number(beta) and beta > 0):
        raise ValueError(f"beta: expected a finite number > 0, got {beta!r}")
    trajectories, future = _check(trajectories, future)
    scores = real_array("scores", scores)
    b, m = trajectories.shape[:2]
    if scores.shape != (b, m):
        raise ValueError(f"scores: expected shape ({b}, {m}) to match trajectories, got {scores.shape}")
    if not np.all(np.isfinite(scores)):
        raise ValueError("scores: expected finite values, found NaN or inf")
    fde = final_displacement_errors(trajectories, future)  # [B, M]
    j = np.argmin(fde, axis=1)  # [B]
    best = trajectories[np.arange(b), j]  # [B, T_f, 2]
    trajectory_loss = np.mean(smooth_l1(best - future, beta))  # mean over B, T_f and 2 at once (equal counts)
    soft_targets = softmax(-fde, axis=1)  # [B, M]
    score_loss = np.mean(-np.sum(soft_targets * log_softmax(scores, axis=1), axis=1))
    return {
        "loss": score_loss + alpha * trajectory_loss,
        "score_loss": score_loss,
        "trajectory_loss": trajectory_loss,
        "best_mode": j,
        "soft_targets": soft_targets,
        "final_displacement_errors": fde,
    }
