"""loss and metrics: against their brute-force definitions (`mmtp.conformance.brute_force`), and their properties.

Inputs are predictions and ground truths (`strategies.PredictionSpec`), rounded to the
adapter's precision first, so that the brute force (float64 loops) sees the same numbers.
Ties are planted exactly (same final point, identical modes, equal probabilities): on an
exact tie the first mode in order wins. A best-mode index that differs from the brute
force's only where two modes' FDEs differ by less than the tolerance but are not equal (a
near tie that rounding may break either way) is not counted against the implementation.

    loss.brute_force        every term, the best mode, the soft targets and the FDEs
    loss.properties         L_traj >= 0; L_score >= H(p_gt) (Gibbs); all terms invariant to a
                            common translation; best mode, FDEs, soft targets and L_score
                            invariant to a common rotation (L_traj is not: smooth-L1 acts per
                            coordinate)
    metrics.brute_force     per sample and mean minADE, minFDE, miss, brier-minFDE, best mode
    metrics.min_fde_bound   minFDE <= the FDE of every scored mode; minFDE, minADE >= 0
    metrics.rigid_invariance  translating and rotating predictions and ground truth together
                            changes no metric
    metrics.miss_threshold  a miss is minFDE > 2.0 m exactly: FDE = 2 is a hit, 2 + 2^-18 a miss
    metrics.ties            exact ties in FDE and in probability resolve to the first mode
                            (probability ranking: a stable sort)
    metrics.mode_count      fewer, as many and more modes than K (K from 1 to 8)
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from .. import brute_force
from ..compare import Comparison, compare, compare_exact, condition
from ..strategies import prediction_specs
from .base import Context, Example, register

LOSS_TERMS = ("loss", "score_loss", "trajectory_loss")
THRESHOLD = 2.0


def _inputs(ctx: Context, spec_or_example) -> dict[str, np.ndarray]:
    data = spec_or_example.data if isinstance(spec_or_example, Example) else spec_or_example.build()
    return {k: ctx.cast(v) for k, v in data.items()}


def best_mode_comparison(ctx: Context, name: str, actual, expected, fdes: np.ndarray, kind="brute_force") -> Comparison:
    """Exact agreement of mode indices, except on near ties (FDEs within tolerance, not equal)."""
    actual, expected = np.asarray(actual).astype(np.int64), np.asarray(expected).astype(np.int64)
    if actual.shape != expected.shape:
        return compare_exact(name, actual, expected)
    tol = ctx.tol(kind, "min_fde")
    ok = actual == expected
    for b in np.flatnonzero(~ok):
        a, e = int(actual[b]), int(expected[b])
        if 0 <= a < fdes.shape[1]:
            fa, fe = fdes[b, a], fdes[b, e]
            if fa != fe and abs(fa - fe) <= tol.atol + tol.rtol * abs(fe):
                ok[b] = True  # a near tie: rounding may break it either way
    return compare_exact(name, np.where(ok, expected, actual), expected,
                         "first mode with the smallest FDE (near ties within tolerance excused)")


def _miss_margin(ctx: Context) -> float:
    """How far from the threshold rounding of an FDE may reach: 4 ulps of the adapter's precision."""
    return 4 * float(np.finfo(ctx.dtype).eps) * THRESHOLD


def miss_comparison(ctx: Context, name: str, actual, expected, min_fde: np.ndarray, margin: float | None = None) -> Comparison:
    """Exact agreement of misses, except where minFDE is within rounding of the threshold but not on it."""
    actual, expected = np.asarray(actual).astype(bool), np.asarray(expected).astype(bool)
    if actual.shape != expected.shape:
        return compare_exact(name, actual, expected)
    margin = _miss_margin(ctx) if margin is None else margin
    near = (np.abs(min_fde - THRESHOLD) <= margin) & (min_fde != THRESHOLD)
    return compare_exact(name, np.where(near, expected, actual), expected, "miss = minFDE > 2.0 m, strictly")


# ---- loss --------------------------------------------------------------------------------------

def _loss_comparisons(ctx: Context, x: dict) -> list[Comparison]:
    got = ctx.call("loss", x["trajectories"], x["scores"], x["future"], alpha=0.5, beta=1.0)
    want = brute_force.loss(x["trajectories"], x["scores"], x["future"], alpha=0.5, beta=1.0)
    out = [compare(k, np.asarray(got[k], float), want[k], ctx.tol("brute_force", k))
           for k in LOSS_TERMS + ("soft_targets", "final_displacement_errors")]
    out.append(best_mode_comparison(ctx, "best_mode", got["best_mode"], want["best_mode"],
                                    want["final_displacement_errors"]))
    return out


