"""The loss, the metrics and the loss's gradients written directly from their formulas.

Plain Python loops over samples, modes, steps and coordinates, with the `math` module:
slow, and meant to be read against the paper (Sec. III-C) and the Argoverse 1 evaluator,
not against any vectorised code. The conformance checks compare implementations with these.

    FDE_m      = || Y_m[T] - Y_gt[T] ||_2
    ADE_m      = 1/T sum_t || Y_m[t] - Y_gt[t] ||_2
    j*         = the first m with the smallest FDE_m
    L_traj     = mean_b  1/(2T) sum_{t,c} SmoothL1_beta(Y_{b,j*}[t,c] - Y_gt,b[t,c])
    p_gt       = softmax_m(-FDE_m)        (a label: no gradient flows through it)
    L_score    = mean_b  - sum_m p_gt,m log softmax(s)_m
    L          = L_score + alpha L_traj
"""

from __future__ import annotations

import math

import numpy as np

from mmtp.spec.schema import (BEST_MODE, BEST_PROBABILITY, BRIER_MIN_FDE, FINAL_DISPLACEMENT_ERRORS, LOSS,
                             MIN_ADE, MIN_FDE, MISS_RATE, SAMPLE_BRIER_MIN_FDE, SAMPLE_MIN_ADE, SAMPLE_MIN_FDE,
                             SAMPLE_MISS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS)


def smooth_l1(x: float, beta: float) -> float:
    """0.5 x^2 / beta where |x| < beta, |x| - 0.5 beta elsewhere."""
    return 0.5 * x * x / beta if abs(x) < beta else abs(x) - 0.5 * beta


def smooth_l1_derivative(x: float, beta: float) -> float:
    """d SmoothL1 / dx = x / beta where |x| < beta, sign(x) elsewhere."""
    return x / beta if abs(x) < beta else math.copysign(1.0, x)


def _dist(y, g, t: int) -> float:
    return math.hypot(float(y[t][0]) - float(g[t][0]), float(y[t][1]) - float(g[t][1]))


def _first_argmin(values: list[float]) -> int:
    best = 0
    for i, v in enumerate(values):
        if v < values[best]:
            best = i
    return best


def _softmax(values: list[float]) -> list[float]:
    top = max(values)
    e = [math.exp(v - top) for v in values]
    total = sum(e)
    return [x / total for x in e]


def loss(trajectories, scores, future, alpha: float = 0.5, beta: float = 1.0) -> dict:
    """The training objective, sample by sample. Returns the keys of `mmtp.reference.loss`."""
    alpha, beta = float(alpha), float(beta)  # a NumPy scalar is a number, not a precision (np.float32(0.5))
    y, s, g = np.asarray(trajectories, float), np.asarray(scores, float), np.asarray(future, float)
    b_count, m_count, t_count, _ = y.shape
    traj_sum, score_sum = 0.0, 0.0
    best, soft, fdes = [], [], []
    for b in range(b_count):
        fde = [_dist(y[b, m], g[b], t_count - 1) for m in range(m_count)]
        j = _first_argmin(fde)
        per_sample = 0.0
        for t in range(t_count):
            for c in range(2):
                per_sample += smooth_l1(float(y[b, j, t, c]) - float(g[b, t, c]), beta)
        traj_sum += per_sample / (2 * t_count)
        p_gt = _softmax([-f for f in fde])
        log_norm = max(s[b]) + math.log(sum(math.exp(float(v) - max(s[b])) for v in s[b]))
        score_sum += -sum(p_gt[m] * (float(s[b, m]) - log_norm) for m in range(m_count))
        best.append(j)
        soft.append(p_gt)
        fdes.append(fde)
    trajectory_loss, score_loss = traj_sum / b_count, score_sum / b_count
    return {LOSS: score_loss + alpha * trajectory_loss, SCORE_LOSS: score_loss,
            TRAJECTORY_LOSS: trajectory_loss, BEST_MODE: np.array(best, dtype=np.int64),
            SOFT_TARGETS: np.array(soft), FINAL_DISPLACEMENT_ERRORS: np.array(fdes)}


