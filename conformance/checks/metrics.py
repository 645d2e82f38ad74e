"""metrics (Argoverse 1): against the brute-force evaluator (`mmtp.conformance.brute_force.metrics`), and their properties.

Inputs are predictions and ground truths (`strategies.PredictionSpec`), rounded to the
adapter's precision first, so that the brute force (float64 loops) sees the same numbers.
Ties are planted exactly (same final point, identical modes, equal probabilities): on an
exact tie the first mode in order wins. A best-mode index that differs from the brute
force's only where two modes' FDEs differ by less than the tolerance but are not equal (a
near tie that rounding may break either way) is not counted against the implementation.

    metrics.brute_force     per sample and mean minADE, minFDE, miss, brier-minFDE, best mode
    metrics.min_fde_bound   minFDE <= the FDE of every scored mode; minFDE, minADE >= 0
    metrics.rigid_invariance  translating and rotating predictions and ground truth together
                            changes no metric
    metrics.miss_threshold  a miss is minFDE > t exactly, t drawn (0.5 to 4 m): FDE = t is a hit,
                            t + 2^-18 a miss
    metrics.ties            exact ties in FDE and in probability resolve to the first mode
                            (probability ranking: a stable sort), ties at the top-K cut included

The miss threshold and the confidences (softmax, unnormalised, with exact zeros) are drawn;
the rare cases (ties at the cut, zeros, exact boundaries at other thresholds) also run as
constructed explicit examples every time.
    metrics.mode_count      fewer, as many and more modes than K (K from 1 to 8)
    metrics.argoverse2      Argoverse 2's convention on the modes as av2's reader hands them
                            (re-sorted by probability: an exact FDE tie goes to the more probable
                            mode), against its brute force, ties and thresholds drawn
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from mmtp.spec.schema import (BEST_MODE, BEST_PROBABILITY, BRIER_MIN_FDE, MIN_ADE, MIN_FDE, MISS_RATE,
                             SAMPLE_BRIER_MIN_FDE, SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_MISS)

from .. import brute_force
from ..compare import Comparison, compare, compare_exact, condition
from ..strategies import CONFIDENCES, MISS_THRESHOLDS, PredictionSpec, choice, prediction_specs
from ..strategies import record
from ._predictions import best_mode_comparison, hand_worked_losses, inputs, number, rotate, unique_best
from .base import Context, Example, register


THRESHOLD = 2.0


def _miss_margin(ctx: Context, threshold: float = THRESHOLD) -> float:
    """How far from the threshold rounding of an FDE may reach: 4 ulps of the adapter's precision."""
    return 4 * float(np.finfo(ctx.dtype).eps) * threshold


def miss_comparison(ctx: Context, name: str, actual, expected, min_fde: np.ndarray, margin: float | None = None,
                    threshold: float = THRESHOLD) -> Comparison:
    """Exact agreement of misses, except where minFDE is within rounding of the threshold but not on it."""
    actual, expected = np.asarray(actual).astype(bool), np.asarray(expected).astype(bool)
    if actual.shape != expected.shape:
        return compare_exact(name, actual, expected)
    margin = _miss_margin(ctx, threshold) if margin is None else margin
    near = (np.abs(min_fde - threshold) <= margin) & (min_fde != threshold)
    return compare_exact(name, np.where(near, expected, actual), expected, f"miss = minFDE > {threshold} m, strictly")


def threshold_of(spec):
    """The miss threshold an example is scored at: its spec's (drawn, as the spec's type of number),
    2.0 for hand-worked examples."""
    return number(spec, "miss_threshold", THRESHOLD)


METRIC_SAMPLES = (SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_BRIER_MIN_FDE, BEST_PROBABILITY)
METRIC_MEANS = (MIN_ADE, MIN_FDE, MISS_RATE, BRIER_MIN_FDE)


