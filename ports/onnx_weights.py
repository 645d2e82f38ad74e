"""Canonical weights onto an exported ONNX graph, without torch.

An exported graph (`mmtp.ports.onnx_export`) holds one initializer per torch parameter,
named `model.<torch name>`, in torch's layout. The mapping from a canonical entry
(`mmtp.spec.weights`, input-major as in Keras) is a permutation of the same numbers:

    canonical name (shape)                        initializer                               layout
    <layer>.weight (d_in, d_out)                  model.<layer>.weight (d_out, d_in)        transpose
    agent_encoder.conv.weight (k, C_in, C)        model.agent_encoder.conv.weight (C, C_in, k)   axes (2, 1, 0)
    agent_encoder.lstm.input_weight (C, 4H)       model.agent_encoder.lstm.weight_ih (4H, C)     transpose
    agent_encoder.lstm.recurrent_weight (H, 4H)   model.agent_encoder.lstm.weight_hh (4H, H)     transpose
    every 1-D entry (biases, LayerNorm)           model.<same name>                         as is

(the LSTM keeps one bias and the gate order [i | f | g | o]: the graph computes the gates
with MatMuls, not ONNX's LSTM operator, whose order is [i | o | f | c]). So one exported
graph runs any weights of its configuration: `with_weights` swaps the numbers in.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mmtp.spec import Config, check_weights, describe_mismatch, parameter_shapes

PREFIX = "model."
_RENAMES = {
    "agent_encoder.lstm.input_weight": "agent_encoder.lstm.weight_ih",
    "agent_encoder.lstm.recurrent_weight": "agent_encoder.lstm.weight_hh",
}


def initializer_name(canonical_name: str) -> str:
    """The graph initializer that holds a canonical entry."""
    return PREFIX + _RENAMES.get(canonical_name, canonical_name)


def to_initializers(weights: Mapping[str, np.ndarray], config: Config, dtype=np.float32) -> dict[str, np.ndarray]:
    """Canonical weights -> {initializer name: array in torch's layout, `dtype`}, per the table above.
    Raises ValueError naming the entries that do not fit the configuration, or that overflow `dtype`."""
    check_weights(weights, config)
    out = {}
    overflow = []
    for name in parameter_shapes(config):
        value = np.asarray(weights[name], dtype=np.float64)
        permuted = value.transpose(tuple(reversed(range(value.ndim))))  # 1-D: as is; 2-D: W^T; 3-D: (2, 1, 0)
        with np.errstate(over="ignore"):
            cast = np.ascontiguousarray(permuted, dtype=dtype)
        if not np.all(np.isfinite(cast)):
            overflow.append(name)
        out[initializer_name(name)] = cast
    if overflow:
        raise ValueError(f"weights: values too large for {np.dtype(dtype).name} in {overflow}")
    return out


def with_weights(model, weights: Mapping[str, np.ndarray], config: Config):
    """A copy of the ONNX `ModelProto` with its initializers replaced by these canonical weights.

    Refuses (ValueError) a graph whose initializers are not exactly the configuration's
    parameters with the expected shapes (another configuration, another exporter), naming
    every missing, unexpected and wrongly shaped one.
    """
    import onnx
    from onnx import numpy_helper

    arrays = to_initializers(weights, config)
    present = {init.name: tuple(init.dims) for init in model.graph.initializer}
    problems = describe_mismatch({n: a.shape for n, a in arrays.items()}, present)
    if problems:
        raise ValueError("ONNX model: its initializers do not match the configuration's parameters: "
                         + "; ".join(problems))
    out = onnx.ModelProto()
    out.CopyFrom(model)
    for init in out.graph.initializer:
        if init.data_type != onnx.TensorProto.FLOAT:
            raise ValueError(f"ONNX model: initializer {init.name!r} is not float32")
        init.CopyFrom(numpy_helper.from_array(arrays[init.name], init.name))
    return out


def stored_config(model) -> Config:
    """The configuration an exported graph was made for (its `mmtp.config` metadata)."""
    from .onnx_export import CONFIG_KEY

    meta = {p.key: p.value for p in model.metadata_props}
    if CONFIG_KEY not in meta:
        raise ValueError(f"ONNX model: no {CONFIG_KEY!r} metadata (not exported by `mmtp export onnx`)")
    return Config.from_json(meta[CONFIG_KEY])


__all__ = ["PREFIX", "initializer_name", "stored_config", "to_initializers", "with_weights"]
