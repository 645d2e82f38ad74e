"""determinism: inference is a function of its inputs.

    forward           the same batch twice gives bit-identical outputs (dropout is off in
                      inference mode; nothing is left over from the previous call)
    inputs_unchanged  forward does not modify the arrays it is given (an implementation that
                      zeroes padded slots in place would corrupt its caller's batch)
"""

from __future__ import annotations

import numpy as np

from ..compare import Comparison, condition
from ..strategies import batch_specs
from ._common import compare_outputs
from .base import Context, register


@register("determinism.forward", "the same inputs give bit-identical outputs twice in inference mode",
          strategy=lambda ctx: batch_specs(ctx.config), budget=0.5)
def forward_twice(ctx: Context, spec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    first = ctx.forward(batch)
    ctx.forward(spec.replace(seed=(spec.seed + 1) % 2**32).build(ctx.config))  # something else in between
    second = ctx.forward(batch)
    return compare_outputs(ctx, "exact", second, first, batch, suffix=" (second run)")


@register("determinism.inputs_unchanged", "forward leaves the arrays it is given unchanged",
          strategy=lambda ctx: batch_specs(ctx.config, min_neighbours=1, min_lanes=1), budget=0.5)
def inputs_unchanged(ctx: Context, spec) -> list[Comparison]:
    batch = spec.build(ctx.config)
    batch["agents"][~batch["agents_mask"]] = np.nan  # padded slots with something to "clean"
    batch["lanes"][~batch["lanes_mask"]] = np.inf
    before = {k: v.copy() for k, v in batch.items()}
    ctx.use_weights(0)
    ctx.adapter.forward(batch)  # the caller's own arrays, not a copy
    out = []
    for key, value in before.items():
        same = np.array_equal(batch[key], value, equal_nan=value.dtype.kind == "f")
        out.append(condition(f"batch[{key!r}] unchanged", np.array([same]), "modified by forward",
                             reason="inputs are read-only"))
    return out
