"""The bridge: canonical weights <-> state_dict, weight files, and parameter counts."""

from __future__ import annotations

import io
import re
import subprocess
import sys
from contextlib import redirect_stdout

import numpy as np
import pytest
import torch

from mmtp.spec import PAPER_PARAMETER_COUNT, Config, count_by_layer, init_weights, parameter_shapes, save_weights, small_config
from mmtp.torch_impl import MultiModalTransformer, canonical_to_state_dict, state_dict_to_canonical

CONFIGS = {"small": small_config(), "paper": Config()}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64], ids=["float32", "float64"])
@pytest.mark.parametrize("name", ["small", "paper"])
def test_torch_to_canonical_to_torch_is_bit_identical(name, dtype):
    config = CONFIGS[name]
    torch.manual_seed(0)
    model = MultiModalTransformer(config).to(dtype)  # torch's own random initialisation
    canonical = model.canonical_weights()
    assert list(canonical) == list(parameter_shapes(config))
    for key, value in canonical.items():
        assert value.shape == parameter_shapes(config)[key] and value.dtype == np.dtype(str(dtype)[6:]), key
    other = MultiModalTransformer(config).to(dtype).load_canonical(canonical)
    before, after = model.state_dict(), other.state_dict()
    assert list(before) == list(after)
    for key in before:
        assert torch.equal(before[key], after[key]), key
    # and the module-level functions agree with the methods
    again = canonical_to_state_dict(state_dict_to_canonical(before, config), config)
    for key in before:
        assert torch.equal(before[key], again[key]), key


def test_canonical_to_torch_to_canonical_is_bit_identical():
    config = small_config()
    weights = init_weights(config, seed=7)
    back = MultiModalTransformer(config).double().load_canonical(weights).canonical_weights()
    assert list(back) == list(weights)
    for key in weights:
        assert back[key].dtype == np.float64 and np.array_equal(back[key], weights[key]), key


def test_layouts_are_the_documented_transposes():
    config = small_config()
    weights = init_weights(config, seed=1)
    state = canonical_to_state_dict(weights, config)
    assert torch.equal(state["agent_encoder.conv.weight"],
                       torch.from_numpy(weights["agent_encoder.conv.weight"].transpose(2, 1, 0)))
    assert torch.equal(state["agent_encoder.lstm.weight_ih"],
                       torch.from_numpy(weights["agent_encoder.lstm.input_weight"].T))
    assert torch.equal(state["agent_encoder.lstm.weight_hh"],
                       torch.from_numpy(weights["agent_encoder.lstm.recurrent_weight"].T))
    assert torch.equal(state["agent_map.attention.key.weight"], torch.from_numpy(weights["agent_map.attention.key.weight"].T))
    assert torch.equal(state["agent_encoder.lstm.bias"], torch.from_numpy(weights["agent_encoder.lstm.bias"]))
    model = MultiModalTransformer(config)
    assert set(state) == set(model.state_dict())


def test_load_errors_name_every_offending_entry():
    config = small_config()
    weights = init_weights(config, seed=0)
    bad = dict(weights)
    del bad["agent_map.attention.key.bias"], bad["score_decoder.layers.3.weight"]
    bad["agent_map.attention.kye.weight"] = bad.pop("agent_map.attention.key.weight")  # mislabelled
    bad["agent_encoder.conv.weight"] = weights["agent_encoder.conv.weight"].transpose(2, 1, 0)  # torch layout
    model = MultiModalTransformer(config)
    reference = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(ValueError) as info:
        model.load_canonical(bad)
    message = str(info.value)
    for name in ("agent_map.attention.key.bias", "score_decoder.layers.3.weight", "agent_map.attention.key.weight",
                 "agent_map.attention.kye.weight", "agent_encoder.conv.weight"):
        assert name in message, name
    assert "missing 3" in message and "unexpected 1" in message and "wrong shape 1" in message
    assert "expected (3, 5, 6), got (6, 5, 3)" in message
    for key, value in model.state_dict().items():  # a failed load changes nothing
        assert torch.equal(value, reference[key]), key


def test_non_finite_and_non_float_weights_are_refused():
    config = small_config()
    weights = init_weights(config, seed=0)
    model = MultiModalTransformer(config)
    nan = dict(weights, **{"map_encoder.fusion.bias": np.full_like(weights["map_encoder.fusion.bias"], np.nan)})
    with pytest.raises(ValueError, match=r"non-finite values in \['map_encoder.fusion.bias'\]"):
        model.load_canonical(nan)
    ints = dict(weights, **{"map_encoder.fusion.bias": np.zeros(weights["map_encoder.fusion.bias"].shape, int)})
    with pytest.raises(ValueError, match="not float.*map_encoder.fusion.bias"):
        model.load_canonical(ints)


