"""The model's inputs: the one place a batch is checked, for every implementation.

A batch is a dict of arrays, laid out as `mmtp.spec.schema.INPUTS` says:

    agents           (B, N, T_h, S) float   slot 0 is the target; S = (x, y, v_x, v_y, heading)
                                            in the target-centred frame; missing steps are zeros
    agents_mask      (B, N) bool            True = the agent is present; agents_mask[:, 0] must be True
    lanes            (B, L, W, D) float     waypoints (x, y, direction) in the target-centred frame
    lane_attributes  (B, L, A) int          per attribute a category index; -1 = unknown
                                            (turn direction: 0 none, 1 left, 2 right;
                                            in intersection: 0/1; traffic control: 0/1)
    lanes_mask       (B, L) bool            True = the lane is present
    future           (B, T_f, 2) float      ground truth, for the loss and metrics only

N, L and W may be any size (L may be 0: the map attention then attends to nothing).
Everything the contract admits, and in which forms (dtypes, memory layouts, history gaps, slot
patterns, angle conventions), is declared in `mmtp.spec.domains`.
Padded agent and lane slots may hold anything (zeros, NaN, inf, out-of-range attributes):
`validate_batch` replaces them by zeros (attributes by -1) before any layer sees them, so
they change nothing. Present slots must be finite, and their lane attributes in range.

Two levels, so that every implementation runs the same checks:
- `check_layout(shapes, kinds, config)`: shapes and dtype kinds only. It needs no values,
  so a compiled model (torch) calls it on tensor shapes inside `forward`.
- `validate_batch(batch, config)`: the layout, then the values, on NumPy arrays; it
  returns a clean copy.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .arguments import dtype_kind, exact_integers, real_array
from .config import Config
from .domains import INPUT_DTYPES, accepted_dtype
from .schema import FUTURE_KEY, INPUT_KEYS, INPUTS, shape_of


def check_layout(shapes: Mapping[str, tuple[int, ...]], kinds: Mapping[str, str], config: Config) -> tuple[int, int, int, int]:
    """Check the five inputs' shapes and dtype kinds against the schema and `config`.

    Args:
        shapes: {input name: shape}; kinds: {input name: "float" | "int" | "bool" | other},
            as `arguments.dtype_kind` names a dtype (a torch port maps its dtypes the same way).

    Returns:
        (B, N, L, W), read from `agents` and `lanes`.

    Raises:
        ValueError naming the input and what was expected.
    """
    missing = [k for k in INPUT_KEYS if k not in shapes]
    if missing:
        raise ValueError(f"batch: missing keys {missing}; a batch needs {list(INPUT_KEYS)}")
    for key, (axes, _) in INPUTS.items():
        if len(shapes[key]) != len(axes):
            raise ValueError(f"batch[{key!r}]: expected shape ({', '.join(axes)}), got {tuple(shapes[key])}")
    b, n = shapes["agents"][:2]
    l, w = shapes["lanes"][1:3]
    for key in INPUT_KEYS:
        want = shape_of(key, config, B=b, N=n, L=l, W=w)
        if tuple(shapes[key]) != want:
            raise ValueError(f"batch[{key!r}]: expected shape {want}, got {tuple(shapes[key])} "
                             f"(B = {b}, N = {n}, L = {l}, W = {w} taken from 'agents' and 'lanes')")
    if b < 1 or n < 1 or w < 1:
        raise ValueError(f"batch: expected B >= 1, N >= 1 and W >= 1, got B = {b}, N = {n}, W = {w}")
    for key, (_, kind) in INPUTS.items():
        got = kinds[key]
        ok = got == kind or (kind == "float" and got == "int")  # integer coordinates are real numbers too
        if not ok:
            want = {"float": "a real numeric array", "int": "an integer array", "bool": "dtype bool"}[kind]
            raise ValueError(f"batch[{key!r}]: expected {want}, got dtype kind {got!r}")
    return b, n, l, w


def validate_batch(batch: Mapping, config: Config, *, require_future: bool = False,
                   dtype=np.float64) -> dict[str, np.ndarray]:
    """Check a batch against `config` and return a clean copy.

    The copy has float arrays of `dtype`, bool masks, int64 attributes, and zeros in every
    padded agent and lane slot (-1 in their attributes). Values are checked after the cast,
    so a float32 copy never holds an inf that the float64 input did not. Errors name the
    key and what was expected.
    """
    if not isinstance(batch, Mapping):
        raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
    missing = [k for k in INPUT_KEYS if k not in batch]
    if missing:
        raise ValueError(f"batch: missing keys {missing}; a batch needs {list(INPUT_KEYS)}")
    arrays = {k: np.asarray(batch[k]) for k in INPUT_KEYS}
    check_layout({k: a.shape for k, a in arrays.items()}, {k: dtype_kind(a.dtype) for k, a in arrays.items()}, config)
    for key, a in arrays.items():  # the kinds are right; the widths too (no longdouble)
        accepted_dtype(f"batch[{key!r}]", a.dtype, INPUT_DTYPES[key])
    agents_mask, lanes_mask = arrays["agents_mask"], arrays["lanes_mask"]
    if not np.all(agents_mask[:, 0]):
        bad = np.flatnonzero(~agents_mask[:, 0]).tolist()
        raise ValueError(f"batch['agents_mask']: slot 0 is the target and must be present; absent in samples {bad}")

    with np.errstate(over="ignore", invalid="ignore"):  # an overflowing cast is reported below
        agents = np.where(agents_mask[:, :, None, None], arrays["agents"], 0).astype(dtype)
        lanes = np.where(lanes_mask[:, :, None, None], arrays["lanes"], 0).astype(dtype)
    raw = arrays["lane_attributes"]  # any integer dtype: compared in its own, then cast without wrapping
    present_lanes = np.broadcast_to(lanes_mask[:, :, None], raw.shape)
    attributes = exact_integers("batch['lane_attributes']", np.where(present_lanes, raw, 0))  # 2**64 - 1 is not -1
    attributes[~present_lanes] = -1
    for key, arr in (("agents", agents), ("lanes", lanes)):
        if not np.all(np.isfinite(arr)):
            where = np.argwhere(~np.isfinite(arr))[0].tolist()
            raise ValueError(f"batch[{key!r}]: non-finite value in a present slot (or one that {np.dtype(dtype)} "
                             f"cannot hold), first at index {where}")
    classes = np.asarray(config.lane_attribute_classes)
    out_of_range = present_lanes & ((raw < -1) | (raw >= classes))
    if np.any(out_of_range):
        where = np.argwhere(out_of_range)[0].tolist()
        raise ValueError(f"batch['lane_attributes']: value {raw[tuple(where)]} at {where} is outside "
                         f"[-1, classes - 1] with classes = {config.lane_attribute_classes}")
    clean = {"agents": agents, "agents_mask": agents_mask.copy(), "lanes": lanes,
             "lane_attributes": attributes, "lanes_mask": lanes_mask.copy()}
    if require_future or FUTURE_KEY in batch:
        if FUTURE_KEY not in batch:
            raise ValueError(f"batch: missing key {FUTURE_KEY!r} (the ground truth is required here)")
        clean[FUTURE_KEY] = validate_future(batch[FUTURE_KEY], config, agents.shape[0], dtype=dtype)
    return clean


# The magnitude of present coordinates (metres) a model computing in a dtype keeps finite. A
# value the dtype can hold may still overflow inside the model: the layer norms square their
# features. Measured with the paper's initial weights (tests/fuzz/test_fuzz_model.py): the
# float64 reference warns of an overflow from about 1e150 m, the float32 torch forward gives
# NaN at 1e30 m and is finite at 1e20 m; the bounds leave orders of magnitude for larger weights.
WORKING_RANGE = {"float64": 1e100, "float32": 1e15}


def check_working_range(batch: Mapping[str, np.ndarray], dtype=np.float64) -> None:
    """Refuse present values beyond `WORKING_RANGE` for `dtype` (float32's for anything
    narrower than float64), naming the key and the value. `batch`: `validate_batch`'s clean
    copy (padded slots already zero)."""
    name = "float64" if np.dtype(dtype).itemsize >= 8 else "float32"
    bound = WORKING_RANGE[name]
    for key in ("agents", "lanes"):  # the model's float inputs (the future enters no layer)
        a = batch.get(key)
        if a is None or not np.size(a):
            continue
        big = np.abs(np.asarray(a, dtype=np.float64))
        if np.max(big) > bound:
            where = np.unravel_index(np.argmax(big), big.shape)
            raise ValueError(f"batch[{key!r}]: value {float(np.asarray(a)[where]):.3g} at {list(map(int, where))} is "
                             f"beyond the working range of a {np.dtype(dtype)} model (|x| <= {bound:g} m, past which "
                             f"its layer norms overflow)")


def validate_future(future, config: Config, batch_size: int | None = None, dtype=np.float64) -> np.ndarray:
    """Check a ground-truth future (B, T_f, 2): shape, a real numeric dtype and finiteness.

    `batch_size`, when given, is the B it must have (the batch's); every problem is a
    ValueError naming `future`.
    """
    future = np.asarray(future)
    if batch_size is not None:
        want_b = batch_size
    else:
        want_b = future.shape[0] if future.ndim >= 1 else "B"
    if future.ndim != 3 or future.shape[1:] != (config.future_steps, 2) or future.shape[0] != want_b:
        raise ValueError(f"future: expected shape ({want_b}, {config.future_steps}, 2), got {future.shape}")
    with np.errstate(over="ignore"):
        future = real_array("future", future, dtype)  # [B, T_f, 2]
    if not np.all(np.isfinite(future)):
        raise ValueError(f"future: expected finite values (that {np.dtype(dtype)} can hold), found NaN or inf")
    return future


__all__ = ["WORKING_RANGE", "check_layout", "check_working_range", "validate_batch", "validate_future"]
