"""The ONNX port: `mmtp export onnx` writes a graph with dynamic B, N, L, W, masks as inputs and
both attention maps as outputs; canonical weights map onto its initializers exactly as the
torch bridge does; under onnxruntime it agrees with the reference at shapes other than the
export's (L = 0 included); and a freshly exported golden vector set passes.

Exporting takes ~15 s of CPU per configuration, so each is exported once per module."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")  # the `ports` extra (CI installs it with `dev`)
pytest.importorskip("onnxruntime")

from mmtp.cli import main as mmtp_main  # noqa: E402
from mmtp.conformance.adapters.onnx import OnnxAdapter  # noqa: E402
from mmtp.conformance.batches import build_batch  # noqa: E402
from mmtp.conformance.vectors.check import check_vectors  # noqa: E402
from mmtp.conformance.vectors.export import export_vectors  # noqa: E402
from mmtp.ports.onnx_export import CONFIG_KEY, ONNX_OUTPUTS, export_onnx  # noqa: E402
from mmtp.ports.onnx_weights import initializer_name, stored_config, to_initializers, with_weights  # noqa: E402
from mmtp.reference import forward  # noqa: E402
from mmtp.spec import INPUT_KEYS, init_weights, parameter_shapes, small_config  # noqa: E402

TOL = {"atol": 2e-5, "rtol": 2e-4}  # the suite's float32 'reference' default (conformance/tolerances.py)
pytestmark = [pytest.mark.slow,  # the ONNX export: minutes of CPU
              pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning")]


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> dict:
    """{configuration JSON: path}: the small configuration through the CLI, its K = 1 variant
    (the vector set's second group) through `export_onnx`."""
    folder = tmp_path_factory.mktemp("onnx")
    main = folder / "small.onnx"
    assert mmtp_main(["export", "onnx", str(main), "--config", "small", "--seed", "2"]) == 0
    k1 = small_config().replace(num_modes=1)
    export_onnx(init_weights(k1, 0), k1, folder / "k1.onnx")
    return {small_config().to_json(): main, k1.to_json(): folder / "k1.onnx"}


def test_graph_signature_dynamic_axes_and_metadata(exported):
    model = onnx.load(exported[small_config().to_json()])
    inputs = {i.name: [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim] for i in model.graph.input}
    c = small_config()
    assert inputs == {"agents": ["B", "N", c.history_steps, c.agent_state_dim], "agents_mask": ["B", "N"],
                      "lanes": ["B", "L", "W", c.waypoint_dim], "lane_attributes": ["B", "L", 3],
                      "lanes_mask": ["B", "L"]}
    outputs = {o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in model.graph.output}
    assert list(outputs) == list(ONNX_OUTPUTS)
    assert outputs["agent_attention"][1:] == [c.num_heads, "N"] and outputs["map_attention"][2:] == ["L", "W"]
    assert stored_config(model) == c
    assert CONFIG_KEY in {p.key for p in model.metadata_props}
    assert {i.name for i in model.graph.input} == set(INPUT_KEYS)


def test_initializers_are_the_torch_parameters_in_the_bridge_layout(exported):
    torch = pytest.importorskip("torch")
    from mmtp.torch_impl.bridge import canonical_to_state_dict

    c = small_config()
    weights = init_weights(c, 2)  # the seed the CLI exported
    model = onnx.load(exported[c.to_json()])
    stored = {i.name: onnx.numpy_helper.to_array(i) for i in model.graph.initializer}
    mapped = to_initializers(weights, c)
    state = canonical_to_state_dict(weights, c)  # the torch bridge: an independent statement of the layouts
    assert set(stored) == set(mapped) == {initializer_name(n) for n in parameter_shapes(c)}
    for torch_name, tensor in state.items():
        expected = tensor.to(torch.float32).numpy()
        assert np.array_equal(mapped["model." + torch_name], expected), torch_name
        assert np.array_equal(stored["model." + torch_name], expected), torch_name


def test_another_configurations_graph_is_refused(exported):
    model = onnx.load(exported[small_config().to_json()])
    other = small_config().replace(embed_dim=8)
    with pytest.raises(ValueError, match="initializers do not match"):
        with_weights(model, init_weights(other, 0), other)
    with pytest.raises(ValueError, match="exported for another configuration"):
        OnnxAdapter(other, model_path=exported[small_config().to_json()])


@pytest.mark.parametrize("sizes", [dict(batch_size=5, num_agents=7, num_lanes=9, waypoints=6),
                                   dict(batch_size=1, num_agents=1, num_lanes=0, waypoints=4)],
                         ids=["other-shapes", "target-alone-no-lanes"])
def test_onnxruntime_agrees_with_the_reference_at_other_shapes(exported, sizes):
    c = small_config()
    adapter = OnnxAdapter(c, model_path=exported[c.to_json()])
    weights = init_weights(c, 1)  # not the exported ones: swapped in
    adapter.load_weights(weights)
    batch = build_batch(c, seed=4, **sizes)
    batch["agents"][~batch["agents_mask"]] = np.nan  # junk in padded slots
    batch["lanes"][~batch["lanes_mask"]] = -np.inf
    got = adapter.forward(batch)
    want = forward(weights, batch, c)
    for key, value in want.items():
        mask = {"agent_features": batch["agents_mask"], "waypoint_features": batch["lanes_mask"]}.get(key)
        a, e = (got[key], value) if mask is None else (got[key][mask], value[mask])
        assert a.shape == e.shape, key
        assert np.all(np.abs(a - e) <= TOL["atol"] + TOL["rtol"] * np.abs(e)), (key, np.abs(a - e).max())


def test_export_cli_refuses_bad_arguments(tmp_path, capsys):
    assert mmtp_main(["export", "onnx", str(tmp_path / "missing" / "m.onnx")]) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]  # argparse's usage, then the refusal naming the folder
    assert "m.onnx" in last and f"its folder {str(tmp_path / 'missing')!r} does not exist" in last
    from mmtp.spec import init_weights, save_weights, small_config

    weights = tmp_path / "w.npz"
    save_weights(weights, init_weights(small_config(), 0), small_config())
    assert mmtp_main(["export", "onnx", str(tmp_path / "m.onnx"), "--weights", str(weights), "--seed", "1"]) == 2
    assert "without --config and --seed" in capsys.readouterr().err


