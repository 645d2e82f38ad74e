"""determinism: inference is a function of its inputs.

    forward           the same batch twice gives bit-identical outputs (dropout is off in
                      inference mode; nothing is left over from the previous call)
    inputs_unchanged  forward, loss, metrics, loss_gradients and model_gradients leave every
                      array they are given bit-identical (an implementation that zeroes padded
                      slots or clips attributes in place would corrupt its caller's batch); the
                      padded slots hold NaN / inf and the padded lanes' attributes out-of-range
                      garbage (99, -7, +-2^40)
"""

from __future__ import annotations

import numpy as np

from ..compare import Comparison, condition
from ..strategies import batch_specs, domain_batch_specs, writable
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


def _unchanged(before: dict, after: dict, call: str) -> list[Comparison]:
    out = []
    for key, value in before.items():
        now = after[key]
        same = (now.dtype == value.dtype and now.shape == value.shape  # bit for bit, NaN payloads included
                and np.array_equal(np.ascontiguousarray(now).view(np.uint8), np.ascontiguousarray(value).view(np.uint8)))
        out.append(condition(f"{key} unchanged by {call}", np.array([same]), f"modified by {call}",
                             reason="inputs are read-only, bit for bit"))
    return out


def _garbage(a: np.ndarray, value: float) -> float:
    """Something to "clean" in a padded slot of `a`: `value` for a float array, the dtype's largest for an integer one."""
    return value if a.dtype.kind == "f" else np.iinfo(a.dtype).max


@register("determinism.inputs_unchanged",
          "forward, loss, metrics and the gradients leave every array they are given bit-identical",
          strategy=lambda ctx: batch_specs(ctx.config, min_neighbours=1, min_lanes=1, vary_shapes=True), budget=0.35,
          examples=lambda ctx: domain_batch_specs(ctx.config))
def inputs_unchanged(ctx: Context, spec) -> list[Comparison]:
    layouts = dict(spec.layouts)
    batch = writable(spec.build(ctx.config))  # the drawn dtypes and layouts (read-only ones made writeable here)
    rng = np.random.default_rng(spec.seed)
    batch["agents"][~batch["agents_mask"]] = _garbage(batch["agents"], np.nan)  # padded slots with something to "clean"
    batch["lanes"][~batch["lanes_mask"]] = _garbage(batch["lanes"], np.inf)
    attributes = batch["lane_attributes"]
    info = np.iinfo(attributes.dtype)
    garbage = rng.choice(np.array([99, -7, 2**40, -(2**40)]).clip(info.min, info.max), size=attributes.shape)
    attributes[...] = np.where(batch["lanes_mask"][..., None], attributes, garbage.astype(attributes.dtype))
    for key, layout in layouts.items():  # read-only again where drawn so (after the garbage went in)
        if layout == "readonly":
            batch[key].flags.writeable = False
    before = {k: v.copy() for k, v in batch.items()}
    ctx.use_weights(0)
    out = ctx.adapter.forward(batch)  # the caller's own arrays, not a copy
    comparisons = _unchanged(before, batch, "forward")
    del out  # the loss and metrics get finite predictions of the forward's shapes, whatever it returned
    b, m, t = batch["future"].shape[0], ctx.config.num_modes, batch["future"].shape[1]
    future = np.ascontiguousarray(batch["future"], dtype=ctx.dtype)
    scores = rng.normal(0.0, 2.0, (b, m))
    preds = {"trajectories": (future[:, None] + rng.normal(0.0, 1.0, (b, m, t, 2))).astype(ctx.dtype),
             "scores": scores.astype(ctx.dtype), "probabilities": (np.exp(scores) / np.exp(scores).sum(1, keepdims=True)
                                                                  ).astype(ctx.dtype), "future": future.copy()}
    kept = {k: v.copy() for k, v in preds.items()}
    if ctx.has("loss"):
        ctx.adapter.loss(preds["trajectories"], preds["scores"], preds["future"], alpha=0.5, beta=1.0)
        comparisons += _unchanged(kept, preds, "loss")
    if ctx.has("metrics"):
        ctx.adapter.metrics(preds["trajectories"], preds["future"], preds["probabilities"], k=ctx.config.num_modes,
                            miss_threshold=2.0)
        comparisons += _unchanged(kept, preds, "metrics")
    if ctx.has("loss_gradients"):
        ctx.adapter.loss_gradients(preds["trajectories"], preds["scores"], preds["future"], alpha=0.5, beta=1.0)
        comparisons += _unchanged(kept, preds, "loss_gradients")
    if ctx.has("model_gradients"):
        ctx.adapter.model_gradients(batch, alpha=0.5, beta=1.0)
        comparisons += _unchanged(before, batch, "model_gradients")
    return comparisons