def _metric_comparisons(ctx: Context, x: dict, with_probabilities: bool, k: int, suffix: str = "",
                        threshold: float = THRESHOLD, convention: str = "argoverse1") -> list[Comparison]:
    p = x["probabilities"] if with_probabilities else None
    m = x["trajectories"].shape[1]
    record("metrics.convention", convention)
    record("metrics.k", int(k))
    record("metrics.k_relation", "M<K" if m < k else ("M=K" if m == k else "M>K"))
    record("metrics.miss_threshold", float(threshold))
    record("metrics.probabilities", with_probabilities)
    if convention == "argoverse2":
        got = ctx.call("metrics_argoverse2", x["trajectories"], x["future"], p, k=k, miss_threshold=threshold)
        want = brute_force.metrics_argoverse2(x["trajectories"], x["future"], p, miss_threshold=threshold)
    else:
        got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=threshold)
        want = brute_force.metrics(x["trajectories"], x["future"], p, k=k, miss_threshold=threshold)
    out = []
    for key in METRIC_SAMPLES + METRIC_MEANS:
        if key not in want:
            continue
        if key not in got:
            out.append(condition(key + suffix, np.array([False]), "not returned"))
            continue
        if key in (MISS_RATE,):
            continue  # the mean of the misses, compared below through the misses
        out.append(compare(key + suffix, np.asarray(got[key], float), want[key], ctx.tol("brute_force", key)))
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    out.append(best_mode_comparison(ctx, BEST_MODE + suffix, got.get(BEST_MODE, np.array([])), want[BEST_MODE], fdes))
    out.append(miss_comparison(ctx, SAMPLE_MISS + suffix, got.get(SAMPLE_MISS, np.array([])), want[SAMPLE_MISS], want[SAMPLE_MIN_FDE],
                               threshold=threshold))
    if MISS_RATE in got:
        near = (np.abs(want[SAMPLE_MIN_FDE] - threshold) <= _miss_margin(ctx, threshold)) & (want[SAMPLE_MIN_FDE] != threshold)
        if not near.any():
            out.append(compare(MISS_RATE + suffix, float(got[MISS_RATE]), want[MISS_RATE], ctx.tol("brute_force", MISS_RATE)))
    return out


KS = (6, 1, 2, 3, 4, 5, 7, 8)


def _metrics_strategy(ks=KS, **kwargs):
    """(spec, with probabilities, k): k drawn first, so that "cut" ties are planted at it; the
    miss threshold and the kind of confidences drawn too (issue 15, gaps 5 to 7)."""
    kwargs.setdefault("thresholds", MISS_THRESHOLDS)
    kwargs.setdefault("confidences", CONFIDENCES)
    @st.composite
    def draw_k(draw):
        return choice(draw, "metrics.k", tuple(ks))

    @st.composite
    def with_probabilities(draw):
        return choice(draw, "metrics.probabilities")

    return draw_k().flatmap(lambda k: st.tuples(prediction_specs(k=k, **kwargs), with_probabilities(), st.just(k)))


def constructed_cases() -> list[tuple]:
    """Run every time: ties at the top-K cut (M = 4 to 8, two tied groups), unnormalised
    confidences and exact zeros, exact-boundary FDEs at thresholds other than 2 (0 included),
    one-hot and uniform confidences, every prediction dtype and layout, both orders of modes and
    samples, NumPy scalars as arguments, kilometre-scale FDEs."""
    base = PredictionSpec(batch_size=3, num_modes=6, steps=4, scale="realistic", ties="cut", near_threshold=False,
                          seed=31, k=3, confidences="unnormalised")
    return [(base, True, 3), (base.replace(num_modes=4, k=2, seed=32), True, 2),
            (base.replace(num_modes=8, k=6, seed=33, ties="fde"), True, 6),
            (base.replace(confidences="zeros", ties="probability", seed=34, num_modes=5, k=6), True, 6),
            (base.replace(ties="none", near_threshold=True, miss_threshold=0.5, seed=35, confidences="softmax"), True, 3),
            (base.replace(ties="none", near_threshold=True, miss_threshold=3.0, seed=36), False, 3),
            (base.replace(ties="none", near_threshold=True, miss_threshold=0.0, seed=37, dtype="float32",
                          layout="strided", number_type="numpy"), True, 3),
            (base.replace(confidences="one_hot", ties="fde", seed=38, dtype="float16", layout="reversed",
                          mode_order="reversed", sample_order="reversed"), True, 6),
            (base.replace(confidences="uniform", ties="fde", seed=39, dtype="int32", layout="F",
                          mode_order="by_probability", num_modes=4, k=2), True, 2),
            (base.replace(scale="kilometres", ties="none", seed=40, dtype="int64", layout="readonly",
                          number_type="numpy", num_modes=2, k=5), True, 5)]


@register("metrics.brute_force", "minADE, minFDE, miss, brier-minFDE and best mode equal the brute-force evaluator",
          strategy=lambda ctx: _metrics_strategy(), requires=("metrics",), uses_model=False,
          examples=lambda ctx: [(e, True, 6) for e in hand_worked_losses()] + [(e, False, 6) for e in hand_worked_losses()]
          + constructed_cases())
