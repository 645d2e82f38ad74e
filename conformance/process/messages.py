"""The protocol's vocabulary: each request's fields and tensors, and what its reply must hold.

The names, axes and dtype kinds are the contract's (`mmtp.spec.schema`); this module only
says which of them travel in which message, so that the client (`client.py`), the isolate
server (`server.py`) and docs/protocol.md agree. `reply_spec` gives, for a request, every
tensor its reply may hold: its shape, its safetensors dtype and whether it is required;
`check_reply` holds a reply to it and raises `PortBadReply` naming the first tensor that
does not fit.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from mmtp.spec import (FUTURE_KEY, INPUT_KEYS, INTERMEDIATE_KEYS, LOSS_DIAGNOSTICS, LOSS_TERM_KEYS, LOSS_TERMS,
                       METRICS, OUTPUT_KEYS, SAMPLE_METRICS, Config, parameter_shapes, shape_of)
from mmtp.spec.schema import (BEST_PROBABILITY, BRIER_MIN_FDE, INPUTS, MIN_ADE, MIN_FDE, MISS_RATE,
                              SAMPLE_BRIER_MIN_FDE)

from .errors import PortBadReply
from .frames import dtype_name

PROTOCOL = "mmtp-process/1"

# Every request, and the capability (from `mmtp.conformance.adapter.CAPABILITIES`) a port
# must declare in its hello to be sent it; None: every port answers it.
REQUESTS: dict[str, str | None] = {
    "hello": None,
    "load_weights": None,
    "forward": "forward",
    "loss": "loss",
    "metrics": "metrics",
    "loss_gradients": "loss_gradients",
    "model_gradients": "model_gradients",
    "parameter_gradients": "parameter_gradients",
    "shutdown": None,
}
STATUSES = ("ok", "error", "not_supported")
# Error types a port may name in "error_type"; the client raises the matching Python class.
ERROR_TYPES = ("ValueError", "TypeError", "RuntimeError", "MemoryError")

PREDICTIONS = ("trajectories", "probabilities", "scores")
ATTENTION = ("agent_attention", "map_attention")
PREDICTION_INPUTS = ("trajectories", "scores", "probabilities", FUTURE_KEY)  # loss and metrics arrays
GRADIENT_INPUTS = ("trajectories", "scores")  # loss_gradients: w.r.t. these
MODEL_GRADIENT_TENSORS = ("map_heads", "decoder_input", "trajectories", "scores")  # model_gradients: w.r.t. these
SEPARATOR = "/"  # gradient names: "<loss term>/<tensor>", e.g. "loss/trajectories"

WIRE_DTYPES = {"float": ("F64", np.float64), "int": ("I64", np.int64), "bool": ("BOOL", np.bool_)}
"""What the client sends for each dtype kind of the contract: float inputs as F64, integers
as I64, masks as BOOL (so a port reads three dtypes only)."""


def reply_dtype(kind: str, port_dtype: str) -> str:
    """The dtype a reply tensor of this contract kind must have: the port's own for floats."""
    return {"float": "F32" if port_dtype == "float32" else "F64", "int": "I64", "bool": "BOOL"}[kind]


@dataclass(frozen=True)
class Expected:
    shape: tuple[int, ...]
    dtype: str  # safetensors name
    required: bool


def _batch_sizes(tensors: Mapping[str, np.ndarray]) -> dict[str, int]:
    b, n = np.shape(tensors["agents"])[:2]
    l, w = np.shape(tensors["lanes"])[1:3]
    return {"B": int(b), "N": int(n), "L": int(l), "W": int(w)}


def _prediction_sizes(tensors: Mapping[str, np.ndarray]) -> dict[str, int]:
    b, m, t = np.shape(tensors["trajectories"])[:3]
    return {"B": int(b), "M": int(m), "T_f": int(t), "2": 2}


