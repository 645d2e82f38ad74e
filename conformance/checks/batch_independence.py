"""batch_independence: a sample's outputs depend on that sample only.

    independence   the samples of a batch, run again among different other samples
                   (another draw, possibly another coordinate scale, at shuffled positions,
                   in a larger batch), give the same outputs
    size           each sample run alone (B = 1), and the batch run twice over (2B), give
                   the outputs it gives in its batch

float32 samples are not drawn at the "far" scale (see `_common.FLOAT32_SCALES`); the
other samples they are mixed with may be.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ..compare import Comparison
from ._common import compare_outputs, compared_keys, concat_batches, specs_for, take_samples
from .base import Context, register


def _without_future(batch: dict) -> dict:
    return {k: v for k, v in batch.items() if k != "future"}


@register("batch_independence.independence", "a sample's outputs do not depend on the other samples in its batch",
          strategy=lambda ctx: st.tuples(specs_for(ctx),
                                         st.integers(1, 4), st.sampled_from(("realistic", "far", "zero", "tiny")),  # the others may be far
                                         st.integers(0, 2**32 - 1)))
def independence(ctx: Context, example) -> list[Comparison]:
    spec, others, other_scale, seed = example
    rng = np.random.default_rng(seed)
    batch = _without_future(spec.build(ctx.config))
    other = _without_future(spec.replace(batch_size=others, scale=other_scale, seed=seed).build(ctx.config))
    b = spec.batch_size
    mixed = concat_batches([batch, other])
    order = rng.permutation(b + others)  # mixed[order] places sample i of `batch` at position where(order == i)
    shuffled = take_samples(mixed, order)
    position = np.argsort(order)[:b]  # where each of the batch's samples ended up
    expected = ctx.forward(batch)
    out = ctx.forward(shuffled)
    actual = take_samples(out, position)
    return compare_outputs(ctx, "self", actual, expected, batch, keys=compared_keys(ctx, out),
                           suffix=" (among other samples)")


@register("batch_independence.size", "a sample's outputs do not depend on the batch size (alone, in its batch, in a batch twice as large)",
          strategy=lambda ctx: specs_for(ctx, min_batch_size=2))
def size(ctx: Context, spec) -> list[Comparison]:
    batch = _without_future(spec.build(ctx.config))
    full = ctx.forward(batch)
    alone = [ctx.forward(take_samples(batch, [i])) for i in range(spec.batch_size)]
    alone = {k: np.concatenate([a[k] for a in alone], axis=0) for k in alone[0]}
    doubled = ctx.forward(concat_batches([batch, batch]))
    keys = compared_keys(ctx, full)
    result = compare_outputs(ctx, "self", alone, full, batch, keys=keys, suffix=" (alone, B = 1)")
    result += compare_outputs(ctx, "self", take_samples(doubled, list(range(spec.batch_size, 2 * spec.batch_size))),
                              full, batch, keys=keys, suffix=" (in a batch of 2B)")
    return result
