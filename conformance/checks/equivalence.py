"""equivalence: weight for weight, the implementation computes what the reference computes.

Both run on the same canonical weights (`mmtp.spec.init_weights`, seeds 0-2, and seed 3
pushed large: `base.SCALED_WEIGHTS`) and the same batch, its shapes varied (W independent of
the configuration, slot counts past the paper's, B equal to K, N, L or W, frames not centred
on the target; the rare ones are always run as explicit examples: `constructed_batch_specs`); the reference runs in float64. Outputs, attention weights and the named
intermediates it returns are compared by name (intermediates of padded slots are not part
of the contract and are left out). float64 proves the equivalence; float32 is checked
against the same float64 oracle with its own tolerances.

float32 sees realistic, tiny and zero coordinates in the checks above (see
`_common.FLOAT32_SCALES`: at the "far" scale float32's rounding of the map attention's logits
reweights near-tied waypoints, the problem's conditioning, not the port's); float64 sees all
scales. `equivalence.far_scale` compares float32 at the far scale too, with a
conditioning-aware tolerance: the float32 `reference` tolerance plus 20 times how far the
float64 reference itself moves when its inputs and weights are rounded as float32 rounds
them, element by element.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from mmtp.spec import INTERMEDIATE_KEYS

from ..compare import Comparison, condition
from mmtp.spec.domains import MODEL_FIELDS

from ..strategies import (BatchSpec, batch_specs, configs, constructed_batch_specs, constructed_configs,
                          domain_batch_specs, record_config)
from ._common import ATTENTION, PREDICTIONS, compare_outputs, constructed_examples, specs_for
from .base import Context, register


def strategy(ctx: Context):
    return st.tuples(specs_for(ctx), st.sampled_from(ctx.weight_seeds))


def _run(ctx: Context, example, keys_of) -> list[Comparison]:
    spec, weights_seed = example
    batch = spec.build(ctx.config)
    actual = ctx.forward(batch, weights_seed)
    expected = ctx.reference(batch, weights_seed)
    return compare_outputs(ctx, "reference", actual, expected, batch, keys=keys_of(actual), weights_seed=weights_seed)


@register("equivalence.outputs", "trajectories, probabilities and scores equal the reference's on the same weights",
          strategy=strategy, examples=lambda ctx: constructed_examples(ctx, domain=True), budget=0.7)
def outputs(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    return _run(ctx, example, lambda out: list(PREDICTIONS))


@register("equivalence.attention", "agent and map attention weights equal the reference's",
          strategy=strategy, requires=("forward", "attention"), examples=constructed_examples, budget=0.7)
def attention(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    return _run(ctx, example, lambda out: list(ATTENTION))


@register("equivalence.intermediates",
          "the named intermediates (encoder outputs, head outputs, mode features, decoder input) equal the reference's",
          strategy=strategy, requires=("forward", "intermediates"), examples=constructed_examples,
          budget=0.7)
def intermediates(ctx: Context, example: tuple[BatchSpec, int]) -> list[Comparison]:
    found = []
    result = _run(ctx, example, lambda out: found.extend(k for k in INTERMEDIATE_KEYS if k in out) or found)
    return result + [condition("intermediates returned", np.array([bool(found)]),
                               f"declares 'intermediates' but returned none of {list(INTERMEDIATE_KEYS)}")]


# ---- at other configurations: every field the model reads, varied ----------------------------------------

def configuration_examples(ctx: Context) -> list:
    """Constructed, run every time: the two configurations of `strategies.constructed_configs`, in
    which every field the model reads differs from the small configuration's, each on a batch with
    B = K and on one of the domain's constructed batches, on weights of seed 0 and the scaled seed."""
    from .base import SCALED_WEIGHTS

    out = [(ctx.config, constructed_batch_specs(ctx.config)[1], 0)]  # the profile's own values of the fields
    for i, config in enumerate(constructed_configs(ctx.config)):
        domain = domain_batch_specs(config)
        out += [(config, constructed_batch_specs(config)[0], 0), (config, domain[i % len(domain)], SCALED_WEIGHTS)]
    return out


