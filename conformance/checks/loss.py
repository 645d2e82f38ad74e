"""loss: against its brute-force definition (`mmtp.conformance.brute_force.loss`), and its properties.

Inputs are predictions and ground truths (`strategies.PredictionSpec`), rounded to the
adapter's precision first, so that the brute force (float64 loops) sees the same numbers.
Ties are planted exactly (same final point, identical modes, equal probabilities): on an
exact tie the first mode in order wins. A best-mode index that differs from the brute
force's only where two modes' FDEs differ by less than the tolerance but are not equal (a
near tie that rounding may break either way) is not counted against the implementation.

    loss.brute_force        every term, the best mode, the soft targets and the FDEs, at drawn
                            alpha (0 to 2.5), beta (0.01 to 30) and logit spreads up to 1000
    loss.properties         L_traj >= 0; L_score >= H(p_gt) (Gibbs); all terms invariant to a
                            common translation; best mode, FDEs, soft targets and L_score
                            invariant to a common rotation (L_traj is not: smooth-L1 acts per
                            coordinate)
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from mmtp.spec.schema import (BEST_MODE, FINAL_DISPLACEMENT_ERRORS, LOSS, LOSS_KEYS, SCORE_LOSS, SOFT_TARGETS,
                             TRAJECTORY_LOSS)

from .. import brute_force
from ..compare import Comparison, compare
from ..strategies import ALPHAS, BETAS, LOGIT_SCALES, PredictionSpec, prediction_specs
from ..strategies import record
from ._predictions import best_mode_comparison, hand_worked_losses, inputs, number, rotate, unique_best
from .base import Context, register



def _loss_comparisons(ctx: Context, x: dict, alpha: float = 0.5, beta: float = 1.0) -> list[Comparison]:
    record("loss.alpha", float(alpha))
    record("loss.beta", float(beta))
    got = ctx.call("loss", x["trajectories"], x["scores"], x["future"], alpha=alpha, beta=beta)
    want = brute_force.loss(x["trajectories"], x["scores"], x["future"], alpha=alpha, beta=beta)
    out = [compare(k, np.asarray(got[k], float), want[k], ctx.tol("brute_force", k))
           for k in LOSS_KEYS if k != BEST_MODE]
    out.append(best_mode_comparison(ctx, BEST_MODE, got[BEST_MODE], want[BEST_MODE],
                                    want[FINAL_DISPLACEMENT_ERRORS]))
    return out


def _extreme_cases() -> list[PredictionSpec]:
    """Constructed, run every time: logit spreads of 100 and 1000 (finite, and equal to the
    brute force); beta far from 1 both ways; alpha 0, 2.5 and 10; kilometre-scale FDEs; every
    prediction dtype and layout, both orders of modes and samples, NumPy scalars as arguments."""
    base = PredictionSpec(batch_size=3, num_modes=6, steps=5, scale="realistic", ties="none", near_threshold=False,
                          seed=21)
    return [base.replace(logit_scale=1000.0), base.replace(logit_scale=100.0, beta=0.01, seed=22),
            base.replace(beta=30.0, alpha=0.0, seed=23), base.replace(alpha=2.5, beta=0.1, seed=24),
            # kilometre-scale soft targets: every FDE past 745 m, where exp(-FDE) underflows without a max-shift
            base.replace(scale="kilometres", alpha=10.0, seed=25, dtype="float32", layout="F"),
            base.replace(scale="kilometres", ties="fde", seed=26, dtype="float16", layout="reversed",
                         number_type="numpy", mode_order="reversed", sample_order="reversed"),
            base.replace(ties="duplicate", seed=27, dtype="int32", layout="strided", beta=3.0, alpha=0.3,
                         mode_order="by_probability"),
            base.replace(scale="tiny", seed=28, dtype="int64", layout="readonly", beta=0.5, number_type="numpy"),
            base.replace(scale="far", ties="all", seed=29, alpha=1.0)]


@register("loss.brute_force", "loss terms, best mode, soft targets and FDEs equal their brute-force definitions "
          "(alpha, beta and the logits' spread drawn)",
          strategy=lambda ctx: prediction_specs(logit_scales=LOGIT_SCALES, alphas=ALPHAS, betas=BETAS),
          requires=("loss",), examples=lambda ctx: hand_worked_losses() + _extreme_cases(), uses_model=False)
def loss_brute_force(ctx: Context, spec) -> list[Comparison]:
    return _loss_comparisons(ctx, inputs(ctx, spec), number(spec, "alpha", 0.5), number(spec, "beta", 1.0))


@register("loss.properties",
          "L_traj >= 0, L_score >= H(p_gt), translation invariance, rotation invariance of the best mode and L_score",
          strategy=lambda ctx: st.tuples(prediction_specs(scales=("realistic", "tiny"), near_threshold=False),
                                         st.floats(-math.pi, math.pi), st.integers(0, 2**32 - 1)),
          requires=("loss",), uses_model=False)
def loss_properties(ctx: Context, example) -> list[Comparison]:
    spec, angle, seed = example
    x = inputs(ctx, spec)
    assume(unique_best(x["trajectories"], x["future"]))
    shift = np.random.default_rng(seed).uniform(-100.0, 100.0, 2)
    got = ctx.call("loss", x["trajectories"], x["scores"], x["future"])
    p_gt = brute_force.loss(x["trajectories"], x["scores"], x["future"])[SOFT_TARGETS]
    entropy = -np.sum(np.where(p_gt > 0, p_gt * np.log(np.where(p_gt > 0, p_gt, 1.0)), 0.0), axis=1).mean()
    score_tol = ctx.tol("brute_force", SCORE_LOSS)
    out = [
        compare("trajectory_loss >= 0", min(float(got[TRAJECTORY_LOSS]), 0.0), 0.0, ctx.tol("exact", LOSS)),
        compare("H(p_gt) - score_loss <= 0", max(entropy - float(got[SCORE_LOSS]), 0.0), 0.0, score_tol),
    ]
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    for label, transform in (("translated", lambda a: a + shift), ("rotated", lambda a: rotate(a, angle, shift))):
        y2, g2 = ctx.cast(transform(x["trajectories"])), ctx.cast(transform(x["future"]))
        moved = ctx.call("loss", y2, x["scores"], g2)
        keys = tuple(k for k in LOSS_KEYS if k != BEST_MODE) if label == "translated" else (
            SCORE_LOSS, SOFT_TARGETS, FINAL_DISPLACEMENT_ERRORS)
        for k in keys:
            out.append(compare(f"{k} ({label})", np.asarray(moved[k], float), np.asarray(got[k], float),
                               ctx.tol("invariance", k)))
        out.append(best_mode_comparison(ctx, f"best_mode ({label})", moved[BEST_MODE], got[BEST_MODE], fdes,
                                        kind="invariance"))
    return out


__all__: list[str] = []
