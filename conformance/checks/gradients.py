"""gradients: the loss's gradient w.r.t. every weight, through the whole model, is the reference's.

    gradients.parameters   for each group of weights (the agent encoder's convolution and LSTM,
                           the map encoder, the two attention blocks, the two decoders), the
                           directional derivative sum_w dL/dw v_w of every loss term along a random
                           unit direction v equals the central difference of the float64
                           reference, (L(w + h v) - L(w - h v)) / 2h with h = 1e-5, the soft
                           targets held fixed (they are labels): the ELU's,
                           the sigmoid's and tanh's (LSTM), the layer norms' and the softmaxes'
                           derivatives are all in it

The reference has no autograd; its finite differences are the second oracle (the torch
float64 model is the first implementation checked against it). Examples whose best mode is
a near tie (two FDEs within 1e-3 relative) are discarded: the winner-take-all loss is not
differentiable where the winner changes.
"""

from __future__ import annotations

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from mmtp.reference import forward as reference_forward
from mmtp.reference import loss as reference_loss
from mmtp.spec.schema import LOSS, LOSS_TERM_KEYS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS

from .. import brute_force
from ..compare import Comparison, compare
from ..strategies import ALPHAS, BETAS, batch_specs
from .base import Context, register

GROUPS = ("agent_encoder", "map_encoder", "agent_agent", "agent_map", "trajectory_decoder", "score_decoder")
TERMS = LOSS_TERM_KEYS
STEP = 1e-5


def _terms(ctx: Context, weights: dict, batch: dict, alpha: float, beta: float, soft_targets) -> dict[str, float]:
    """The loss terms at `weights`, the soft targets held at `soft_targets` (they are labels:
    L_score = mean_b -sum_m p_gt,m log softmax(s)_m with p_gt not a function of the weights)."""
    out = reference_forward(weights, batch, ctx.config)
    parts = reference_loss(out["trajectories"], out["scores"], batch["future"], alpha=alpha, beta=beta)
    s = out["scores"]
    top = s.max(axis=1, keepdims=True)
    log_p = s - top - np.log(np.exp(s - top).sum(axis=1, keepdims=True))  # [B, M]
    score_loss = float(np.mean(-np.sum(soft_targets * log_p, axis=1)))
    trajectory_loss = float(parts[TRAJECTORY_LOSS])
    return {LOSS: score_loss + alpha * trajectory_loss, SCORE_LOSS: score_loss, TRAJECTORY_LOSS: trajectory_loss}


@register("gradients.parameters",
          "d loss / d every weight through the model equals the float64 reference's central differences",
          strategy=lambda ctx: st.tuples(batch_specs(ctx.config, max_batch_size=2, max_neighbours=5, max_lanes=12,
                                                     scales=("realistic", "tiny")),
                                         st.sampled_from(ALPHAS), st.sampled_from(BETAS), st.integers(0, 2**32 - 1)),
          requires=("forward", "parameter_gradients"), budget=0.1)
def parameters(ctx: Context, example) -> list[Comparison]:
    spec, alpha, beta, seed = example
    batch = spec.build(ctx.config)
    weights = ctx.use_weights(0)
    out = reference_forward(weights, batch, ctx.config)
    soft = reference_loss(out["trajectories"], out["scores"], batch["future"], alpha=alpha, beta=beta)[SOFT_TARGETS]
    fdes = np.sort(brute_force.all_fdes(out["trajectories"], batch["future"]), axis=1)
    assume(fdes.shape[1] < 2 or np.all(fdes[:, 1] - fdes[:, 0] > 1e-3 * (1.0 + fdes[:, 0])))
    got = ctx.call("parameter_gradients", {k: np.array(v, copy=True) for k, v in batch.items()}, alpha=alpha, beta=beta)
    rng = np.random.default_rng(seed)
    comparisons = []
    for group in GROUPS:
        names = [n for n in weights if n.startswith(group + ".")]
        direction = {n: rng.normal(0.0, 1.0, weights[n].shape) for n in names}
        norm = np.sqrt(sum(float(np.sum(v * v)) for v in direction.values()))
        direction = {n: v / norm for n, v in direction.items()}
        plus = _terms(ctx, {**weights, **{n: weights[n] + STEP * direction[n] for n in names}}, batch, alpha, beta, soft)
        minus = _terms(ctx, {**weights, **{n: weights[n] - STEP * direction[n] for n in names}}, batch, alpha, beta,
                       soft)
        for term in TERMS:
            actual = sum(float(np.sum(np.asarray(got[term][n], dtype=np.float64) * direction[n])) for n in names)
            expected = (plus[term] - minus[term]) / (2 * STEP)
            comparisons.append(compare(f"d {term} / d {group}.* along v", np.array([actual]), np.array([expected]),
                                       ctx.tol("finite_difference", term)))
    return comparisons