@register("equivalence.configurations",
          "at configurations with every field the model reads varied (layer_norm_eps, widths, depths, heads, "
          "attribute classes, state and waypoint widths, modes, horizons), outputs equal the reference's",
          strategy=lambda ctx: st.tuples(configs(ctx.config), specs_for(ctx, max_batch_size=3, max_neighbours=5,
                                                                          max_lanes=8),
                                         st.sampled_from(ctx.weight_seeds)),
          examples=configuration_examples, budget=0.3)
def configurations(ctx: Context, example) -> list[Comparison]:
    config, spec, weights_seed = example
    record_config(config)
    other = ctx.at(config)
    batch = spec.build(config)
    actual = other.forward(batch, weights_seed)
    expected = other.reference(batch, weights_seed)
    changed = ", ".join(f"{k}={getattr(config, k)!r}" for k in MODEL_FIELDS if getattr(config, k) != getattr(ctx.config, k))
    return compare_outputs(other, "reference", actual, expected, batch, weights_seed=weights_seed,
                           suffix=f" (config: {changed or 'as given'})")


# ---- far from the origin, with a conditioning-aware tolerance (issue 15, gap 9) ------------------------

CONDITIONING_FACTOR = 20.0
"""How many times the reference's own spread under float32-sized perturbations a float32
implementation may differ by, on top of the float32 `reference` tolerance. Calibrated: at 10,
torch-literal float32 reached 0.48 of the tolerance over the thorough profile (125 far
examples, small configuration); at 20 a correct float32 port keeps a margin of ~4, and the
float16-storage bug of the catalogue still fails (12.6x on its shrunk example's scores)."""


def _perturbed(a: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """`a` with each element moved by up to one float32 rounding (2^-24 relative)."""
    return a * (1.0 + 2.0**-24 * rng.uniform(-1.0, 1.0, np.shape(a)))


def conditioning_spread(ctx: Context, batch: dict, weights_seed: int, seed: int, keys) -> dict[str, np.ndarray]:
    """Per element, how far the float64 reference moves when its inputs and weights are rounded
    as float32 rounds them (the worst of two random perturbations): the problem's conditioning
    at that input, which no float32 implementation can beat."""
    rng = np.random.default_rng(seed)
    from mmtp.reference import forward as reference_forward

    base = ctx.reference(batch, weights_seed)
    spread = {k: np.zeros(np.shape(base[k])) for k in keys}
    for _ in range(2):
        moved = {k: (_perturbed(v, rng) if np.asarray(v).dtype.kind == "f" else v) for k, v in batch.items()}
        weights = {k: _perturbed(v, rng) for k, v in ctx.weights(weights_seed).items()}
        out = reference_forward(weights, moved, ctx.config)
        for k in keys:
            spread[k] = np.maximum(spread[k], np.abs(np.asarray(out[k]) - np.asarray(base[k])))
    return spread


@register("equivalence.far_scale",
          "far from the origin (km), outputs equal the reference's within its tolerance plus 20x the "
          "reference's own spread under float32 rounding of inputs and weights",
          strategy=lambda ctx: st.tuples(batch_specs(ctx.config, scales=("far",), vary_shapes=True),
                                         st.sampled_from(ctx.weight_seeds),
                                         st.integers(0, 2**32 - 1)), budget=0.25,
          examples=lambda ctx: [(spec.replace(scale="far"), seed, 5) for spec, seed in constructed_examples(ctx)[:2]])
def far_scale(ctx: Context, example) -> list[Comparison]:
    spec, weights_seed, seed = example
    batch = spec.build(ctx.config)
    keys = list(PREDICTIONS) + (list(ATTENTION) if ctx.has("attention") else [])
    actual = ctx.forward(batch, weights_seed)
    expected = ctx.reference(batch, weights_seed)
    if ctx.dtype == np.float32:  # float64 is held to its plain tolerance: km are well within its reach
        spread = conditioning_spread(ctx, batch, weights_seed, seed, keys)
        for k in keys:
            a, e = np.asarray(actual[k], dtype=np.float64), np.asarray(expected[k])
            if a.shape == e.shape:  # the part of the difference beyond the conditioning allowance
                excess = np.maximum(np.abs(a - e) - CONDITIONING_FACTOR * spread[k], 0.0)
                actual = {**actual, k: np.where(np.isfinite(a), e + np.sign(a - e) * excess, a)}
    return compare_outputs(ctx, "reference", actual, expected, batch, keys=keys, suffix=" (far)",
                           weights_seed=weights_seed)