def hand_worked_losses() -> list[Example]:
    """Cases worked by hand: a tie in FDE with different paths (the first mode wins)."""
    future = np.zeros((1, 2, 2))
    future[0, :, 0] = [1.0, 2.0]  # along +x
    y = np.zeros((1, 3, 2, 2))
    y[0, 0] = [[0.0, 1.0], [2.0, 1.0]]  # FDE 1
    y[0, 1] = [[1.0, 0.0], [2.0, -1.0]]  # FDE 1 too, but ADE 0.5 (the ADE-best)
    y[0, 2] = [[1.0, 0.0], [5.0, 0.0]]  # FDE 3
    scores = np.array([[0.0, 1.0, -1.0]])
    return [Example("FDE tie between modes 0 and 1, mode 1 closer on average",
                    {"trajectories": y, "scores": scores, "future": future,
                     "probabilities": np.exp(scores) / np.exp(scores).sum()})]


@register("loss.brute_force", "loss terms, best mode, soft targets and FDEs equal their brute-force definitions",
          strategy=lambda ctx: prediction_specs(), requires=("loss",), examples=lambda ctx: hand_worked_losses(),
          uses_model=False)
def loss_brute_force(ctx: Context, spec) -> list[Comparison]:
    return _loss_comparisons(ctx, _inputs(ctx, spec))


def _rotate(a: np.ndarray, angle: float, shift: np.ndarray) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    r = np.array([[c, -s], [s, c]])
    return a @ r.T + shift


@register("loss.properties",
          "L_traj >= 0, L_score >= H(p_gt), translation invariance, rotation invariance of the best mode and L_score",
          strategy=lambda ctx: st.tuples(prediction_specs(scales=("realistic", "tiny"), near_threshold=False),
                                         st.floats(-math.pi, math.pi), st.integers(0, 2**32 - 1)),
          requires=("loss",), uses_model=False)
def loss_properties(ctx: Context, example) -> list[Comparison]:
    spec, angle, seed = example
    x = _inputs(ctx, spec)
    assume(_unique_best(x["trajectories"], x["future"]))
    shift = np.random.default_rng(seed).uniform(-100.0, 100.0, 2)
    got = ctx.call("loss", x["trajectories"], x["scores"], x["future"])
    p_gt = brute_force.loss(x["trajectories"], x["scores"], x["future"])["soft_targets"]
    entropy = -np.sum(np.where(p_gt > 0, p_gt * np.log(np.where(p_gt > 0, p_gt, 1.0)), 0.0), axis=1).mean()
    score_tol = ctx.tol("brute_force", "score_loss")
    out = [
        compare("trajectory_loss >= 0", min(float(got["trajectory_loss"]), 0.0), 0.0, ctx.tol("exact", "loss")),
        compare("H(p_gt) - score_loss <= 0", max(entropy - float(got["score_loss"]), 0.0), 0.0, score_tol),
    ]
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    for label, transform in (("translated", lambda a: a + shift), ("rotated", lambda a: _rotate(a, angle, shift))):
        y2, g2 = ctx.cast(transform(x["trajectories"])), ctx.cast(transform(x["future"]))
        moved = ctx.call("loss", y2, x["scores"], g2)
        keys = LOSS_TERMS + ("soft_targets", "final_displacement_errors") if label == "translated" else (
            "score_loss", "soft_targets", "final_displacement_errors")
        for k in keys:
            out.append(compare(f"{k} ({label})", np.asarray(moved[k], float), np.asarray(got[k], float),
                               ctx.tol("invariance", k)))
        out.append(best_mode_comparison(ctx, f"best_mode ({label})", moved["best_mode"], got["best_mode"], fdes,
                                        kind="invariance"))
    return out


# ---- metrics -----------------------------------------------------------------------------------

METRIC_SAMPLES = ("min_ade", "min_fde", "brier_min_fde", "best_probability")
METRIC_MEANS = ("minADE", "minFDE", "MR", "brier-minFDE")


