"""equivalence: weight for weight, the implementation computes what the reference computes.

Both run on the same canonical weights (`mmtp.spec.init_weights`, seeds 0-2, and seed 3
pushed large: `base.SCALED_WEIGHTS`) and the same batch, its shapes varied (W independent of
the configuration, slot counts past the paper's, B equal to K, N, L or W, frames not centred
on the target; the rare ones are always run as explicit examples: `constructed_batch_specs`); the reference runs in float64. Outputs, attention weights and the named
intermediates it returns are compared by name (intermediates of padded slots are not part
of the contract and are left out). float64 proves the equivalence; float32 is checked
against the same float64 oracle with its own tolerances.

float32 sees realistic, tiny and zero coordinates only (see `_common.FLOAT32_SCALES`: at
the "far" scale float32's rounding of the map attention's logits reweights near-tied
waypoints, the problem's conditioning, not the port's); float64 sees all scales.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from mmtp.spec import INTERMEDIATE_KEYS

from ..compare import Comparison, condition
from ..strategies import BatchSpec
from ._common import ATTENTION, PREDICTIONS, compare_outputs, constructed_examples, specs_for
from .base import Context, register


def strategy(ctx: Context):
    return st.tuples(specs_for(ctx), st.sampled_from(ctx.weight_seeds))


def _run(ctx: Context, example, keys_of) -> list[Comparison]:
    spec, weights_seed = example
    batch = spec.build(ctx.config)
    actual = ctx.forward(batch, weights_seed)
    expected = ctx.reference(batch, weights_seed)
    return compare_outputs(ctx, "reference", actual, expected, batch, keys=keys_of(actual))


@register("equivalence.outputs", "trajectories, probabilities and scores equal the reference's on the same weights",
          strategy=strategy, examples=constructed_examples, budget=0.85)
def outputs(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    return _run(ctx, example, lambda out: list(PREDICTIONS))


@register("equivalence.attention", "agent and map attention weights equal the reference's",
          strategy=strategy, requires=("forward", "attention"), examples=constructed_examples, budget=0.85)
def attention(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    return _run(ctx, example, lambda out: list(ATTENTION))


@register("equivalence.intermediates",
          "the named intermediates (encoder outputs, head outputs, mode features, decoder input) equal the reference's",
          strategy=strategy, requires=("forward", "intermediates"), examples=constructed_examples,
          budget=0.85)
def intermediates(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    found = []
    result = _run(ctx, example, lambda out: found.extend(k for k in INTERMEDIATE_KEYS if k in out) or found)
    return result + [condition("intermediates returned", np.array([bool(found)]),
                               f"declares 'intermediates' but returned none of {list(INTERMEDIATE_KEYS)}")]
