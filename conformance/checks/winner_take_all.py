"""winner_take_all: winner takes all, and the soft targets are labels (where gradients are supported).

    winner_take_all.loss_gradients
        d L_traj / d Y equals its closed form on the best mode j* (SmoothL1'(Y_j* - Y_gt) / (2 T B))
        and is exactly 0 on every other mode; d L_traj / d scores is exactly 0
    winner_take_all.soft_targets_no_gradient
        p_gt = softmax(-FDE) carries no gradient: d L_score / d Y is exactly 0;
        d L_score / d s = (softmax(s) - p_gt) / B; and the total d L / d Y = alpha d L_traj / d Y
    winner_take_all.model_gradients
        through the model (inference mode): d L_traj w.r.t. each non-best mode's map head output
        (map_heads) and decoder input is exactly 0, and nonzero for the best mode;
        d L_score / d trajectories is exactly 0

Near ties between the two smallest FDEs (not equal, closer than the tolerance) make the
best mode a matter of rounding; such examples are discarded (hypothesis `assume`). Through
the model, exact ties are discarded too: with no lane present every mode's feature is the
same and the modes tie, and the gradient pass may round them apart differently.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume

from mmtp.spec.schema import LOSS, SAMPLE_MIN_FDE, SCORE_LOSS, TRAJECTORY_LOSS

from .. import brute_force
from ..compare import Comparison, compare, condition
from ..strategies import ALPHAS, BETAS, LOGIT_SCALES, batch_specs, prediction_specs, record
from ._predictions import inputs, number
from .base import Context, register

ALPHA, BETA = 0.5, 1.0


def _no_near_tie(ctx: Context, fdes: np.ndarray, allow_exact: bool = True) -> None:
    """Discard the example if two smallest FDEs are closer than the tolerance (exact ties
    allowed only where they are planted in the inputs, not where a model produced them)."""
    if fdes.shape[1] < 2:
        return
    tol = ctx.tol("brute_force", SAMPLE_MIN_FDE)
    s = np.sort(fdes, axis=1)
    gap = s[:, 1] - s[:, 0]
    near = ((gap > 0) | (not allow_exact)) & (gap <= tol.atol + tol.rtol * s[:, 0])
    assume(not np.any(near))


def _best_mask(fdes: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """True on the best mode's entries (first smallest FDE), broadcast to `shape` (B, M, ...)."""
    best = np.zeros(fdes.shape, dtype=bool)
    best[np.arange(fdes.shape[0]), np.argmin(fdes, axis=1)] = True  # NumPy's argmin: the first on ties
    return np.broadcast_to(best.reshape(best.shape + (1,) * (len(shape) - 2)), shape)


def _prepared(ctx: Context, spec):
    x = inputs(ctx, spec)  # in the drawn dtype and layout
    fdes = brute_force.all_fdes(x["trajectories"], x["future"])
    _no_near_tie(ctx, fdes)
    # drawn: several wrong formulations coincide at 0.5 and 1
    alpha, beta = number(spec, "alpha", ALPHA), number(spec, "beta", BETA)
    record("loss.alpha", float(alpha))
    record("loss.beta", float(beta))
    got = ctx.call("loss_gradients", x["trajectories"], x["scores"], x["future"], alpha=alpha, beta=beta)
    want = brute_force.loss_gradients(x["trajectories"], x["scores"], x["future"], alpha=alpha, beta=beta)
    return x, fdes, got, want


def _grad(got: dict, term: str, wrt: str) -> np.ndarray:
    return np.asarray(got[term][wrt], dtype=np.float64)


@register("winner_take_all.loss_gradients",
          "only the best mode receives gradient from the trajectory loss, and the right one",
          strategy=lambda ctx: prediction_specs(ties=("none", "fde", "duplicate"), alphas=ALPHAS, betas=BETAS),
          requires=("loss_gradients",),
          uses_model=False)
def loss_gradients(ctx: Context, spec) -> list[Comparison]:
    x, fdes, got, want = _prepared(ctx, spec)
    g = _grad(got, TRAJECTORY_LOSS, "trajectories")
    best = _best_mask(fdes, g.shape)
    exact = ctx.tol("exact", "gradient")
    return [
        compare("d trajectory_loss / d trajectories [best mode]", g, want[TRAJECTORY_LOSS]["trajectories"],
                ctx.tol("brute_force", "d trajectory_loss / d trajectories"), where=best),
        compare("d trajectory_loss / d trajectories [other modes]", g, np.zeros_like(g), exact, where=~best),
        compare("d trajectory_loss / d scores", _grad(got, TRAJECTORY_LOSS, "scores"),
                np.zeros_like(x["scores"]), exact),
    ]


