"""The configuration, the canonical weight format and the parameter count."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mmtp.cli import main
from mmtp.spec import PAPER_PARAMETER_COUNT, Config, check_weights, count_by_layer, init_weights, load_weights, parameter_count, parameter_shapes, save_weights, small_config


def paper_count_from_the_architecture(c: Config) -> int:
    """The parameter count written out layer by layer from the paper's description."""
    def dense(i, o):
        return i * o + o

    e = c.embed_dim
    conv = c.conv_kernel * c.agent_state_dim * c.conv_channels + c.conv_channels
    lstm = 4 * e * (c.conv_channels + e) + 4 * e  # one bias vector
    map_enc = dense(3, c.waypoint_hidden) + dense(7, c.lane_attribute_hidden) + dense(
        2 * c.waypoint_hidden + c.lane_attribute_hidden, e)
    block = 2 * 2 * e + dense(e, c.ffn_dim) + dense(c.ffn_dim, e)
    agent_agent = 3 * dense(e, c.num_heads * c.head_dim) + dense(c.num_heads * c.head_dim, e) + block
    agent_map = 3 * dense(e, c.num_modes * e) + block
    widths = [3 * e, *c.decoder_hidden]
    hidden = sum(dense(a, b) for a, b in zip(widths[:-1], widths[1:]))
    decoders = 2 * hidden + dense(widths[-1], 2 * c.future_steps) + dense(widths[-1], 1)
    return conv + lstm + map_enc + agent_agent + agent_map + decoders


def test_default_config_has_the_papers_parameter_count():
    assert paper_count_from_the_architecture(Config()) == PAPER_PARAMETER_COUNT == 6_328_125
    assert parameter_count(Config()) == PAPER_PARAMETER_COUNT


def test_count_by_layer_covers_every_parameter():
    shapes = parameter_shapes(small_config())
    counts = count_by_layer(shapes)
    assert sum(counts.values()) == sum(int(np.prod(s)) for s in shapes.values())
    assert counts["agent_encoder.lstm"] == sum(int(np.prod(shapes[f"agent_encoder.lstm.{n}"]))
                                               for n in ("input_weight", "recurrent_weight", "bias"))


def test_config_json_round_trip_and_errors():
    c = small_config()
    assert Config.from_json(c.to_json()) == c
    assert json.loads(Config().to_json())["decoder_hidden"] == [768, 512, 128]
    with pytest.raises(ValueError, match="unknown fields \\['heads'\\]"):
        Config.from_dict({"heads": 6})
    with pytest.raises(ValueError, match="embed_dim"):
        Config(embed_dim=0)
    with pytest.raises(ValueError, match="conv_kernel"):
        Config(conv_kernel=25)
    with pytest.raises(ValueError, match="dropout"):
        Config(dropout=1.5)
    with pytest.raises(Exception):
        Config().embed_dim = 3  # frozen


def test_init_weights_is_deterministic_and_seed_dependent():
    c = small_config()
    a, b, d = init_weights(c, 7), init_weights(c, 7), init_weights(c, 8)
    assert list(a) == list(parameter_shapes(c))
    assert all(np.array_equal(a[k], b[k]) for k in a)
    assert not any(np.array_equal(a[k], d[k]) for k in a)
    assert all(np.any(a[k] != 0) for k in a)  # no all-zero bias hides a bias bug
    with pytest.raises(ValueError, match="seed"):
        init_weights(c, -1)


def test_weight_file_round_trip(tmp_path):
    c = small_config()
    w = init_weights(c, 3)
    save_weights(tmp_path / "w.npz", w, c)
    loaded, config = load_weights(tmp_path / "w.npz")
    assert config == c
    assert list(loaded) == list(w) and all(np.array_equal(loaded[k], w[k]) for k in w)
    with pytest.raises(ValueError, match="configuration differs"):
        load_weights(tmp_path / "w.npz", Config())


def test_truncated_and_mislabelled_files_name_the_offending_entries(tmp_path):
    c = small_config()
    w = init_weights(c, 3)
    arrays = dict(w)
    del arrays["score_decoder.layers.3.bias"]
    arrays["decoder.extra"] = np.zeros(2)
    arrays["agent_encoder.conv.weight"] = np.zeros((1, 2, 3))
    np.savez(tmp_path / "bad.npz", __format__=np.array("mmtp-weights/1"), __config__=np.array(c.to_json()), **arrays)
    with pytest.raises(ValueError) as info:
        load_weights(tmp_path / "bad.npz")
    text = str(info.value)
    for fragment in ("missing 1: ['score_decoder.layers.3.bias']", "unexpected 1: ['decoder.extra']",
                     "agent_encoder.conv.weight: expected (3, 5, 6), got (1, 2, 3)"):
        assert fragment in text
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable .npz"):
        load_weights(tmp_path / "junk.npz")
    np.savez(tmp_path / "noformat.npz", **w)
    with pytest.raises(ValueError, match="__format__"):
        load_weights(tmp_path / "noformat.npz")