def reply_spec(request: str, tensors: Mapping[str, np.ndarray], config: Config, port_dtype: str,
               capabilities, outputs: tuple[str, ...] | None = None) -> dict[str, Expected]:
    """Every tensor the reply to `request` (sent with `tensors`) may hold."""
    caps = set(capabilities)
    if request == "forward":
        sizes = _batch_sizes(tensors)
        required = set(PREDICTIONS) | (set(ATTENTION) if "attention" in caps else set())
        if outputs is not None:
            required &= set(outputs)
        return {name: Expected(shape_of(name, config, **sizes), reply_dtype("float", port_dtype), name in required)
                for name in OUTPUT_KEYS + INTERMEDIATE_KEYS}
    if request in ("loss", "metrics", "loss_gradients"):
        sizes = _prediction_sizes(tensors)

        def expected(axes, kind, required=True):
            return Expected(tuple(sizes[a] for a in axes), reply_dtype(kind, port_dtype), required)

        if request == "loss":
            return {name: expected(axes, kind) for name, (axes, kind) in {**LOSS_TERMS, **LOSS_DIAGNOSTICS}.items()}
        if request == "metrics":
            with_p = "probabilities" in tensors
            needs_p = {BRIER_MIN_FDE, SAMPLE_BRIER_MIN_FDE, BEST_PROBABILITY}
            return {name: expected(axes, kind, with_p or name not in needs_p)
                    for name, (axes, kind) in {**SAMPLE_METRICS, **METRICS}.items()}
        return {f"{term}{SEPARATOR}{name}": Expected(tuple(np.shape(tensors[name])), reply_dtype("float", port_dtype),
                                                     True)
                for term in LOSS_TERM_KEYS for name in GRADIENT_INPUTS}
    if request == "model_gradients":
        sizes = _batch_sizes(tensors)
        return {f"{term}{SEPARATOR}{name}": Expected(shape_of(name, config, **sizes), reply_dtype("float", port_dtype),
                                                     True)
                for term in LOSS_TERM_KEYS for name in MODEL_GRADIENT_TENSORS}
    if request == "parameter_gradients":
        return {f"{term}{SEPARATOR}{name}": Expected(shape, reply_dtype("float", port_dtype), True)
                for term in LOSS_TERM_KEYS for name, shape in parameter_shapes(config).items()}
    return {}  # hello, load_weights, shutdown: no tensors


def check_reply(request: str, tensors: Mapping[str, np.ndarray], spec: Mapping[str, Expected]) -> None:
    """Refuse (PortBadReply) a reply holding an unknown tensor, lacking a required one, or one of
    the wrong dtype or shape."""
    unknown = sorted(set(tensors) - set(spec))
    if unknown:
        raise PortBadReply(f"{request} reply: unknown tensors {unknown}; it may hold only {sorted(spec)}",
                           request=request)
    missing = [name for name, e in spec.items() if e.required and name not in tensors]
    if missing:
        raise PortBadReply(f"{request} reply: missing {missing} (returned {sorted(tensors)})", request=request)
    for name, array in tensors.items():
        want = spec[name]
        got = dtype_name(array.dtype)
        if got != want.dtype:
            raise PortBadReply(f"{request} reply: {name!r} has dtype {got}, expected {want.dtype}",
                               request=request)
        if tuple(array.shape) != want.shape:
            raise PortBadReply(f"{request} reply: {name!r} has shape {tuple(array.shape)}, expected {want.shape}",
                               request=request)


def nest_gradients(tensors: Mapping[str, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """{"term/name": array} -> {term: {name: array}}, the adapter protocol's gradient layout."""
    out: dict[str, dict[str, np.ndarray]] = {}
    for key, value in tensors.items():
        term, _, name = key.partition(SEPARATOR)
        out.setdefault(term, {})[name] = value
    return out


def flatten_gradients(nested: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The inverse of `nest_gradients`."""
    return {f"{term}{SEPARATOR}{name}": value for term, inner in nested.items() for name, value in inner.items()}


def input_kind(name: str) -> str:
    """The contract's dtype kind of a forward input or of the future."""
    return "float" if name == FUTURE_KEY else INPUTS[name][1]


MEAN_METRICS = (MIN_ADE, MIN_FDE, MISS_RATE, BRIER_MIN_FDE)

__all__ = ["ATTENTION", "ERROR_TYPES", "Expected", "GRADIENT_INPUTS", "INPUT_KEYS", "MEAN_METRICS",
           "MODEL_GRADIENT_TENSORS", "PREDICTIONS", "PREDICTION_INPUTS", "PROTOCOL", "REQUESTS", "SEPARATOR",
           "STATUSES", "WIRE_DTYPES", "check_reply", "flatten_gradients", "input_kind", "nest_gradients",
           "reply_dtype", "reply_spec"]
