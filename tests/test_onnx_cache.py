"""The ONNX adapter's two caches: the export on disk, keyed on the configuration, the exporter's
versions and the traced source; the InferenceSessions in the adapter, keyed on the weights.

The disk-cache tests replace the exporter with a stand-in that writes a one-node graph carrying
the configuration's metadata (what the cache checks on reading back), so they take no export
time; the session test runs the real export of the small configuration once."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")

from mmtp.conformance.adapters import onnx as adapter_module  # noqa: E402
from mmtp.conformance.adapters.onnx import OnnxAdapter, export_key, exported_model, weights_digest  # noqa: E402
from mmtp.conformance.batches import random_batch  # noqa: E402
from mmtp.ports import onnx_export  # noqa: E402
from mmtp.spec import INPUT_KEYS, init_weights, small_config  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::FutureWarning")


def _stand_in_graph(config) -> bytes:
    """A valid ONNX model with the export's configuration metadata (one Identity node)."""
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "stand_in",
                              [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1])],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])])
    model = helper.make_model(graph)
    entry = model.metadata_props.add()
    entry.key, entry.value = onnx_export.CONFIG_KEY, config.to_json()
    return model.SerializeToString()


@pytest.fixture
def counted_exports(monkeypatch, tmp_path):
    """The exporter replaced by the stand-in, each call counted; the cache in a fresh folder."""
    calls = []

    def export(weights, config):
        calls.append(config)
        return _stand_in_graph(config)

    monkeypatch.setattr(onnx_export, "export_onnx_bytes", export)
    monkeypatch.setattr(adapter_module, "_EXPORTED", {})
    monkeypatch.setenv("MMTP_CACHE_DIR", str(tmp_path / "cache"))
    return calls


def _cached_files(tmp_path):
    return sorted((tmp_path / "cache" / "onnx").glob("*.onnx"))


def test_an_export_is_written_once_and_read_back_by_a_later_process(counted_exports, tmp_path, monkeypatch):
    config = small_config()
    first = exported_model(config)
    assert len(counted_exports) == 1 and len(_cached_files(tmp_path)) == 1
    monkeypatch.setattr(adapter_module, "_EXPORTED", {})  # a new process: only the disk cache is left
    assert exported_model(config) == first
    assert len(counted_exports) == 1
    other = config.replace(num_modes=1)
    exported_model(other)  # another configuration: another key, another export
    assert len(counted_exports) == 2 and len(_cached_files(tmp_path)) == 2


@pytest.mark.parametrize("damage", ["garbage", "truncated", "another configuration"])
def test_a_damaged_or_foreign_cache_file_is_exported_again_and_replaced(counted_exports, tmp_path, monkeypatch,
                                                                        damage):
    config = small_config()
    good = exported_model(config)
    (path,) = _cached_files(tmp_path)
    path.write_bytes({"garbage": b"not an onnx model", "truncated": good[: len(good) // 2],
                      "another configuration": _stand_in_graph(config.replace(num_modes=1))}[damage])
    monkeypatch.setattr(adapter_module, "_EXPORTED", {})
    assert exported_model(config) == good
    assert len(counted_exports) == 2 and path.read_bytes() == good


def test_the_key_follows_the_configuration_the_versions_and_the_traced_source(monkeypatch, tmp_path):
    config = small_config()
    key = export_key(config)
    assert export_key(config) == key and len(key) == 64
    assert export_key(config.replace(embed_dim=config.embed_dim + 2)) != key
    traced = adapter_module._source_files()
    assert {"mmtp.torch_impl/layers/lstm.py", "mmtp.torch_impl/model/transformer.py",
            "mmtp.ports/./onnx_export.py", "mmtp.spec/./config.py"} <= set(traced)
    edited = tmp_path / "lstm.py"
    edited.write_bytes(traced["mmtp.torch_impl/layers/lstm.py"].read_bytes() + b"\n# an edit\n")
    monkeypatch.setattr(adapter_module, "_source_files", lambda: {**traced, "mmtp.torch_impl/layers/lstm.py": edited})
    assert export_key(config) != key
    monkeypatch.undo()
    real_version = adapter_module.metadata.version
    monkeypatch.setattr(adapter_module.metadata, "version",
                        lambda p: "0.0.0" if p == "onnxscript" else real_version(p))
    assert export_key(config) != key


def test_cache_off_writes_nothing(counted_exports, tmp_path, monkeypatch):
    monkeypatch.setenv("MMTP_CACHE_DIR", "off")
    exported_model(small_config())
    assert counted_exports and not (tmp_path / "cache").exists()


def test_an_unwritable_cache_warns_and_still_exports(counted_exports, tmp_path, monkeypatch):
    blocker = tmp_path / "a file"
    blocker.write_text("")
    monkeypatch.setenv("MMTP_CACHE_DIR", str(blocker))  # a file where the folder should be
    with pytest.warns(RuntimeWarning, match="MMTP_CACHE_DIR"):
        data = exported_model(small_config())
    assert data == _stand_in_graph(small_config())


def test_the_weights_digest_sees_names_dtypes_shapes_and_values():
    weights = init_weights(small_config(), 0)
    digest = weights_digest(weights)
    name = next(iter(weights))
    assert weights_digest(dict(reversed(list(weights.items())))) == digest  # order does not matter
    changed = {**weights, name: weights[name].copy()}
    changed[name].flat[0] = np.nextafter(changed[name].flat[0], np.inf)
    assert weights_digest(changed) != digest
    assert weights_digest({**weights, name: weights[name].astype(np.float32)}) != digest
    assert weights_digest({**weights, name: weights[name].reshape(-1)}) != digest
    assert weights_digest({**{k: v for k, v in weights.items() if k != name}, name + "x": weights[name]}) != digest


def test_sessions_are_reused_per_weight_set_and_give_that_set_s_outputs(monkeypatch):
    config = small_config()
    batch = {k: v for k, v in random_batch(config, 3, seed=1).items() if k in INPUT_KEYS}
    a, b = init_weights(config, 1), init_weights(config, 2)
    fresh = {}
    for name, weights in (("a", a), ("b", b)):
        adapter = OnnxAdapter(config)
        adapter.load_weights(weights)
        fresh[name] = adapter.forward(batch)
    opened = []
    adapter = OnnxAdapter(config)
    session_class = adapter._ort.InferenceSession

    def counting(*args, **kwargs):
        opened.append(1)
        return session_class(*args, **kwargs)

    monkeypatch.setattr(adapter._ort, "InferenceSession", counting)
    for name, weights in (("a", a), ("b", b), ("a", a), ("b", {k: v.copy() for k, v in b.items()}), ("a", a)):
        adapter.load_weights(weights)
        out = adapter.forward(batch)
        for key, value in fresh[name].items():
            assert np.array_equal(out[key], value), (name, key)
    assert len(opened) == 2  # one session per weight set; equal copies hit the cache
    monkeypatch.setattr(adapter_module, "SESSIONS_KEPT", 1)
    for weights in (b, a, b):  # one kept: each switch opens a session again
        adapter.load_weights(weights)
    assert len(opened) == 4 and np.array_equal(adapter.forward(batch)["scores"], fresh["b"]["scores"])
    with pytest.raises(ValueError, match="weights"):
        adapter.load_weights({**a, "not.a.weight": np.zeros(3)})  # bad weights are refused, not cached
    with pytest.raises(ValueError, match="weights"):
        adapter.load_weights({**a, "not.a.weight": np.zeros(3)})