def test_object_arrays_are_never_unpickled(tmp_path):
    c = small_config()
    w = {k: v for k, v in init_weights(c, 0).items()}
    w["agent_encoder.conv.bias"] = np.array([object()] * 6, dtype=object)
    np.savez(tmp_path / "pickled.npz", __format__=np.array("mmtp-weights/1"), __config__=np.array(c.to_json()), **w)
    with pytest.raises(ValueError, match="would need pickle"):
        load_weights(tmp_path / "pickled.npz")


def test_check_weights_refuses_non_finite_values():
    c = small_config()
    w = init_weights(c, 0)
    w["map_encoder.fusion.bias"] = w["map_encoder.fusion.bias"] * np.nan
    with pytest.raises(ValueError, match="non-finite values in \\['map_encoder.fusion.bias'\\]"):
        check_weights(w, c)


def test_params_command_prints_layers_and_total(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    assert "agent_encoder.lstm" in out and "328,704" in out
    assert "total" in out and "6,328,125" in out and "matches the paper" in out


def test_params_command_reads_a_config_file(tmp_path, capsys):
    path = tmp_path / "small.json"
    path.write_text(small_config().to_json())
    assert main(["params", "--config", str(path)]) == 0
    assert f"{parameter_count(small_config()):,}" in capsys.readouterr().out


def test_importing_the_reference_never_imports_torch():
    code = "import sys, mmtp.reference, mmtp.reference.layers, mmtp.reference.model; print('torch' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"


def test_a_truncated_weight_file_is_an_error_not_a_traceback(tmp_path):
    c = small_config()
    save_weights(tmp_path / "w.npz", init_weights(c, 0), c)
    data = (tmp_path / "w.npz").read_bytes()
    for cut in (len(data) // 2, len(data) - 30):
        (tmp_path / "torn.npz").write_bytes(data[:cut])
        with pytest.raises(ValueError, match="torn.npz"):
            load_weights(tmp_path / "torn.npz")


def test_every_single_byte_corruption_is_a_value_error_or_loads_cleanly(tmp_path):
    """Flip bytes all over a small weight file: each read either succeeds or is a ValueError
    naming the file (a fuzz over header, directory and data bytes)."""
    c = small_config()
    save_weights(tmp_path / "w.npz", init_weights(c, 0), c)
    data = bytearray((tmp_path / "w.npz").read_bytes())
    rng = np.random.default_rng(0)
    positions = np.unique(np.concatenate([np.arange(0, 200), np.arange(len(data) - 400, len(data)),
                                          rng.integers(0, len(data), 400)]))
    target = tmp_path / "flipped.npz"
    outcomes = {"loaded": 0, "refused": 0}
    for pos in positions:
        damaged = bytearray(data)
        damaged[pos] ^= 0xFF
        target.write_bytes(bytes(damaged))
        try:
            load_weights(target)
            outcomes["loaded"] += 1
        except ValueError as exc:
            assert "flipped.npz" in str(exc) or "do not match" in str(exc) or "non-finite" in str(exc), str(exc)
            outcomes["refused"] += 1
    assert outcomes["refused"] > 0
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(ValueError, match="empty.npz"):
        load_weights(tmp_path / "empty.npz")


def test_the_readmes_alternative_sizes_also_give_the_papers_count():
    """docs/model.md: conv 192 x 3, head width 128, waypoint 64, lane 128, decoders (768, 768, 256)."""
    alternative = Config(conv_channels=192, conv_kernel=3, head_dim=128, waypoint_hidden=64,
                         lane_attribute_hidden=128, decoder_hidden=(768, 768, 256))
    assert paper_count_from_the_architecture(alternative) == PAPER_PARAMETER_COUNT
    assert parameter_count(alternative) == PAPER_PARAMETER_COUNT


@pytest.mark.parametrize("dtype", [complex, str, bool, object])
def test_check_weights_names_entries_that_are_not_real_numbers(dtype):
    c = small_config()
    w = init_weights(c, 0)
    w["map_encoder.fusion.bias"] = w["map_encoder.fusion.bias"].astype(dtype)
    with np.errstate(all="raise"):
        with pytest.raises(ValueError, match="not real numbers: \\['map_encoder.fusion.bias"):
            check_weights(w, c)


def test_boolean_seeds_and_counts_are_refused():
    with pytest.raises(ValueError, match="seed"):
        init_weights(small_config(), True)
    with pytest.raises(ValueError, match="max_neighbours"):
        Config(max_neighbours=True)
