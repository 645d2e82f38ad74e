"""normalisation: the distributions the model outputs are distributions.

    probabilities    p >= 0, sum over modes = 1, p = softmax(scores)
    agent_attention  weights >= 0; per head, sum over the present agents = 1; 0 on padded agents
    map_attention    weights >= 0; per mode, sum over the waypoints of present lanes = 1;
                     0 on padded lanes; with no present lane at all (L = 0 or all padded) every
                     weight is 0 and nothing is NaN (the reference's convention: a query with
                     no keys attends to nothing)
"""

from __future__ import annotations

import numpy as np

from mmtp.reference.layers import softmax

from ..compare import Comparison, compare
from ..strategies import BatchSpec, batch_specs
from .base import Context, register
from .interface import edge_specs


def _non_negative(ctx: Context, name: str, a: np.ndarray) -> Comparison:
    return compare(f"{name} >= 0", np.minimum(a, 0.0), np.zeros_like(a), ctx.tol("exact", name))


@register("normalisation.probabilities", "probabilities are >= 0, sum to one over the modes, and are softmax(scores)",
          strategy=lambda ctx: batch_specs(ctx.config), examples=edge_specs, budget=0.5)
def probabilities(ctx: Context, spec: BatchSpec) -> list[Comparison]:
    out = ctx.forward(spec.build(ctx.config))
    p, s = np.asarray(out["probabilities"], float), np.asarray(out["scores"], float)
    return [
        _non_negative(ctx, "probabilities", p),
        compare("sum over modes of probabilities", p.sum(axis=-1), np.ones(p.shape[0]), ctx.tol("self", "probabilities")),
        compare("probabilities vs softmax(scores)", p, softmax(s, axis=-1), ctx.tol("self", "probabilities")),
    ]


@register("normalisation.agent_attention",
          "agent attention is >= 0, sums to one over the present agents, and is 0 on padded agents",
          strategy=lambda ctx: batch_specs(ctx.config), examples=edge_specs, requires=("forward", "attention"),
          budget=0.5)
def agent_attention(ctx: Context, spec: BatchSpec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    a = np.asarray(ctx.forward(batch)["agent_attention"], float)  # [B, H, N]
    present = np.broadcast_to(batch["agents_mask"][:, None, :], a.shape)
    return [
        _non_negative(ctx, "agent_attention", a),
        compare("sum over present agents of agent_attention", np.where(present, a, 0).sum(-1),
                np.ones(a.shape[:2]), ctx.tol("self", "agent_attention")),
        compare("agent_attention on padded agents", np.where(present, 0, a), np.zeros_like(a),
                ctx.tol("padding", "agent_attention")),
    ]


@register("normalisation.map_attention",
          "map attention is >= 0, sums to one per mode over present lanes' waypoints (0 if none), 0 on padded lanes",
          strategy=lambda ctx: batch_specs(ctx.config), examples=edge_specs, requires=("forward", "attention"),
          budget=0.5)
def map_attention(ctx: Context, spec: BatchSpec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    a = np.asarray(ctx.forward(batch)["map_attention"], float)  # [B, M, L, W]
    present = np.broadcast_to(batch["lanes_mask"][:, None, :, None], a.shape)
    any_lane = batch["lanes_mask"].any(axis=1)  # [B]
    want = np.broadcast_to(any_lane[:, None].astype(float), a.shape[:2])
    return [
        _non_negative(ctx, "map_attention", a),
        compare("sum over present waypoints of map_attention (0 with no lane)",
                np.where(present, a, 0).sum(axis=(-1, -2)), want, ctx.tol("self", "map_attention")),
        compare("map_attention on padded lanes", np.where(present, 0, a), np.zeros_like(a),
                ctx.tol("padding", "map_attention")),
    ]
