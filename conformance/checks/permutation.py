"""permutation: the model treats neighbours, lanes and the waypoints of a lane as sets.

    neighbours   permuting agent slots 1..N-1 (their histories and masks; never the
                 target's slot 0) leaves trajectories, probabilities and scores unchanged
                 and permutes agent_attention (and agent_features) the same way
    lanes        permuting lane slots (waypoints, attributes, masks) leaves the predictions
                 unchanged and permutes map_attention along L (and waypoint_features)
    waypoints    permuting the waypoints within each lane leaves the predictions unchanged
                 and permutes map_attention along W: a lane is a polyline in the data, but
                 the model sees a set (max-pool and attention over all its waypoints; the
                 direction of travel is a per-waypoint feature)

Each sample gets its own random permutation (and each lane its own, for waypoints).
float32 is not run at the "far" scale here (see `_common.FLOAT32_SCALES`).
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st

from ..compare import Comparison
from ._common import compare_outputs, compared_keys, specs_for
from .base import Context, register


def _perms(rng: np.random.Generator, lead: tuple[int, ...], size: int) -> np.ndarray:
    """Independent permutations of range(size), one per index of `lead`: (*lead, size)."""
    return np.argsort(rng.random((*lead, size)), axis=-1)


def _take(a: np.ndarray, index: np.ndarray, axis: int) -> np.ndarray:
    """out[b, ..., i, ...] = a[b, ..., index[b, ..., i], ...] where index has a's axes up to `axis`
    (possibly with size-1 axes broadcast in between)."""
    idx = index.reshape(index.shape + (1,) * (a.ndim - index.ndim))
    idx = np.broadcast_to(idx, a.shape[:axis] + (a.shape[axis],) + a.shape[axis + 1:])
    return np.take_along_axis(a, idx, axis=axis)


def _run(ctx: Context, example, what: str) -> list[Comparison]:
    spec, seed = example
    rng = np.random.default_rng(seed)
    batch = spec.build(ctx.config)
    b, n = batch["agents_mask"].shape
    l, w = batch["lanes"].shape[1:3]
    permuted = {k: v.copy() for k, v in batch.items()}
    if what == "neighbours":
        order = np.concatenate([np.zeros((b, 1), dtype=np.int64), 1 + _perms(rng, (b,), n - 1)], axis=1)  # [B, N]
        for key in ("agents", "agents_mask"):
            permuted[key] = _take(batch[key], order, 1)
    elif what == "lanes":
        order = _perms(rng, (b,), l)  # [B, L]
        for key in ("lanes", "lane_attributes", "lanes_mask"):
            permuted[key] = _take(batch[key], order, 1)
    else:
        order = _perms(rng, (b, l), w)  # [B, L, W]
        permuted["lanes"] = _take(batch["lanes"], order, 2)

    original = ctx.forward(batch)
    actual = ctx.forward(permuted)
    expected = dict(original)
    if what == "neighbours":
        if "agent_attention" in expected:
            expected["agent_attention"] = _take(original["agent_attention"], order[:, None, :], 2)  # [B, H, N]
        if "agent_features" in expected:
            expected["agent_features"] = _take(original["agent_features"], order, 1)
    elif what == "lanes":
        if "map_attention" in expected:
            expected["map_attention"] = _take(original["map_attention"], order[:, None, :], 2)  # [B, M, L, W]
        if "waypoint_features" in expected:
            expected["waypoint_features"] = _take(original["waypoint_features"], order, 1)
    else:
        if "map_attention" in expected:
            expected["map_attention"] = _take(original["map_attention"], order[:, None, :, :], 3)
        if "waypoint_features" in expected:
            expected["waypoint_features"] = _take(original["waypoint_features"], order, 2)
    keys = [k for k in compared_keys(ctx, actual) if k in expected]
    return compare_outputs(ctx, "self", actual, expected, permuted, keys=keys, suffix=f" (permuted {what})")


@register("permutation.neighbours",
          "reordering neighbours (not the target) leaves predictions unchanged and permutes agent attention alike",
          strategy=lambda ctx: st.tuples(specs_for(ctx, min_neighbours=2), st.integers(0, 2**32 - 1)))
def neighbours(ctx: Context, example) -> list[Comparison]:
    return _run(ctx, example, "neighbours")


@register("permutation.lanes",
          "reordering lanes leaves predictions unchanged and permutes map attention along L alike",
          strategy=lambda ctx: st.tuples(specs_for(ctx, min_lanes=2), st.integers(0, 2**32 - 1)))
def lanes(ctx: Context, example) -> list[Comparison]:
    return _run(ctx, example, "lanes")


@register("permutation.waypoints",
          "reordering the waypoints within each lane leaves predictions unchanged and permutes map attention along W",
          strategy=lambda ctx: st.tuples(specs_for(ctx, min_lanes=1), st.integers(0, 2**32 - 1)))
def waypoints(ctx: Context, example) -> list[Comparison]:
    return _run(ctx, example, "waypoints")