@register("winner_take_all.soft_targets_no_gradient",
          "the soft targets softmax(-FDE) are labels: the score loss sends no gradient to the trajectories",
          strategy=lambda ctx: prediction_specs(ties=("none", "fde", "duplicate", "probability"), alphas=ALPHAS,
                                                betas=BETAS, logit_scales=LOGIT_SCALES),
          requires=("loss_gradients",), uses_model=False)
def soft_targets(ctx: Context, spec) -> list[Comparison]:
    x, fdes, got, want = _prepared(ctx, spec)
    exact = ctx.tol("exact", "gradient")
    return [
        compare("d score_loss / d trajectories", _grad(got, SCORE_LOSS, "trajectories"),
                np.zeros_like(x["trajectories"]), exact),
        compare("d score_loss / d scores", _grad(got, SCORE_LOSS, "scores"), want[SCORE_LOSS]["scores"],
                ctx.tol("brute_force", "d score_loss / d scores")),
        compare("d loss / d trajectories", _grad(got, LOSS, "trajectories"), want[LOSS]["trajectories"],
                ctx.tol("brute_force", "d loss / d trajectories")),
        compare("d loss / d scores", _grad(got, LOSS, "scores"), want[LOSS]["scores"],
                ctx.tol("brute_force", "d loss / d scores")),
    ]


@register("winner_take_all.model_gradients",
          "through the model, the trajectory loss reaches only the best mode's head output and decoder input",
          strategy=lambda ctx: batch_specs(ctx.config, scales=("realistic", "realistic", "tiny")),
          requires=("forward", "model_gradients"), budget=0.5)
def model_gradients(ctx: Context, spec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    batch["future"] = ctx.cast(batch["future"])
    out = ctx.forward(batch)
    y = np.asarray(out["trajectories"], dtype=np.float64)
    fdes = brute_force.all_fdes(y, batch["future"])
    # the model's own ties (all modes equal with no lane to attend to) may round differently
    # in the gradient-enabled pass than in `forward`: only clear winners are checked here
    _no_near_tie(ctx, fdes, allow_exact=False)
    ctx.use_weights(0)
    got = ctx.call("model_gradients", {k: np.array(v, copy=True) for k, v in batch.items()}, alpha=ALPHA, beta=BETA)
    exact = ctx.tol("exact", "gradient")
    absent = [(term, wrt) for term, wrt in ((TRAJECTORY_LOSS, "map_heads"), (TRAJECTORY_LOSS, "decoder_input"),
                                            (TRAJECTORY_LOSS, "trajectories"), (SCORE_LOSS, "trajectories"))
              if wrt not in got[term]]
    result = [condition(f"d {term} / d {wrt}", np.array([False]), "not returned") for term, wrt in absent]
    if absent:  # the protocol asks for every one of them: a comparison left out is a failure, not a pass
        return result
    for wrt in ("map_heads", "decoder_input"):
        g = _grad(got, TRAJECTORY_LOSS, wrt)  # [B, M, E] / [B, M, 3E]
        best = _best_mask(fdes, g.shape)
        result.append(compare(f"d trajectory_loss / d {wrt} [other modes]", g, np.zeros_like(g), exact, where=~best))
        norm = np.sqrt(np.sum(np.where(best, g, 0.0) ** 2, axis=(1, 2)))
        result.append(condition(f"d trajectory_loss / d {wrt} [best mode] is nonzero", norm > 0,
                                "the best mode gets no gradient", reason="the winner takes the gradient"))
    g = _grad(got, SCORE_LOSS, "trajectories")
    result.append(compare("d score_loss / d trajectories (model)", g, np.zeros_like(g), exact))
    want = brute_force.loss_gradients(y, out["scores"], batch["future"], alpha=ALPHA, beta=BETA)
    result.append(compare("d trajectory_loss / d trajectories (model)", _grad(got, TRAJECTORY_LOSS, "trajectories"),
                          want[TRAJECTORY_LOSS]["trajectories"],
                          ctx.tol("brute_force", "d trajectory_loss / d trajectories")))
    return result
