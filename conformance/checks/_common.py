"""Helpers shared by the check modules: which outputs to compare, and where."""

from __future__ import annotations

import numpy as np

from mmtp.spec import INTERMEDIATE_KEYS

from ..compare import Comparison, compare, missing
from .base import Context

PREDICTIONS = ("trajectories", "probabilities", "scores")

# The coordinate regimes a float32 implementation is compared on wherever the order of
# operations may differ (against the reference, permuted, re-batched): at the "far" scale
# (km) the map attention's logits reach ~1e5, and a float32 rounding of the query (~1e-7
# relative) moves them by ~1e-2, which reweights near-tied waypoints by about as much.
# That is the problem's conditioning in single precision, not a bug of the port; float64
# sees every scale everywhere, and float32 sees "far" in the masking, normalisation,
# interface and determinism checks.
FLOAT32_SCALES = ("realistic", "realistic", "realistic", "tiny", "zero")
ATTENTION = ("agent_attention", "map_attention")


def order_sensitive_scales(ctx: Context):
    """The scales for checks whose two sides may round differently (None: every scale)."""
    return FLOAT32_SCALES if ctx.dtype == np.float32 else None


def specs_for(ctx: Context, **kwargs):
    """`batch_specs` for the configuration, shapes varied (W, slot counts, coinciding sizes,
    frames: `batch_specs(vary_shapes=True)`), without "far" for float32 (see FLOAT32_SCALES)."""
    from ..strategies import batch_specs

    kwargs.setdefault("vary_shapes", True)
    scales = order_sensitive_scales(ctx)
    return batch_specs(ctx.config, **kwargs) if scales is None else batch_specs(ctx.config, scales=scales, **kwargs)


def constructed_examples(ctx: Context, with_weights: bool = True, domain: bool = False) -> list:
    """The constructed rare shapes (`strategies.constructed_batch_specs`) as explicit examples,
    each with a weight seed (the scaled weights included) when `with_weights`; with `domain`, also
    every value of every batch dimension of the contract (`strategies.domain_batch_specs`)."""
    from ..strategies import constructed_batch_specs, domain_batch_specs

    specs = constructed_batch_specs(ctx.config) + (domain_batch_specs(ctx.config) if domain else [])
    if not with_weights:
        return specs
    seeds = ctx.weight_seeds
    return [(spec, seeds[i % len(seeds)]) for i, spec in enumerate(specs)]


def compared_keys(ctx: Context, out: dict) -> list[str]:
    """The outputs a check compares: predictions, attention (if declared), the intermediates it returns."""
    keys = list(PREDICTIONS)
    if ctx.has("attention"):
        keys += list(ATTENTION)
    if ctx.has("intermediates"):
        keys += [k for k in INTERMEDIATE_KEYS if k in out]
    return keys


def present_where(key: str, batch: dict) -> np.ndarray | None:
    """Where an output is part of the contract: features of padded slots are not."""
    if key == "agent_features":
        return np.asarray(batch["agents_mask"])[:, :, None]
    if key == "waypoint_features":
        return np.asarray(batch["lanes_mask"])[:, :, None, None]
    return None


def compare_outputs(ctx: Context, kind: str, actual: dict, expected: dict, batch: dict, keys=None,
                    suffix: str = "", weights_seed: int = 0) -> list[Comparison]:
    """Compare outputs by name; intermediates of padded slots are left out. On the scaled
    weights (`base.SCALED_WEIGHTS`) the scores' absolute tolerance grows with their layer's
    factor: a linear layer's rounding error scales with its weights, not with its output."""
    from dataclasses import replace

    from .base import SCALED_WEIGHTS, SCORE_LAYER_FACTOR

    keys = compared_keys(ctx, actual) if keys is None else keys
    out = []
    for key in keys:
        name = key + suffix
        tol = ctx.tol(kind, key)
        if weights_seed == SCALED_WEIGHTS and key == "scores":
            tol = replace(tol, atol=tol.atol * SCORE_LAYER_FACTOR,
                          reason=f"{tol.reason}; atol x{SCORE_LAYER_FACTOR:g}: the score layer's weights are scaled")
        if key not in actual:
            out.append(missing(name, tol))
            continue
        where = present_where(key, batch)
        a, e = np.asarray(actual[key]), np.asarray(expected[key])
        if where is not None and a.shape != e.shape:
            where = None  # the shape mismatch is reported
        out.append(compare(name, a, e, tol, where=where))
    return out


def take_samples(batch: dict, index) -> dict:
    """The samples `index` (a list of ints) of a batch or of a dict of outputs."""
    return {k: np.asarray(v)[index] for k, v in batch.items()}


def concat_batches(parts: list[dict]) -> dict:
    return {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=0) for k in parts[0]}