def metrics_brute_force(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    return _metric_comparisons(ctx, inputs(ctx, spec), with_p, number(spec, "k", k), threshold=threshold_of(spec))


@register("metrics.min_fde_bound", "minFDE <= the FDE of every scored mode; minFDE and minADE >= 0",
          strategy=lambda ctx: _metrics_strategy(), requires=("metrics",), uses_model=False)
def min_fde_bound(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = inputs(ctx, spec)
    p = x["probabilities"] if with_p else None
    got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=threshold_of(spec))
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])  # [B, M]
    b, m = fdes.shape
    scored = np.zeros((b, m), dtype=bool)
    for i in range(b):  # the scored modes: the first k by probability (stable), or the first k
        order = sorted(range(m), key=lambda j: -float(p[i, j])) if p is not None else list(range(m))
        scored[i, order[:k]] = True
    min_fde = np.asarray(got[SAMPLE_MIN_FDE], float)
    capped = np.maximum(min_fde[:, None], fdes)  # equals the mode's FDE wherever minFDE <= it
    tol = ctx.tol("brute_force", SAMPLE_MIN_FDE)
    return [
        compare("max(minFDE, FDE_m) vs FDE_m, scored modes", capped, fdes, tol, where=scored),
        compare("minFDE >= 0", np.minimum(min_fde, 0.0), np.zeros(b), ctx.tol("exact", SAMPLE_MIN_FDE)),
        compare("minADE >= 0", np.minimum(np.asarray(got[SAMPLE_MIN_ADE], float), 0.0), np.zeros(b), ctx.tol("exact", SAMPLE_MIN_ADE)),
    ]


@register("metrics.rigid_invariance",
          "translating and rotating predictions and ground truth together changes no metric",
          strategy=lambda ctx: st.tuples(prediction_specs(scales=("realistic", "tiny"), ties=("none", "fde", "duplicate"),
                                                          near_threshold=False),
                                         st.booleans(), st.floats(-math.pi, math.pi), st.integers(0, 2**32 - 1)),
          requires=("metrics",), uses_model=False)
def rigid_invariance(ctx: Context, example) -> list[Comparison]:
    spec, with_p, angle, seed = example
    x = inputs(ctx, spec)
    assume(unique_best(x["trajectories"], x["future"]))
    shift = np.random.default_rng(seed).uniform(-100.0, 100.0, 2)
    p = x["probabilities"] if with_p else None
    before = ctx.call("metrics", x["trajectories"], x["future"], p, k=6, miss_threshold=THRESHOLD)
    y2, g2 = ctx.cast(rotate(x["trajectories"], angle, shift)), ctx.cast(rotate(x["future"], angle, shift))
    after = ctx.call("metrics", y2, g2, p, k=6, miss_threshold=THRESHOLD)
    out = [compare(f"{k} (moved)", np.asarray(after[k], float), np.asarray(before[k], float), ctx.tol("invariance", k))
           for k in (SAMPLE_MIN_ADE, SAMPLE_MIN_FDE, SAMPLE_BRIER_MIN_FDE) if k in before]
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    out.append(best_mode_comparison(ctx, "best_mode (moved)", after[BEST_MODE], before[BEST_MODE], fdes, kind="invariance"))
    tol = ctx.tol("invariance", SAMPLE_MIN_FDE)
    margin = tol.atol + tol.rtol * THRESHOLD
    min_fde = np.asarray(before[SAMPLE_MIN_FDE], float)
    near = np.abs(min_fde - THRESHOLD) <= margin  # on or near the threshold, rotation may move it across
    out.append(compare_exact("miss (moved)", np.where(near, before[SAMPLE_MISS], after[SAMPLE_MISS]), before[SAMPLE_MISS],
                             "the same misses (FDEs within rounding of 2.0 m excused)"))
    return out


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


@register("metrics.miss_threshold", "a miss is minFDE > t strictly, t drawn: exactly t is a hit, t + 2^-18 m a miss",
          strategy=lambda ctx: st.tuples(prediction_specs(near_threshold=True, thresholds=MISS_THRESHOLDS),
                                         st.booleans(), st.just(6)),
          requires=("metrics",), uses_model=False,
          examples=lambda ctx: [(e, True, 6) for e in hand_worked_threshold()])
