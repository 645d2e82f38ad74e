"""interface: every declared output is there, with the right shape, a float dtype and finite values.

Checked first for any input the strategies make, including the edge cases: a target alone
(N = 1), no lanes (L = 0), every lane padded, every neighbour padded.
"""

from __future__ import annotations

import numpy as np

from ..compare import Comparison, condition
from ..strategies import BatchSpec, batch_specs
from ._common import compared_keys
from .base import Context, register


def expected_shapes(ctx: Context, batch: dict) -> dict[str, tuple[int, ...]]:
    c = ctx.config
    b, n = np.shape(batch["agents"])[:2]
    _, l, w = np.shape(batch["lanes"])[:3]
    m, e = c.num_modes, c.embed_dim
    return {
        "trajectories": (b, m, c.future_steps, 2), "probabilities": (b, m), "scores": (b, m),
        "agent_attention": (b, c.num_heads, n), "map_attention": (b, m, l, w),
        "agent_features": (b, n, e), "waypoint_features": (b, l, w, e), "interaction": (b, e),
        "map_heads": (b, m, e), "mode_features": (b, m, e), "decoder_input": (b, m, 3 * e),
    }


def edge_specs(ctx: Context) -> list[BatchSpec]:
    """Hand-picked edge cases: target alone and no lanes; all lanes padded; all neighbours padded;
    as many samples as modes (B = K: an axis found by its size is then the wrong one)."""
    w = ctx.config.waypoints_per_lane
    base = BatchSpec(batch_size=2, agent_slots=1, lane_slots=0, waypoints=w, agent_padding=0.0, lane_padding=0.0,
                     scale="realistic", partial_histories=False, seed=0)
    return [base, base.replace(agent_slots=4, lane_slots=3, lane_padding=1.0, seed=1),
            base.replace(agent_slots=5, lane_slots=6, agent_padding=1.0, seed=2),
            base.replace(batch_size=1, agent_slots=11, lane_slots=40, scale="zero", seed=3),
            base.replace(batch_size=ctx.config.num_modes, agent_slots=3, lane_slots=2, seed=4)]


def _shape(name: str, a: np.ndarray, want: tuple[int, ...]) -> Comparison:
    return condition(f"{name} shape", np.array([tuple(a.shape) == tuple(want)]),
                     f"shape {tuple(a.shape)}, expected {tuple(want)}", reason="(B, ...) as documented")


@register("interface.outputs", "forward returns every declared output, shaped as documented, float, finite",
          strategy=lambda ctx: batch_specs(ctx.config), examples=edge_specs, budget=0.5)
def outputs(ctx: Context, spec: BatchSpec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    out = ctx.forward(batch)
    shapes = expected_shapes(ctx, batch)
    result = []
    for key in compared_keys(ctx, out):
        if key not in out:
            result.append(condition(f"{key} shape", np.array([False]), "not returned"))
            continue
        a = np.asarray(out[key])
        result.append(_shape(key, a, shapes[key]))
        result.append(condition(f"{key} dtype", np.array([a.dtype.kind == "f"]), f"dtype {a.dtype}",
                                reason="a float array"))
        if a.dtype.kind == "f":
            result.append(condition(f"{key} finite", np.isfinite(a), reason="no NaN or inf for valid inputs"))
    return result