def test_state_dict_errors_name_torch_entries():
    config = small_config()
    state = MultiModalTransformer(config).state_dict()
    del state["agent_encoder.lstm.weight_hh"]
    state["agent_encoder.lstm.bias_hh"] = torch.zeros(4 * config.embed_dim)  # an nn.LSTM-style extra bias
    state["agent_agent.attention.output.weight"] = state["agent_agent.attention.output.weight"].t()
    with pytest.raises(ValueError) as info:
        state_dict_to_canonical(state, config)
    message = str(info.value)
    assert "missing 1: ['agent_encoder.lstm.weight_hh']" in message
    assert "unexpected 1: ['agent_encoder.lstm.bias_hh']" in message
    assert "agent_agent.attention.output.weight: expected (16, 10), got (10, 16)" in message


def test_weight_files_round_trip_and_bad_files_are_named(tmp_path):
    config = small_config()
    weights = init_weights(config, seed=4)
    path = tmp_path / "weights.npz"
    save_weights(path, weights, config)
    model = MultiModalTransformer.from_weights_file(path, dtype=torch.float64)
    assert model.config == config
    for key, value in model.canonical_weights().items():
        assert np.array_equal(value, weights[key]), key
    saved = tmp_path / "saved.npz"
    model.save_weights(saved)
    again = MultiModalTransformer.from_weights_file(saved, dtype=torch.float64)
    for key, value in again.state_dict().items():
        assert torch.equal(value, model.state_dict()[key]), key

    with np.load(path, allow_pickle=False) as archive:
        entries = {k: archive[k] for k in archive.files}
    truncated = {k: v for k, v in entries.items() if not k.startswith("trajectory_decoder.layers.3")}
    np.savez(tmp_path / "truncated.npz", **truncated)
    with pytest.raises(ValueError) as info:
        MultiModalTransformer.from_weights_file(tmp_path / "truncated.npz")
    assert "trajectory_decoder.layers.3.weight" in str(info.value) and "trajectory_decoder.layers.3.bias" in str(info.value)

    mislabelled = dict(entries)
    mislabelled["map_encoder.lane_attribute.weight"] = mislabelled.pop("map_encoder.lane_attributes.weight")
    np.savez(tmp_path / "mislabelled.npz", **mislabelled)
    with pytest.raises(ValueError) as info:
        MultiModalTransformer.from_weights_file(tmp_path / "mislabelled.npz")
    assert "missing 1: ['map_encoder.lane_attributes.weight']" in str(info.value)
    assert "unexpected 1: ['map_encoder.lane_attribute.weight']" in str(info.value)

    torn = tmp_path / "torn.npz"
    torn.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # a file cut short on disk
    with pytest.raises(ValueError, match="torn.npz"):
        MultiModalTransformer.from_weights_file(torn)
    empty = tmp_path / "empty.npz"
    empty.write_bytes(b"")  # np.load raises EOFError here
    with pytest.raises(ValueError, match="empty.npz"):
        MultiModalTransformer.from_weights_file(empty)

    with pytest.raises(ValueError, match="differs from the one given"):
        MultiModalTransformer.from_weights_file(path, config=Config())


@pytest.mark.parametrize("name", ["small", "paper"])
def test_parameter_counts_match_the_reference(name):
    config = CONFIGS[name]
    model = MultiModalTransformer(config)
    counts = model.parameter_counts()
    expected = count_by_layer(parameter_shapes(config))
    assert list(counts.items()) == list(expected.items())
    assert sum(counts.values()) == sum(p.numel() for p in model.parameters())
    if name == "paper":
        assert sum(counts.values()) == PAPER_PARAMETER_COUNT == 6_328_125


def test_parameter_counts_refuse_a_module_with_extra_parameters():
    model = MultiModalTransformer(small_config())
    model.agent_encoder.lstm.bias_hh = torch.nn.Parameter(torch.zeros(4))
    with pytest.raises(ValueError, match=r"unexpected 1: \['agent_encoder.lstm.bias_hh'\]"):
        model.parameter_counts()


def test_cli_params_counts_the_torch_model():
    from mmtp.cli import main

    outputs = {}
    for impl in ("reference", "torch"):
        buffer = io.StringIO()
        with redirect_stdout(buffer):
            assert main(["params", "--impl", impl]) == 0
        outputs[impl] = buffer.getvalue()
    assert "(torch: matches the paper's 6,328,125)" in outputs["torch"]
    table = {impl: re.sub(r"\(\w+: ", "(", text) for impl, text in outputs.items()}
    assert table["torch"] == table["reference"]


def test_importing_the_reference_never_imports_torch():
    code = ("import sys, mmtp, mmtp.reference, mmtp.params, mmtp.cli; "
            "mmtp.cli.build_parser(); assert 'torch' not in sys.modules, 'torch was imported'")
    subprocess.run([sys.executable, "-c", code], check=True)
