"""The Keras 3 port on the JAX backend, run by tests/test_ports_keras.py in a child process
(never in the main pytest process: JAX and a later fork do not mix). Keras counts the paper's
6,328,125 parameters; built with Keras' default arguments it is the default configuration;
canonical weights load and read back exactly; it agrees with the reference (exact shapes and
shape buckets); and a freshly exported golden vector set passes."""

from __future__ import annotations

import os

os.environ.setdefault("KERAS_BACKEND", "jax")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

keras = pytest.importorskip("keras")  # the `ports` extra (CI installs it with `dev`)

from mmtp.conformance.adapters.keras import KerasAdapter, pad_batch  # noqa: E402
from mmtp.conformance.batches import build_batch  # noqa: E402
from mmtp.conformance.vectors.check import check_vectors  # noqa: E402
from mmtp.conformance.vectors.export import export_vectors  # noqa: E402
from mmtp.ports.keras_model import _forget_deferred, build_model  # noqa: E402
from mmtp.ports.keras_weights import canonical_weights, load_canonical, variable_table  # noqa: E402
from mmtp.reference import forward  # noqa: E402
from mmtp.spec import (PAPER_PARAMETER_COUNT, Config, init_weights, parameter_count, parameter_shapes,  # noqa: E402
                       small_config)

TOL = {"atol": 2e-5, "rtol": 2e-4}  # the suite's float32 'reference' default (conformance/tolerances.py)


def test_keras_runs_on_jax():
    assert keras.backend.backend() == "jax"


def test_paper_configuration_counts_6_328_125_with_keras():
    model = build_model(Config(), initialize=False)
    assert model.count_params() == PAPER_PARAMETER_COUNT == 6_328_125
    small = build_model(small_config().replace(layer_norm_eps=1e-3), initialize=False)
    assert small.count_params() == parameter_count(small.config)


def _required(layer) -> dict:
    """The arguments a layer cannot do without (sizes, the paper's ELU, its name)."""
    cfg = layer.get_config()
    keys = {"Dense": ("units", "activation"), "Conv1D": ("filters", "kernel_size", "activation"),
            "LSTM": ("units",), "MultiHeadAttention": ("num_heads", "key_dim"), "LayerNormalization": ()}
    return {k: cfg[k] for k in keys[type(layer).__name__]} | {"name": cfg["name"]}


def test_built_with_keras_defaults_it_is_the_default_configuration():
    model = build_model(Config(), initialize=False)
    layers = [model.conv, model.lstm, model.waypoint, model.lane_attributes, model.fusion, model.agent_attention,
              *model.trajectory_decoder, *model.score_decoder]
    for block in (model.agent_block, model.map_block):
        layers += [block.norm1, block.hidden, block.output_dense, block.norm2]
    for layer in layers:  # every other argument is Keras' default
        fresh = type(layer)(**_required(layer))
        with keras.StatelessScope(initialize_variables=False):  # built alike (build fills in axes), no init
            fresh.build_from_config(layer.get_build_config())
        _forget_deferred(fresh.weights)
        assert layer.get_config() == fresh.get_config(), layer.name
    # and those defaults are the configuration's: epsilon, one LSTM bias, biased attention projections
    assert keras.layers.LayerNormalization().epsilon == Config().layer_norm_eps == 1e-3
    assert tuple(model.lstm.cell.bias.shape) == (4 * 256,)
    mha = model.agent_attention
    assert tuple(mha.key_dense.bias.shape) == (6, 256) and tuple(mha.query_dense.kernel.shape) == (256, 6, 256)
    assert mha.get_config()["num_heads"] == 6 and mha.get_config()["key_dim"] == 256


def test_another_layer_norm_epsilon_is_refused():
    with pytest.raises(ValueError, match="layer_norm_eps"):
        build_model(Config(layer_norm_eps=1e-5), initialize=False)


def test_canonical_weights_load_and_read_back_exactly():
    config = small_config().replace(layer_norm_eps=1e-3)
    model = build_model(config, initialize=False)
    weights = init_weights(config, 3)
    load_canonical(model, weights)
    back = canonical_weights(model)
    assert list(back) == list(parameter_shapes(config))
    for name, value in weights.items():
        assert np.array_equal(back[name], value.astype(np.float32)), name
    assert len(variable_table(model)) == len(model.weights)  # every Keras weight has a canonical name
    wrong = dict(weights)
    wrong["agent_map.attention.key.weight"] = np.zeros((3, 3))
    with pytest.raises(ValueError, match=r"agent_map\.attention\.key\.weight"):
        load_canonical(model, wrong)


@pytest.fixture(scope="module")
def small_batch():
    config = small_config().replace(layer_norm_eps=1e-3)
    batch = build_batch(config, batch_size=3, num_agents=4, num_lanes=6, seed=5)
    batch["agents"][~batch["agents_mask"]] = np.nan  # junk in padded slots: the port must ignore it
    batch["lanes"][~batch["lanes_mask"]] = np.inf
    batch["lane_attributes"][~batch["lanes_mask"]] = 2**40
    return config, batch


@pytest.mark.parametrize("bucket", [False, True], ids=["exact-shapes", "buckets"])
def test_keras_port_agrees_with_the_reference(small_batch, bucket):
    config, batch = small_batch
    weights = init_weights(config, 1)
    adapter = KerasAdapter(config, bucket=bucket)
    adapter.load_weights(weights)
    got = adapter.forward(batch)
    want = forward(weights, batch, config)
    for key, value in want.items():
        mask = {"agent_features": batch["agents_mask"], "waypoint_features": batch["lanes_mask"]}.get(key)
        a, e = (got[key], value) if mask is None else (got[key][mask], value[mask])
        assert a.shape == e.shape, key
        assert np.all(np.abs(a - e) <= TOL["atol"] + TOL["rtol"] * np.abs(e)), (key, np.abs(a - e).max())


def test_pad_batch_adds_only_masked_slots(small_batch):
    _, batch = small_batch
    padded = pad_batch({k: batch[k] for k in ("agents", "agents_mask", "lanes", "lane_attributes", "lanes_mask")},
                       (8, 16, 48))
    assert padded["agents"].shape[:2] == (8, 16) and padded["lanes"].shape[:2] == (8, 48)
    assert not padded["agents_mask"][:3, 4:].any() and not padded["lanes_mask"][:, 6:].any()
    assert padded["agents_mask"][3:, 0].all() and not padded["agents_mask"][3:, 1:].any()  # a target alone
    assert np.array_equal(padded["lane_attributes"][:3, :6], batch["lane_attributes"])


def test_exported_vector_set_passes_on_keras(tmp_path):
    export_vectors(tmp_path / "set", small_config(), seed=0)  # then checked: the "exported then checked"
    report = check_vectors(tmp_path / "set", "keras")
    assert report.exit_code == 0, report.table()
    assert report.dtype == "float32"
    supported = [r for r in report.rows if r.status == "passed"]
    assert {r.output for r in supported} >= {"forward.trajectories", "forward.map_attention",
                                             "intermediate.map_heads"}
    assert {r.status for r in report.rows if r.output.startswith(("loss.", "metrics."))} == {"not supported"}