def loss_gradients(trajectories, scores, future, alpha: float = 0.5, beta: float = 1.0) -> dict:
    """d term / d trajectories and d term / d scores, element by element.

        d L_traj / d Y[b,m,t,c]  = SmoothL1'(Y[b,j*,t,c] - Y_gt[b,t,c]) / (2 T B)  if m = j*_b, else 0
        d L_traj / d s           = 0
        d L_score / d Y          = 0                       (p_gt is a label)
        d L_score / d s[b,m]     = (softmax(s_b)_m - p_gt,b,m) / B
        d L / d .                = d L_score / d . + alpha d L_traj / d .
    """
    alpha, beta = float(alpha), float(beta)
    y, s, g = np.asarray(trajectories, float), np.asarray(scores, float), np.asarray(future, float)
    b_count, m_count, t_count, _ = y.shape
    d_traj_y = np.zeros(y.shape)
    d_score_s = np.zeros(s.shape)
    for b in range(b_count):
        fde = [_dist(y[b, m], g[b], t_count - 1) for m in range(m_count)]
        j = _first_argmin(fde)
        for t in range(t_count):
            for c in range(2):
                diff = float(y[b, j, t, c]) - float(g[b, t, c])
                d_traj_y[b, j, t, c] = smooth_l1_derivative(diff, beta) / (2 * t_count * b_count)
        p_gt = _softmax([-f for f in fde])
        p = _softmax([float(v) for v in s[b]])
        for m in range(m_count):
            d_score_s[b, m] = (p[m] - p_gt[m]) / b_count
    zeros_y, zeros_s = np.zeros(y.shape), np.zeros(s.shape)
    return {
        TRAJECTORY_LOSS: {"trajectories": d_traj_y, "scores": zeros_s},
        SCORE_LOSS: {"trajectories": zeros_y, "scores": d_score_s},
        LOSS: {"trajectories": alpha * d_traj_y, "scores": d_score_s},
    }


def metrics(trajectories, future, probabilities=None, k: int = 6, miss_threshold: float = 2.0) -> dict:
    """Argoverse 1's evaluator, sample by sample.

    With probabilities: rank the modes by probability, highest first, equal probabilities
    in submitted order (a stable sort); keep the first k; renormalise their probabilities.
    Without: keep the first k modes as submitted. The best kept mode is the first with the
    smallest FDE; minADE is its ADE; a miss is minFDE > miss_threshold (strictly);
    brier-minFDE = minFDE + (1 - p_best)^2.
    """
    k, miss_threshold = int(k), float(miss_threshold)
    y, g = np.asarray(trajectories, float), np.asarray(future, float)
    b_count, m_count, t_count, _ = y.shape
    p = None if probabilities is None else np.asarray(probabilities, float)
    out = {SAMPLE_MIN_ADE: [], SAMPLE_MIN_FDE: [], SAMPLE_MISS: [], BEST_MODE: []}
    if p is not None:
        out[SAMPLE_BRIER_MIN_FDE], out[BEST_PROBABILITY] = [], []
    for b in range(b_count):
        if p is None:
            kept = list(range(min(k, m_count)))
        else:
            kept = sorted(range(m_count), key=lambda m: -float(p[b, m]))[:k]  # Python's sort is stable
        fde = [_dist(y[b, m], g[b], t_count - 1) for m in kept]
        pos = _first_argmin(fde)
        mode = kept[pos]
        ade = sum(_dist(y[b, mode], g[b], t) for t in range(t_count)) / t_count
        out[SAMPLE_MIN_FDE].append(fde[pos])
        out[SAMPLE_MIN_ADE].append(ade)
        out[SAMPLE_MISS].append(fde[pos] > miss_threshold)
        out[BEST_MODE].append(mode)
        if p is not None:
            total = sum(float(p[b, m]) for m in kept)
            best_p = float(p[b, mode]) / total
            out[BEST_PROBABILITY].append(best_p)
            out[SAMPLE_BRIER_MIN_FDE].append(fde[pos] + (1.0 - best_p) ** 2)
    return _summary(out, b_count)