def test_exported_vector_set_passes_on_onnxruntime(exported, tmp_path):
    def factory(config):
        return OnnxAdapter(config, model_path=exported[config.to_json()])

    export_vectors(tmp_path / "set", small_config(), seed=0)  # then checked: the "exported then checked"
    report = check_vectors(tmp_path / "set", factory)
    assert report.exit_code == 0, report.table()
    assert report.dtype == "float32"
    passed = {r.output for r in report.rows if r.status == "passed"}
    assert {"forward.agent_attention", "forward.map_attention", "intermediate.decoder_input"} <= passed
    assert {r.case for r in report.rows if r.output == "forward.map_attention" and r.status == "passed"} >= {
        "no_lanes", "single_mode", "full_padding_junk"}


# ---- no sequence operators ------------------------------------------------------------------------

def test_the_graph_holds_tensors_only_and_the_documented_operators(exported):
    """No sequence operator and no sequence-typed value (runtimes without sequence types run it),
    and exactly the operator set docs/ports.md lists."""
    from pathlib import Path

    from mmtp.ports.onnx_export import OPERATOR_SET, SEQUENCE_OPERATORS

    for path in exported.values():
        model = onnx.load(path)
        used = {node.op_type for node in model.graph.node}
        assert not used & SEQUENCE_OPERATORS and used <= OPERATOR_SET, sorted(used - OPERATOR_SET)
        assert {node.domain for node in model.graph.node} <= {""}  # ONNX's default domain only
        inferred = onnx.shape_inference.infer_shapes(model)
        kinds = {v.type.WhichOneof("value") for v in [*inferred.graph.value_info, *model.graph.input,
                                                      *model.graph.output]}
        assert kinds == {"tensor_type"}
    docs = (Path(__file__).resolve().parents[1] / "docs" / "ports.md").read_text()
    listed = docs[docs.index("Operators (ONNX opset 18"):].split("\n\n")[0]
    import re

    assert set(re.findall(r"`(\w+)`", listed)) == set(OPERATOR_SET)


def _split_graph(position_from_input: bool = False):
    """x (2, 6) -> SplitToSequence by 2 along axis 1 -> SequenceAt 0, 2 -> their sum; the position
    of the second either a constant or (refused) a graph input."""
    from onnx import TensorProto, helper

    nodes = [helper.make_node("Constant", [], ["two"], value=helper.make_tensor("two", TensorProto.INT64, [], [2])),
             helper.make_node("SplitToSequence", ["x", "two"], ["seq"], axis=1),
             helper.make_node("Constant", [], ["p0"], value=helper.make_tensor("p0", TensorProto.INT64, [], [0])),
             helper.make_node("SequenceAt", ["seq", "p0"], ["a"])]
    inputs = [helper.make_tensor_value_info("x", TensorProto.FLOAT, [2, 6])]
    if position_from_input:
        inputs.append(helper.make_tensor_value_info("p2", TensorProto.INT64, []))
    else:
        nodes.append(helper.make_node("Constant", [], ["p2"], value=helper.make_tensor("p2", TensorProto.INT64, [],
                                                                                       [2])))
    nodes += [helper.make_node("SequenceAt", ["seq", "p2"], ["b"]), helper.make_node("Add", ["a", "b"], ["y"])]
    graph = helper.make_graph(nodes, "split", inputs, [helper.make_tensor_value_info("y", TensorProto.FLOAT, [2, 2])])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])


def test_remove_sequence_operators_keeps_the_function():
    from onnx.reference import ReferenceEvaluator

    from mmtp.ports.onnx_export import remove_sequence_operators

    model = _split_graph()
    x = np.arange(12, dtype=np.float32).reshape(2, 6)
    before = ReferenceEvaluator(model).run(None, {"x": x})[0]
    remove_sequence_operators(model)
    onnx.checker.check_model(model)
    assert {n.op_type for n in model.graph.node} == {"Constant", "Slice", "Add"}
    after = ReferenceEvaluator(model).run(None, {"x": x})[0]
    assert np.array_equal(after, before) and np.array_equal(after, x[:, 0:2] + x[:, 4:6])


def test_remove_sequence_operators_refuses_what_it_cannot_rewrite():
    from mmtp.ports.onnx_export import remove_sequence_operators

    with pytest.raises(ValueError, match="not a constant"):
        remove_sequence_operators(_split_graph(position_from_input=True))