def _metric_comparisons(ctx: Context, x: dict, with_probabilities: bool, k: int, suffix: str = "") -> list[Comparison]:
    p = x["probabilities"] if with_probabilities else None
    got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=THRESHOLD)
    want = brute_force.metrics(x["trajectories"], x["future"], p, k=k, miss_threshold=THRESHOLD)
    out = []
    for key in METRIC_SAMPLES + METRIC_MEANS:
        if key not in want:
            continue
        if key not in got:
            out.append(condition(key + suffix, np.array([False]), "not returned"))
            continue
        if key in ("MR",):
            continue  # the mean of the misses, compared below through the misses
        out.append(compare(key + suffix, np.asarray(got[key], float), want[key], ctx.tol("brute_force", key)))
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    out.append(best_mode_comparison(ctx, "best_mode" + suffix, got.get("best_mode", np.array([])), want["best_mode"], fdes))
    out.append(miss_comparison(ctx, "miss" + suffix, got.get("miss", np.array([])), want["miss"], want["min_fde"]))
    if "MR" in got:
        near = (np.abs(want["min_fde"] - THRESHOLD) <= _miss_margin(ctx)) & (want["min_fde"] != THRESHOLD)
        if not near.any():
            out.append(compare("MR" + suffix, float(got["MR"]), want["MR"], ctx.tol("brute_force", "MR")))
    return out


def _metrics_strategy(**kwargs):
    return st.tuples(prediction_specs(**kwargs), st.booleans(), st.sampled_from((6, 1, 2, 3, 4, 5, 7, 8)))


@register("metrics.brute_force", "minADE, minFDE, miss, brier-minFDE and best mode equal the brute-force evaluator",
          strategy=lambda ctx: _metrics_strategy(), requires=("metrics",), uses_model=False,
          examples=lambda ctx: [(e, True, 6) for e in hand_worked_losses()] + [(e, False, 6) for e in hand_worked_losses()])
def metrics_brute_force(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    return _metric_comparisons(ctx, _inputs(ctx, spec), with_p, k)


@register("metrics.min_fde_bound", "minFDE <= the FDE of every scored mode; minFDE and minADE >= 0",
          strategy=lambda ctx: _metrics_strategy(), requires=("metrics",), uses_model=False)
def min_fde_bound(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = _inputs(ctx, spec)
    p = x["probabilities"] if with_p else None
    got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=THRESHOLD)
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])  # [B, M]
    b, m = fdes.shape
    scored = np.zeros((b, m), dtype=bool)
    for i in range(b):  # the scored modes: the first k by probability (stable), or the first k
        order = sorted(range(m), key=lambda j: -float(p[i, j])) if p is not None else list(range(m))
        scored[i, order[:k]] = True
    min_fde = np.asarray(got["min_fde"], float)
    capped = np.maximum(min_fde[:, None], fdes)  # equals the mode's FDE wherever minFDE <= it
    tol = ctx.tol("brute_force", "min_fde")
    return [
        compare("max(minFDE, FDE_m) vs FDE_m, scored modes", capped, fdes, tol, where=scored),
        compare("minFDE >= 0", np.minimum(min_fde, 0.0), np.zeros(b), ctx.tol("exact", "min_fde")),
        compare("minADE >= 0", np.minimum(np.asarray(got["min_ade"], float), 0.0), np.zeros(b), ctx.tol("exact", "min_ade")),
    ]


@register("metrics.rigid_invariance",
          "translating and rotating predictions and ground truth together changes no metric",
          strategy=lambda ctx: st.tuples(prediction_specs(scales=("realistic", "tiny"), ties=("none", "fde", "duplicate"),
                                                          near_threshold=False),
                                         st.booleans(), st.floats(-math.pi, math.pi), st.integers(0, 2**32 - 1)),
          requires=("metrics",), uses_model=False)
