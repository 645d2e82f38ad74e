"""Canonical weights to and from the Keras port (`mmtp.ports.keras_model`).

The canonical layout (`mmtp.spec.weights`) is input-major, as Keras' is, so most entries are
the Keras variable itself; the attention projections are reshaped to Keras' per-head axes:

    canonical name (shape)                          Keras variable (shape)
    agent_encoder.conv.weight / .bias               agent_encoder_conv  kernel (k, S, C) / bias (C,)
    agent_encoder.lstm.input_weight (C, 4E)         agent_encoder_lstm  cell.kernel (C, 4E)
    agent_encoder.lstm.recurrent_weight (E, 4E)     agent_encoder_lstm  cell.recurrent_kernel (E, 4E)
    agent_encoder.lstm.bias (4E,)                   agent_encoder_lstm  cell.bias (4E,)   gates [i | f | c | o] in both
    map_encoder.{waypoint,lane_attributes,fusion}.* map_encoder_*  kernel (d_in, d_out) / bias
    agent_agent.attention.{query,key,value}.weight  agent_agent_attention  {query,key,value}_dense.kernel
        (E, H d)                                        (E, H, d)         reshape: head h = columns [h d, (h + 1) d)
    agent_agent.attention.{query,key,value}.bias    ... _dense.bias (H, d)  reshape
        (H d,)
    agent_agent.attention.output.weight (H d, E)    output_dense.kernel (H, d, E)   reshape
    agent_agent.attention.output.bias (E,)          output_dense.bias (E,)
    agent_map.attention.{query,key,value}.weight    agent_map_attention  {query,key,value}_kernel (E, M, E)  reshape
        (E, M E), .bias (M E,)                          _bias (M, E)
    {agent_agent,agent_map}.norm{1,2}.weight/.bias  LayerNormalization norm{1,2}  gamma / beta (E,)
    {agent_agent,agent_map}.ffn.{hidden,output}.*   ffn_hidden / ffn_output  kernel / bias
    {trajectory,score}_decoder.layers.{i}.*         {trajectory,score}_decoder_{i}  kernel / bias

Every reshape keeps the numbers' order (C order), so loading and reading back round-trips
bit for bit in float32. `variable_table` covers every Keras weight exactly once (checked),
so nothing can stay at Keras' initialisers unnoticed.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mmtp.spec import check_weights, parameter_shapes


def _dense(prefix: str, layer) -> dict:
    return {f"{prefix}.weight": layer.kernel, f"{prefix}.bias": layer.bias}


def _block(prefix: str, block) -> dict:
    return {
        f"{prefix}.norm1.weight": block.norm1.gamma, f"{prefix}.norm1.bias": block.norm1.beta,
        **_dense(f"{prefix}.ffn.hidden", block.hidden), **_dense(f"{prefix}.ffn.output", block.output_dense),
        f"{prefix}.norm2.weight": block.norm2.gamma, f"{prefix}.norm2.bias": block.norm2.beta,
    }


def variable_table(model) -> dict:
    """canonical name -> the Keras variable holding it, in canonical order (the model must be built)."""
    mha, mm = model.agent_attention, model.map_attention
    table = {
        "agent_encoder.conv.weight": model.conv.kernel, "agent_encoder.conv.bias": model.conv.bias,
        "agent_encoder.lstm.input_weight": model.lstm.cell.kernel,
        "agent_encoder.lstm.recurrent_weight": model.lstm.cell.recurrent_kernel,
        "agent_encoder.lstm.bias": model.lstm.cell.bias,
        **_dense("map_encoder.waypoint", model.waypoint),
        **_dense("map_encoder.lane_attributes", model.lane_attributes),
        **_dense("map_encoder.fusion", model.fusion),
        **_dense("agent_agent.attention.query", mha.query_dense),
        **_dense("agent_agent.attention.key", mha.key_dense),
        **_dense("agent_agent.attention.value", mha.value_dense),
        **_dense("agent_agent.attention.output", mha.output_dense),
        **_block("agent_agent", model.agent_block),
        "agent_map.attention.query.weight": mm.query_kernel, "agent_map.attention.query.bias": mm.query_bias,
        "agent_map.attention.key.weight": mm.key_kernel, "agent_map.attention.key.bias": mm.key_bias,
        "agent_map.attention.value.weight": mm.value_kernel, "agent_map.attention.value.bias": mm.value_bias,
        **_block("agent_map", model.map_block),
    }
    for name, stack in (("trajectory_decoder", model.trajectory_decoder), ("score_decoder", model.score_decoder)):
        for i, layer in enumerate(stack):
            table.update(_dense(f"{name}.layers.{i}", layer))
    order = parameter_shapes(model.config)
    if set(table) != set(order):
        raise ValueError(f"keras port: its table names {sorted(set(table) ^ set(order))} differently from "
                         "the canonical format")
    covered = {id(v) for v in table.values()}
    missed = [v.path for v in model.weights if id(v) not in covered]
    if missed or len(covered) != len(table):
        raise ValueError(f"keras port: weights not covered exactly once by the canonical table: {missed}")
    return {name: table[name] for name in order}


def load_canonical(model, weights: Mapping[str, np.ndarray]) -> None:
    """Assign canonical weights to a built Keras port (cast to its dtype). Raises ValueError
    naming every missing, unexpected or wrongly shaped entry, and values the dtype cannot hold."""
    check_weights(weights, model.config)
    table = variable_table(model)
    overflow = []
    staged = {}
    for name, variable in table.items():
        with np.errstate(over="ignore"):
            value = np.asarray(weights[name], dtype=np.float64).astype(variable.dtype)
        if not np.all(np.isfinite(value)):
            overflow.append(name)
        staged[name] = value.reshape(tuple(variable.shape))  # (E, H d) -> (E, H, d) and the like; C order
    if overflow:
        raise ValueError(f"weights: values too large for the Keras model's dtype in {overflow}")
    for name, variable in table.items():
        if variable._value is None:  # built by build_model(initialize=False): no value yet (Keras internals)
            variable._initialize(staged[name])
        else:
            variable.assign(staged[name])


def canonical_weights(model) -> dict[str, np.ndarray]:
    """The Keras port's weights in the canonical format (its dtype), in canonical order."""
    shapes = parameter_shapes(model.config)
    return {name: np.asarray(variable.numpy()).reshape(shapes[name]) for name, variable in variable_table(model).items()}


__all__ = ["canonical_weights", "load_canonical", "variable_table"]
