"""masking: what lies in padded agent or lane slots changes nothing.

A batch with padding is run twice: with zeros in the padded slots, and with the padded
slots (every step and feature of a padded agent; every waypoint of a padded lane, and its
lane attributes) overwritten by one fill: NaN, +inf, -inf, 1e30, -1e30, random values of
1e3, or a copy of a present slot. Every output must be the same (attention weights
included; intermediates on present slots). Fills of padded lane attributes are out of
range on purpose (99, -7): a padded lane's attributes are not read either.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ..compare import Comparison
from ..strategies import batch_specs, writable
from ._common import compare_outputs
from .base import Context, register

FILLS = ("nan", "inf", "-inf", "large", "-large", "random", "copy")


def _fill_values(kind: str, shape, rng: np.random.Generator, source: np.ndarray | None) -> np.ndarray:
    if kind == "nan":
        return np.full(shape, np.nan)
    if kind == "inf":
        return np.full(shape, np.inf)
    if kind == "-inf":
        return np.full(shape, -np.inf)
    if kind == "large":
        return np.full(shape, 1e30)
    if kind == "-large":
        return np.full(shape, -1e30)
    if kind == "copy" and source is not None and source.size:
        return np.broadcast_to(source, shape).copy()
    return rng.normal(0.0, 1e3, shape)


def _strategy(ctx: Context, agents: bool):
    specs = (batch_specs(ctx.config, min_neighbours=1) if agents else batch_specs(ctx.config, min_lanes=1))
    return st.tuples(specs, st.sampled_from(FILLS), st.integers(0, 2**32 - 1))


def _ensure_padding(batch: dict, mask_key: str, first: int, rng: np.random.Generator) -> None:
    mask = batch[mask_key]
    for b in range(mask.shape[0]):
        if mask.shape[1] > first and np.all(mask[b, first:]):
            mask[b, rng.integers(first, mask.shape[1])] = False  # at least one padded slot per sample


def _run(ctx: Context, example, agents: bool) -> list[Comparison]:
    spec, fill, seed = example
    rng = np.random.default_rng(seed)
    clean = writable(spec.build(ctx.config))  # in the drawn layouts, writeable
    mask_key, data_key = ("agents_mask", "agents") if agents else ("lanes_mask", "lanes")
    if clean[data_key].dtype.kind != "f":  # NaN and inf need a float array: the padded slots' fill
        clean[data_key] = clean[data_key].astype(np.float64)
    _ensure_padding(clean, mask_key, 1 if agents else 0, rng)
    padded = ~clean[mask_key]
    clean[data_key][padded] = 0.0
    if not agents:
        clean["lane_attributes"][padded] = max(-1, np.iinfo(clean["lane_attributes"].dtype).min)  # unsigned: 0
    dirty = writable(clean)
    present = np.argwhere(~padded)
    source = clean[data_key][tuple(present[0])] if fill == "copy" and len(present) else None
    with np.errstate(over="ignore"):  # 1e30 in a float16 array is inf: padded slots hold anything
        dirty[data_key][padded] = _fill_values(fill, dirty[data_key][padded].shape, rng, source)
    if not agents:
        info = np.iinfo(dirty["lane_attributes"].dtype)  # out of range, as far as the drawn dtype can hold
        garbage = rng.choice(np.array([99, -7, 2**40, -2**40]).clip(info.min, info.max),
                             size=dirty["lane_attributes"][padded].shape)
        dirty["lane_attributes"][padded] = garbage
    expected = ctx.forward(clean)
    actual = ctx.forward(dirty)
    return compare_outputs(ctx, "self", actual, expected, clean, suffix=f" (padded {data_key} refilled)")


@register("masking.agents", "values in padded agent slots (NaN, inf, 1e30, noise, copies) change no output",
          strategy=lambda ctx: _strategy(ctx, True))
def agents(ctx: Context, example) -> list[Comparison]:
    return _run(ctx, example, agents=True)


@register("masking.lanes", "values in padded lane slots and their attributes change no output",
          strategy=lambda ctx: _strategy(ctx, False))
def lanes(ctx: Context, example) -> list[Comparison]:
    return _run(ctx, example, agents=False)
