"""The model's inputs: what a batch holds, and the one place where it is validated.

A batch is a dict of arrays (B = batch, N = agents, L = lanes, W = waypoints per lane):

    agents           (B, N, T_h, S) float   slot 0 is the target; S = (x, y, v_x, v_y, heading)
                                            in the target-centred frame; missing steps are zeros
    agents_mask      (B, N) bool            True = the agent is present; agents_mask[:, 0] must be True
    lanes            (B, L, W, D) float     waypoints (x, y, direction) in the target-centred frame
    lane_attributes  (B, L, A) int          per attribute a category index; -1 = unknown
                                            (turn direction: 0 none, 1 left, 2 right;
                                            in intersection: 0/1; traffic control: 0/1)
    lanes_mask       (B, L) bool            True = the lane is present
    future           (B, T_f, 2) float      ground truth, for the loss and metrics only

N, L and W may be any size (the model attends over whatever it is given; the paper's are
11, 40 and 10). L may be 0: the map attention then attends to nothing (weights 0, output 0).
Padded agent and lane slots may hold anything (zeros, NaN, inf): `validate_batch` replaces
them by zeros before any layer sees them, so they change nothing. Present slots must be
finite, and their lane attributes in range.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .config import Config

INPUT_KEYS = ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask")


def _array(batch: Mapping, key: str) -> np.ndarray:
    if key not in batch:
        raise ValueError(f"batch: missing key {key!r}; a batch needs {list(INPUT_KEYS)}")
    return np.asarray(batch[key])


def real_array(name: str, value, dtype=np.float64) -> np.ndarray:
    """`value` as a float array of `dtype`, or a ValueError naming `name`.

    Only real numbers (ints and floats) are accepted: strings are not parsed, booleans are
    not numbers here, and complex values are refused rather than silently losing their
    imaginary part.
    """
    a = np.asarray(value)
    if a.dtype == np.bool_ or not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise ValueError(f"{name}: expected a real numeric array, got dtype {a.dtype}")
    return a.astype(dtype)


def _expect_ndim(name: str, a: np.ndarray, ndim: int, layout: str) -> None:
    if a.ndim != ndim:
        raise ValueError(f"batch[{name!r}]: expected shape {layout}, got {a.shape}")


def validate_batch(batch: Mapping, config: Config, *, require_future: bool = False,
                   dtype=np.float64) -> dict[str, np.ndarray]:
    """Check a batch against `config` and return a clean copy.

    The copy has float arrays of `dtype`, bool masks, int64 attributes, and zeros in every
    padded agent and lane slot. Errors name the key and what was expected.
    """
    if not isinstance(batch, Mapping):
        raise TypeError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
    agents, agents_mask = _array(batch, "agents"), _array(batch, "agents_mask")
    lanes, attributes, lanes_mask = (_array(batch, k) for k in ("lanes", "lane_attributes", "lanes_mask"))
    _expect_ndim("agents", agents, 4, "(B, N, T_h, S)")
    _expect_ndim("agents_mask", agents_mask, 2, "(B, N)")
    _expect_ndim("lanes", lanes, 4, "(B, L, W, D)")
    _expect_ndim("lane_attributes", attributes, 3, "(B, L, A)")
    _expect_ndim("lanes_mask", lanes_mask, 2, "(B, L)")
    b, n, t_h, s = agents.shape
    _, l, w, d = lanes.shape
    a = len(config.lane_attribute_classes)
    expected = {
        "agents": ((b, n, config.history_steps, config.agent_state_dim), agents.shape),
        "agents_mask": ((b, n), agents_mask.shape),
        "lanes": ((b, l, w, config.waypoint_dim), lanes.shape),
        "lane_attributes": ((b, l, a), attributes.shape),
        "lanes_mask": ((b, l), lanes_mask.shape),
    }
    for key, (want, got) in expected.items():
        if tuple(want) != tuple(got):
            raise ValueError(f"batch[{key!r}]: expected shape {tuple(want)}, got {tuple(got)} "
                             f"(B = {b}, N = {n}, L = {l}, W = {w} taken from 'agents' and 'lanes')")
    if b < 1 or n < 1 or w < 1:
        raise ValueError(f"batch: expected B >= 1, N >= 1 and W >= 1, got B = {b}, N = {n}, W = {w}")
    for key, m in (("agents_mask", agents_mask), ("lanes_mask", lanes_mask)):
        if m.dtype != np.bool_:
            raise ValueError(f"batch[{key!r}]: expected dtype bool, got {m.dtype}")
    if not np.all(agents_mask[:, 0]):
        bad = np.flatnonzero(~agents_mask[:, 0]).tolist()
        raise ValueError(f"batch['agents_mask']: slot 0 is the target and must be present; absent in samples {bad}")
    for key, arr in (("agents", agents), ("lanes", lanes)):
        if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
            raise ValueError(f"batch[{key!r}]: expected a real numeric array, got dtype {arr.dtype}")
    if not np.issubdtype(attributes.dtype, np.integer):
        raise ValueError(f"batch['lane_attributes']: expected an integer array, got dtype {attributes.dtype}")

    agents = np.where(agents_mask[:, :, None, None], agents, 0).astype(dtype)
    lanes = np.where(lanes_mask[:, :, None, None], lanes, 0).astype(dtype)
    attributes = np.where(lanes_mask[:, :, None], attributes, -1).astype(np.int64)
    for key, arr in (("agents", agents), ("lanes", lanes)):
        if not np.all(np.isfinite(arr)):
            where = np.argwhere(~np.isfinite(arr))[0].tolist()
            raise ValueError(f"batch[{key!r}]: non-finite value in a present slot, first at index {where}")
    classes = np.asarray(config.lane_attribute_classes)
    out_of_range = (attributes < -1) | (attributes >= classes)
    if np.any(out_of_range):
        where = np.argwhere(out_of_range)[0].tolist()
        raise ValueError(f"batch['lane_attributes']: value {attributes[tuple(where)]} at {where} is outside "
                         f"[-1, classes - 1] with classes = {config.lane_attribute_classes}")
    clean = {"agents": agents, "agents_mask": agents_mask.copy(), "lanes": lanes,
             "lane_attributes": attributes, "lanes_mask": lanes_mask.copy()}
    if require_future or "future" in batch:
        clean["future"] = validate_future(_array(batch, "future"), config, b, dtype=dtype)
    return clean


def validate_future(future: np.ndarray, config: Config, batch_size: int | None = None,
                    dtype=np.float64) -> np.ndarray:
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
    future = real_array("future", future, dtype)  # [B, T_f, 2]
    if not np.all(np.isfinite(future)):
        raise ValueError("future: expected finite values, found NaN or inf")
    return future
