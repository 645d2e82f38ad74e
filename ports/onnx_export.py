"""The torch model as an ONNX graph: `mmtp export onnx OUT.onnx`.

    export_onnx(weights, config, path)      write OUT.onnx (float32, opset 18)

The graph is `mmtp.torch_impl.MultiModalTransformer` in eval mode (dropout off), traced by
torch's dynamo exporter (`torch.onnx.export(..., dynamo=True)`, i.e. `torch.export` then
ONNX). Its signature:

    inputs   agents (B, N, T_h, S) float32     agents_mask (B, N) bool
             lanes (B, L, W, D) float32        lane_attributes (B, L, A) int64
             lanes_mask (B, L) bool
    outputs  trajectories (B, M, T_f, 2), probabilities (B, M), scores (B, M),
             agent_attention (B, H, N), map_attention (B, M, L, W), and the named
             intermediates agent_features, waypoint_features, interaction, map_heads,
             mode_features, decoder_input (`mmtp.spec.INTERMEDIATE_KEYS`), all float32

B, N, L and W are dynamic axes (named so in the graph); L may be 0. The masks are inputs:
padded slots may hold anything (the graph zeroes them, as the torch model does). T_h, S, D,
A and the sizes of the configuration are fixed. The configuration's JSON is stored in the
model's metadata (`mmtp.config`), with the canonical weight format's name (`mmtp.format`).

The weights are the graph's initializers, one per torch parameter, named `model.<torch
name>` (`ports.onnx_weights` maps canonical weights onto them without torch), so one
exported graph serves any weights of the same configuration.

The graph holds tensors only: no sequence type, so it runs on runtimes that have none
(`remove_sequence_operators`: torch's exporter writes the LSTM's `chunk` of its gates as
`SplitToSequence` + `SequenceAt`; each becomes a `Slice`). Every operator it uses is in
`OPERATOR_SET` (ONNX's default domain, opset 18), which docs/ports.md lists.

This module imports torch (and onnxscript, which the dynamo exporter needs).
"""

from __future__ import annotations

import io
import logging
import os
import warnings
from collections.abc import Mapping

import numpy as np

from mmtp.spec import INPUT_KEYS, INTERMEDIATE_KEYS, OUTPUT_KEYS, Config, check_weights
from mmtp.spec.files import write_bytes

ONNX_OUTPUTS = OUTPUT_KEYS + INTERMEDIATE_KEYS  # the graph's outputs, in order
OPSET = 18
CONFIG_KEY = "mmtp.config"  # metadata: the configuration's JSON
FORMAT_KEY = "mmtp.format"
FORMAT = "mmtp-onnx/1"
# Free axes of the inputs: (input, axis) -> name in the graph.
DYNAMIC_AXES = {
    "agents": {0: "B", 1: "N"},
    "agents_mask": {0: "B", 1: "N"},
    "lanes": {0: "B", 1: "L", 2: "W"},
    "lane_attributes": {0: "B", 1: "L"},
    "lanes_mask": {0: "B", 1: "L"},
}
_MAX_DIM = 1 << 20

# Every operator the exported graph may contain (ONNX's default domain, opset 18): plain
# tensor operations, no sequence, optional or control-flow operator. docs/ports.md lists them.
OPERATOR_SET = frozenset({
    "Add", "And", "Cast", "CastLike", "Concat", "Constant", "ConstantOfShape", "Conv", "Div", "Einsum", "Elu",
    "Equal", "Exp", "Expand", "Gather", "Gemm", "Greater", "Identity", "IsInf", "IsNaN", "LayerNormalization",
    "MatMul", "Mul", "Not", "Range", "ReduceMax", "ReduceSum", "Reshape", "Shape", "Sigmoid", "Slice", "Softmax",
    "Squeeze", "Sub", "Tanh", "Transpose", "Unsqueeze", "Where",
})
SEQUENCE_OPERATORS = frozenset({
    "SequenceAt", "SequenceConstruct", "SequenceEmpty", "SequenceErase", "SequenceInsert", "SequenceLength",
    "SequenceMap", "SplitToSequence", "ConcatFromSequence",
})


def _module(weights: Mapping[str, np.ndarray], config: Config):
    """The torch model with positional inputs and a tuple of outputs (what ONNX needs)."""
    import torch

    from mmtp.torch_impl import MultiModalTransformer

    class Exported(torch.nn.Module):
        def __init__(self, model: MultiModalTransformer):
            super().__init__()
            self.model = model  # initializers are named "model.<torch name>"

        def forward(self, agents, agents_mask, lanes, lane_attributes, lanes_mask):
            out = self.model(agents, agents_mask, lanes, lane_attributes, lanes_mask)
            return tuple(out[k] for k in ONNX_OUTPUTS)

    model = MultiModalTransformer(config, attention="fast").to(torch.float32)
    return Exported(model.load_canonical(weights).eval()).eval()


def _example_inputs(config: Config):
    """A small valid batch of distinct free sizes (B 2, N 3, L 2, W 2), so that no dynamic axis
    is specialised on a coincidence with another."""
    import torch

    b, n, l, w = 2, 3, 2, 2
    agents = torch.zeros((b, n, config.history_steps, config.agent_state_dim))
    lanes = torch.zeros((b, l, w, config.waypoint_dim))
    return (agents, torch.ones((b, n), dtype=torch.bool), lanes,
            torch.zeros((b, l, len(config.lane_attribute_classes)), dtype=torch.int64),
            torch.ones((b, l), dtype=torch.bool))