def miss_threshold(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = inputs(ctx, spec)
    p = x["probabilities"] if with_p else None
    t = threshold_of(spec)
    got = ctx.call("metrics", x["trajectories"], x["future"], p, k=k, miss_threshold=t)
    want = brute_force.metrics(x["trajectories"], x["future"], p, k=k, miss_threshold=t)
    return [miss_comparison(ctx, SAMPLE_MISS, got[SAMPLE_MISS], want[SAMPLE_MISS], want[SAMPLE_MIN_FDE], threshold=t),
            compare(SAMPLE_MIN_FDE, np.asarray(got[SAMPLE_MIN_FDE], float), want[SAMPLE_MIN_FDE], ctx.tol("brute_force", SAMPLE_MIN_FDE)),
            compare(MISS_RATE, float(got[MISS_RATE]), want[MISS_RATE], ctx.tol("brute_force", MISS_RATE))]


@register("metrics.ties", "exact ties in FDE and in probability go to the first mode (stable ranking)",
          strategy=lambda ctx: _metrics_strategy(min_modes=2, ties=("fde", "duplicate", "probability", "all", "cut",
                                                                 "cut")),
          requires=("metrics",), uses_model=False, examples=lambda ctx: constructed_cases()[:4])
def ties(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    return _metric_comparisons(ctx, inputs(ctx, spec), with_p, k, threshold=threshold_of(spec))


def mode_count_cases() -> list[tuple]:
    """Run every time: every K of the domain, with fewer, as many and more modes than K by turns,
    at every miss threshold, with and without probabilities, scales and ties varied."""
    from mmtp.spec.domains import KS, MISS_THRESHOLDS, PREDICTION_SCALES, TIES

    out = []
    for i, k in enumerate(KS):
        m = max(1, k + (i % 3) - 1)  # K - 1, K, K + 1
        spec = PredictionSpec(batch_size=2, num_modes=m, steps=3, scale=PREDICTION_SCALES[i % len(PREDICTION_SCALES)],
                              ties=TIES[i % len(TIES)], near_threshold=i % 2 == 0, seed=60 + i, k=k,
                              miss_threshold=MISS_THRESHOLDS[i % len(MISS_THRESHOLDS)], confidences="unnormalised")
        out.append((spec, i % 4 != 3, k))
    return out


@register("metrics.mode_count", "fewer, as many or more modes than K: the first K (by probability) are scored",
          strategy=lambda ctx: _metrics_strategy(ks=range(1, 9), min_modes=1, max_modes=12),
          requires=("metrics",), uses_model=False, examples=lambda ctx: mode_count_cases())
def mode_count(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = inputs(ctx, spec)
    m = spec.num_modes
    relation = "M < K" if m < k else ("M = K" if m == k else "M > K")
    return _metric_comparisons(ctx, x, with_p, k, suffix=f" ({relation})", threshold=threshold_of(spec))


def _as_the_reader_hands_them(x: dict, with_p: bool) -> dict:
    """The modes re-sorted as av2's submission reader does (by probability, highest first), so
    that an exact FDE tie goes to the more probable mode, as on the leaderboard."""
    if not with_p:
        return x
    order = brute_force.reader_order(x["probabilities"])  # [B, M]
    rows = np.arange(order.shape[0])[:, None]
    return {**x, "trajectories": x["trajectories"][rows, order], "probabilities": x["probabilities"][rows, order]}


def hand_worked_argoverse2() -> list[tuple]:
    """Modes 0 and 2 tie exactly in FDE with different paths; mode 2 is the more probable, so the
    reader hands it first and it wins (minADE and brier from mode 2), where submitted order would pick 0."""
    future = np.zeros((1, 2, 2))
    future[0, :, 0] = [1.0, 2.0]
    y = np.zeros((1, 3, 2, 2))
    y[0, 0] = [[0.0, 1.0], [2.0, 1.0]]  # FDE 1, ADE 1
    y[0, 1] = [[1.0, 0.0], [5.0, 0.0]]  # FDE 3
    y[0, 2] = [[1.0, 0.0], [2.0, -1.0]]  # FDE 1, ADE 0.5
    p = np.array([[0.2, 0.1, 0.6]])  # in [0, 1], not summing to one
    data = {"trajectories": y, "scores": np.log(p), "future": future, "probabilities": p}
    return [(Example("exact FDE tie, the later mode more probable (AV2 reader order)", data), True, 6),
            (Example("the same without probabilities: submitted order", data), False, 6)]


@register("metrics.argoverse2",
          "Argoverse 2: every mode scored in the order av2's reader hands them (by probability), "
          "probabilities normalised over all, equal to the brute force; ties and thresholds drawn",
          strategy=lambda ctx: _metrics_strategy(ks=(6,), max_modes=6, ties=("none", "fde", "duplicate", "probability",
                                                                             "all"),
                                                 confidences=("softmax", "unnormalised", "zeros")),
          requires=("metrics_argoverse2",), uses_model=False, examples=lambda ctx: hand_worked_argoverse2(), budget=0.5)
def argoverse2(ctx: Context, example) -> list[Comparison]:
    spec, with_p, k = example
    x = _as_the_reader_hands_them(inputs(ctx, spec), with_p)
    return _metric_comparisons(ctx, x, with_p, k, threshold=threshold_of(spec), convention="argoverse2",
                               suffix=" (argoverse2)")


__all__ = ["THRESHOLD", "miss_comparison"]