def _summary(out: dict[str, list], b_count: int) -> dict:
    """Per-sample lists as arrays, and their means over the samples (the evaluators' output)."""
    result = {key: np.array(v) for key, v in out.items()}
    result[BEST_MODE] = result[BEST_MODE].astype(np.int64)
    result[SAMPLE_MISS] = result[SAMPLE_MISS].astype(bool)
    result[MIN_ADE] = sum(out[SAMPLE_MIN_ADE]) / b_count
    result[MIN_FDE] = sum(out[SAMPLE_MIN_FDE]) / b_count
    result[MISS_RATE] = sum(out[SAMPLE_MISS]) / b_count
    if SAMPLE_BRIER_MIN_FDE in out:
        result[BRIER_MIN_FDE] = sum(out[SAMPLE_BRIER_MIN_FDE]) / b_count
    return result


def metrics_argoverse2(trajectories, future, probabilities=None, miss_threshold: float = 2.0) -> dict:
    """Argoverse 2's evaluator (`av2.datasets.motion_forecasting.eval.metrics`), sample by sample.

    Every submitted mode is scored, in submitted order (no ranking, no pruning: at most K
    modes are accepted); the best mode is the first with the smallest FDE; minADE is its
    ADE; a miss is minFDE > miss_threshold; with probabilities (each in [0, 1]), they are used
    as given: brier-minFDE = minFDE + (1 - p_best)^2, at K = 1 too (av2's `compute_brier_fde`
    with its default `normalize=False`; no caller in av2 normalises, and its submission reader
    only checks that probabilities sum to 1, never rescales them).
    """
    miss_threshold = float(miss_threshold)
    y, g = np.asarray(trajectories, float), np.asarray(future, float)
    b_count, m_count, t_count, _ = y.shape
    p = None if probabilities is None else np.asarray(probabilities, float)
    out = {SAMPLE_MIN_ADE: [], SAMPLE_MIN_FDE: [], SAMPLE_MISS: [], BEST_MODE: []}
    if p is not None:
        out[SAMPLE_BRIER_MIN_FDE], out[BEST_PROBABILITY] = [], []
    for b in range(b_count):
        fde = [_dist(y[b, m], g[b], t_count - 1) for m in range(m_count)]
        mode = _first_argmin(fde)
        out[SAMPLE_MIN_FDE].append(fde[mode])
        out[SAMPLE_MIN_ADE].append(sum(_dist(y[b, mode], g[b], t) for t in range(t_count)) / t_count)
        out[SAMPLE_MISS].append(fde[mode] > miss_threshold)
        out[BEST_MODE].append(mode)
        if p is not None:
            best_p = float(p[b, mode])  # as given
            out[BEST_PROBABILITY].append(best_p)
            out[SAMPLE_BRIER_MIN_FDE].append(fde[mode] + (1.0 - best_p) ** 2)
    return _summary(out, b_count)


def reader_order(probabilities) -> np.ndarray:
    """The order in which av2's submission reader hands a track's modes to the evaluator: by
    probability, highest first (equal probabilities in submitted order), (B, M) indices."""
    p = np.asarray(probabilities, float)
    return np.array([sorted(range(p.shape[1]), key=lambda m: -float(p[b, m])) for b in range(p.shape[0])],
                    dtype=np.int64).reshape(p.shape)


def all_fdes(trajectories, future) -> np.ndarray:
    """FDE of every mode, (B, M)."""
    y, g = np.asarray(trajectories, float), np.asarray(future, float)
    return np.array([[_dist(y[b, m], g[b], y.shape[2] - 1) for m in range(y.shape[1])] for b in range(y.shape[0])])


__all__ = ["all_fdes", "loss", "loss_gradients", "metrics", "metrics_argoverse2", "reader_order", "smooth_l1",
           "smooth_l1_derivative"]
