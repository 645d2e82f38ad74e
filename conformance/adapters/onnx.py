"""The ONNX export run by ONNX Runtime, as an implementation under test.

    mmtp conform --impl onnx                 export the torch model once per configuration, run it
    mmtp vectors check DIR --impl onnx       the same on a golden vector set

The graph is `mmtp export onnx`'s (`mmtp.ports.onnx_export`): float32, dynamic B, N, L and W,
masks as inputs, the five outputs and the six named intermediates as graph outputs. It is
exported once per configuration per process (torch is needed for that step only); each
`load_weights` swaps the canonical weights into the graph's initializers
(`mmtp.ports.onnx_weights`, NumPy and onnx only) and opens a new InferenceSession.

`OnnxAdapter(config, model_path=FILE.onnx)` runs a graph exported earlier instead, and
then needs neither torch nor an export; its stored configuration must equal `config`.
Set `MMTP_ONNX_MODEL=FILE.onnx` to do that from the command line.

Capabilities: forward, attention, intermediates. The loss, metrics and gradients are not
part of the exported graph, so those checks are reported as not supported.
ONNX Runtime runs with one intra-op and one inter-op thread (the suite's inputs are tiny;
see the torch adapter on threads on a shared 2-core machine).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

import mmtp
from mmtp.spec import INPUT_KEYS, Config, check_layout
from mmtp.spec.arguments import dtype_kind

from ..adapter import Adapter

_EXPORTED: dict[str, bytes] = {}  # configuration JSON -> exported model (this process)


def exported_model(config: Config) -> bytes:
    """The ONNX export of the torch model for `config` (any weights: they are swapped in), cached."""
    key = config.to_json()
    if key not in _EXPORTED:
        from mmtp.ports.onnx_export import export_onnx_bytes
        from mmtp.spec import init_weights

        _EXPORTED[key] = export_onnx_bytes(init_weights(config, 0), config)
    return _EXPORTED[key]


class OnnxAdapter(Adapter):
    dtype = np.float32
    capabilities = frozenset({"forward", "attention", "intermediates"})

    def __init__(self, config: Config, model_path: str | os.PathLike | None = None, num_threads: int = 1):
        super().__init__(config)
        import onnx
        import onnxruntime

        from mmtp.ports.onnx_weights import stored_config

        if not isinstance(num_threads, int) or isinstance(num_threads, bool) or num_threads < 1:
            raise ValueError(f"num_threads: expected an int >= 1, got {num_threads!r}")
        self._ort = onnxruntime
        self.num_threads = num_threads
        self.model_path = None if model_path is None else os.fspath(model_path)
        self.name = "onnx float32 (onnxruntime)"
        self.version = (f"mmtp {getattr(mmtp, '__version__', 'unknown')} ONNX export, onnx {onnx.__version__}, "
                        f"onnxruntime {onnxruntime.__version__}")
        self._graph = None
        if self.model_path is not None:
            try:
                self._graph = onnx.load(self.model_path)
            except Exception as exc:  # a protobuf that does not parse, a folder, no permission, ...
                raise ValueError(f"ONNX model {self.model_path!r}: not a readable ONNX model ({exc})") from None
            try:
                stored = stored_config(self._graph)
            except ValueError as exc:  # no or an unusable configuration inside
                raise ValueError(f"ONNX model {self.model_path!r}: {exc}") from None
            if stored != config:
                diff = {k: (v, stored.to_dict()[k]) for k, v in config.to_dict().items() if stored.to_dict()[k] != v}
                raise ValueError(f"model_path {self.model_path!r}: exported for another configuration: {diff} "
                                 "(wanted, file)")
        self.session = None

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        import onnx

        from mmtp.ports.onnx_weights import with_weights

        if self._graph is None:
            self._graph = onnx.load_model_from_string(exported_model(self.config))
        graph = with_weights(self._graph, weights, self.config)
        options = self._ort.SessionOptions()
        options.intra_op_num_threads = self.num_threads
        options.inter_op_num_threads = 1
        options.log_severity_level = 3  # errors only (not the constant-folding notes)
        self.session = self._ort.InferenceSession(graph.SerializeToString(), options,
                                                  providers=["CPUExecutionProvider"])
        self._outputs = [o.name for o in self.session.get_outputs()]

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.session is None:
            raise RuntimeError("load_weights first")
        if not isinstance(batch, Mapping):
            raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
        arrays = {k: np.asarray(batch[k]) for k in INPUT_KEYS if k in batch}
        check_layout({k: a.shape for k, a in arrays.items()}, {k: dtype_kind(a.dtype) for k, a in arrays.items()},
                     self.config)
        with np.errstate(over="ignore", invalid="ignore"):  # padded slots may hold 1e300: inf here, zeroed in the graph
            feeds = {
                "agents": arrays["agents"].astype(np.float32),
                "agents_mask": arrays["agents_mask"].astype(np.bool_),
                "lanes": arrays["lanes"].astype(np.float32),
                "lane_attributes": arrays["lane_attributes"].astype(np.int64),
                "lanes_mask": arrays["lanes_mask"].astype(np.bool_),
            }
        return dict(zip(self._outputs, self.session.run(self._outputs, feeds)))


def make_adapter(config: Config) -> OnnxAdapter:
    """The built-in `onnx`: the graph named by MMTP_ONNX_MODEL if set, else a fresh export."""
    return OnnxAdapter(config, model_path=os.environ.get("MMTP_ONNX_MODEL") or None)