def rigid_invariance(ctx: Context, example) -> list[Comparison]:
    spec, with_p, angle, seed = example
    x = _inputs(ctx, spec)
    assume(_unique_best(x["trajectories"], x["future"]))
    shift = np.random.default_rng(seed).uniform(-100.0, 100.0, 2)
    p = x["probabilities"] if with_p else None
    before = ctx.call("metrics", x["trajectories"], x["future"], p, k=6, miss_threshold=THRESHOLD)
    y2, g2 = ctx.cast(_rotate(x["trajectories"], angle, shift)), ctx.cast(_rotate(x["future"], angle, shift))
    after = ctx.call("metrics", y2, g2, p, k=6, miss_threshold=THRESHOLD)
    out = [compare(f"{k} (moved)", np.asarray(after[k], float), np.asarray(before[k], float), ctx.tol("invariance", k))
           for k in ("min_ade", "min_fde", "brier_min_fde") if k in before]
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    out.append(best_mode_comparison(ctx, "best_mode (moved)", after["best_mode"], before["best_mode"], fdes, kind="invariance"))
    tol = ctx.tol("invariance", "min_fde")
    margin = tol.atol + tol.rtol * THRESHOLD
    min_fde = np.asarray(before["min_fde"], float)
    near = np.abs(min_fde - THRESHOLD) <= margin  # on or near the threshold, rotation may move it across
    out.append(compare_exact("miss (moved)", np.where(near, before["miss"], after["miss"]), before["miss"],
                             "the same misses (FDEs within rounding of 2.0 m excused)"))
    return out


def _unique_best(trajectories: np.ndarray, future: np.ndarray, rel: float = 1e-6) -> bool:
    """No two modes with different final points within `rel` of the smallest FDE: a rotation's
    rounding could break such a tie either way (identical final points stay tied)."""
    fdes = brute_force.all_fdes(trajectories, future)
    for b in range(fdes.shape[0]):
        j = int(np.argmin(fdes[b]))
        close = np.abs(fdes[b] - fdes[b, j]) <= rel * (1.0 + fdes[b, j])
        finals = trajectories[b, :, -1]
        if np.any(close & np.any(finals != finals[j], axis=-1)):
            return False
    return True


def hand_worked_threshold() -> list[Example]:
    """Three samples, one mode each at exactly 2.0 m (a hit), 2 + 2^-18 m (a miss), 2 - 2^-18 m (a hit)."""
    d = 2.0**-18
    future = np.zeros((3, 3, 2))
    future[:, :, 0] = [0.25, 0.5, 0.75]
    y = np.repeat(future[:, None], 2, axis=1).copy()  # [3, 2, 3, 2]
    y[:, 1, -1, 1] += 5.0  # a second, worse mode
    y[0, 0, -1, 1] += 2.0
    y[1, 0, -1, 0] += 2.0 + d
    y[2, 0, -1, 0] -= 2.0 - d
    scores = np.array([[1.0, 0.0]] * 3)
    return [Example("FDE = 2, 2 + 2^-18, 2 - 2^-18 exactly",
                    {"trajectories": y, "scores": scores, "future": future,
                     "probabilities": np.exp(scores) / np.exp(scores).sum(axis=1, keepdims=True)})]


@register("metrics.miss_threshold", "a miss is minFDE > 2.0 m strictly: exactly 2.0 m is a hit, 2 + 2^-18 m a miss",
          strategy=lambda ctx: st.tuples(prediction_specs(near_threshold=True), st.booleans(), st.just(6)),
          requires=("metrics",), uses_model=False,
          examples=lambda ctx: [(e, True, 6) for e in hand_worked_threshold()])
def miss_threshold(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = _inputs(ctx, spec)
    p = x["probabilities"] if with_p else None
    got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=THRESHOLD)
    want = brute_force.metrics(x["trajectories"], x["future"], p, k=k, miss_threshold=THRESHOLD)
    return [miss_comparison(ctx, "miss", got["miss"], want["miss"], want["min_fde"]),
            compare("min_fde", np.asarray(got["min_fde"], float), want["min_fde"], ctx.tol("brute_force", "min_fde")),
            compare("MR", float(got["MR"]), want["MR"], ctx.tol("brute_force", "MR"))]


@register("metrics.ties", "exact ties in FDE and in probability go to the first mode (stable ranking)",
          strategy=lambda ctx: _metrics_strategy(min_modes=2, ties=("fde", "duplicate", "probability", "all")),
          requires=("metrics",), uses_model=False)
def ties(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    return _metric_comparisons(ctx, _inputs(ctx, spec), with_p, k)


@register("metrics.mode_count", "fewer, as many or more modes than K: the first K (by probability) are scored",
          strategy=lambda ctx: st.tuples(prediction_specs(min_modes=1, max_modes=12), st.booleans(), st.integers(1, 8)),
          requires=("metrics",), uses_model=False)
def mode_count(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = _inputs(ctx, spec)
    m = spec.num_modes
    relation = "M < K" if m < k else ("M = K" if m == k else "M > K")
    return _metric_comparisons(ctx, x, with_p, k, suffix=f" ({relation})")