def export_onnx_bytes(weights: Mapping[str, np.ndarray], config: Config) -> bytes:
    """The serialised ONNX model (see the module docstring) for these canonical weights."""
    import onnx
    import torch

    if not isinstance(config, Config):
        raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
    check_weights(weights, config)
    # the exporter logs a warning per torchvision operator it cannot register (none is used here)
    logging.getLogger("torch.onnx._internal.exporter._registration").setLevel(logging.ERROR)
    module = _module(weights, config)
    dims = {name: torch.export.Dim(name, min=0 if name == "L" else 1, max=_MAX_DIM) for name in ("B", "N", "L", "W")}
    dynamic = {key: {axis: dims[name] for axis, name in axes.items()} for key, axes in DYNAMIC_AXES.items()}
    with warnings.catch_warnings():  # not under no_grad: parameters would become folded constants
        warnings.simplefilter("ignore")  # the exporter's deprecation and rename chatter
        program = torch.onnx.export(module, _example_inputs(config), dynamo=True, opset_version=OPSET,
                                    input_names=list(INPUT_KEYS), output_names=list(ONNX_OUTPUTS),
                                    dynamic_shapes=dynamic, verbose=False, optimize=False)
    proto = program.model_proto
    remove_sequence_operators(proto)
    for key, value in ((CONFIG_KEY, config.to_json()), (FORMAT_KEY, FORMAT)):
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    proto.producer_name = "mmtp"
    buffer = io.BytesIO()
    onnx.save_model(proto, buffer)
    return buffer.getvalue()


def _constant_ints(model, name: str) -> list[int] | None:
    """The integer values of `name` if a Constant node or an initializer holds them, else None."""
    from onnx import numpy_helper

    for node in model.graph.node:
        if node.op_type == "Constant" and list(node.output) == [name]:
            value = next((a for a in node.attribute if a.name == "value"), None)
            return None if value is None else numpy_helper.to_array(value.t).astype(np.int64).reshape(-1).tolist()
    for init in model.graph.initializer:
        if init.name == name:
            return numpy_helper.to_array(init).astype(np.int64).reshape(-1).tolist()
    return None


def remove_sequence_operators(model) -> None:
    """Rewrite, in place, every `SplitToSequence(x, split)` whose every use is a `SequenceAt`
    at a constant position k into one `Slice` per use: piece k of x along the axis, from
    the sum of the sizes before it (split a scalar s: every piece s long, the last possibly
    shorter, as Slice clips). The graph then holds no sequence-typed value. Anything else
    that makes or takes a sequence is refused (ValueError), never exported silently."""
    from onnx import helper

    graph = model.graph
    consumers: dict[str, list] = {}
    for node in graph.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    replaced, new_nodes, fed = set(), {}, set()
    for node in graph.node:
        if node.op_type != "SplitToSequence":
            continue
        attributes = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        axis, keepdims = int(attributes.get("axis", 0)), int(attributes.get("keepdims", 1))
        sizes = _constant_ints(model, node.input[1]) if len(node.input) > 1 and node.input[1] else None
        uses = consumers.get(node.output[0], [])
        if sizes is None or not keepdims or not uses or any(u.op_type != "SequenceAt" for u in uses):
            raise ValueError(f"ONNX export: cannot rewrite {node.name!r} ({node.op_type}) without sequences: "
                             "expected a constant split, keepdims and only SequenceAt uses")
        for use in uses:
            position = _constant_ints(model, use.input[1])
            if position is None or len(position) != 1 or position[0] < 0:
                raise ValueError(f"ONNX export: {use.name!r} takes a sequence at a position that is not a constant "
                                 ">= 0")
            k = position[0]
            start, end = (k * sizes[0], (k + 1) * sizes[0]) if len(sizes) == 1 else (sum(sizes[:k]), sum(sizes[:k + 1]))
            base = use.output[0]  # a value name: unique in the graph (node names may be empty)
            names = [f"{base}_slice_{part}" for part in ("starts", "ends", "axes")]
            constants = [helper.make_node("Constant", [], [n], name=n, value=helper.make_tensor(n, 7, [1], [v]))
                         for n, v in zip(names, (start, end, axis))]
            new_nodes[id(use)] = constants + [helper.make_node("Slice", [node.input[0], *names], list(use.output),
                                                               name=f"{base}_slice")]
            replaced.add(id(use))
            fed.add(use.input[1])
        replaced.add(id(node))
        fed.add(node.input[1])
    rewritten = []
    for node in graph.node:
        if id(node) in new_nodes:
            rewritten.extend(new_nodes[id(node)])
        elif id(node) not in replaced:
            rewritten.append(node)
    used = {name for node in rewritten for name in node.input} | {o.name for o in graph.output}
    rewritten = [n for n in rewritten  # the constants that fed only the removed nodes go too
                 if not (n.op_type == "Constant" and set(n.output) <= fed and not set(n.output) & used)]
    left = sorted({n.op_type for n in rewritten} & SEQUENCE_OPERATORS)
    if left:
        raise ValueError(f"ONNX export: sequence operators left in the graph: {left}")
    del graph.node[:]
    graph.node.extend(rewritten)
    kept = [v for v in graph.value_info if not v.type.HasField("sequence_type")]
    del graph.value_info[:]
    graph.value_info.extend(kept)


def export_onnx(weights: Mapping[str, np.ndarray], config: Config, path: str | os.PathLike) -> None:
    """Write the ONNX model for these canonical weights to `path` (one file, weights inside)."""
    write_bytes(path, export_onnx_bytes(weights, config), what="ONNX model")


__all__ = ["CONFIG_KEY", "DYNAMIC_AXES", "FORMAT", "FORMAT_KEY", "ONNX_OUTPUTS", "OPERATOR_SET", "OPSET",
           "SEQUENCE_OPERATORS", "export_onnx", "export_onnx_bytes", "remove_sequence_operators"]
