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

Two caches keep the suite's CI profile short (the export takes seconds, and the suite loads
the same few weight sets dozens of times):

    the export    on disk, one file per configuration and exporter: `<cache>/onnx/<key>.onnx`,
                  the key a SHA-256 of the configuration's JSON, the export format and opset,
                  the torch, onnx and onnxscript versions, and the source of every module the
                  graph is traced from (`mmtp.torch_impl` layers and model, `mmtp.spec`,
                  `mmtp.ports.onnx_export`), so any change to the model's code is a new key.
                  The weights are not part of it: they are swapped in. `<cache>` is
                  $MMTP_CACHE_DIR, else $XDG_CACHE_HOME/mmtp, else ~/.cache/mmtp;
                  MMTP_CACHE_DIR=off turns the disk cache off. A cached file that does not
                  read back as this configuration's graph is exported again and replaced.
    the sessions  in the adapter, the InferenceSessions of the last 8 weight sets, keyed on a
                  SHA-256 of every canonical entry's name, dtype, shape and bytes: loading
                  weights seen before is a dictionary look-up.

Capabilities: forward, attention, intermediates. The loss, metrics and gradients are not
part of the exported graph, so those checks are reported as not supported.
ONNX Runtime runs with one intra-op and one inter-op thread (the suite's inputs are tiny;
see the torch adapter on threads on a shared 2-core machine).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from collections import OrderedDict
from collections.abc import Mapping
from importlib import metadata
from pathlib import Path

import numpy as np

import mmtp
from mmtp.spec import INPUT_KEYS, Config, check_layout
from mmtp.spec.arguments import dtype_kind

from ..adapter import Adapter

_EXPORTED: dict[str, bytes] = {}  # export key -> exported model (this process)
SESSIONS_KEPT = 8  # InferenceSessions an adapter keeps, one per weight set, least recently used dropped
# The modules the exported graph is traced from, as (package, path in it, file pattern): a change
# to any of them is a new export. Found without importing them (mmtp.torch_impl imports torch).
_TRACED_SOURCES = (("mmtp.torch_impl", "layers", "*.py"), ("mmtp.torch_impl", "model", "*.py"),
                   ("mmtp.torch_impl", ".", "_checks.py"), ("mmtp.spec", ".", "*.py"),
                   ("mmtp.ports", ".", "onnx_export.py"))


def cache_dir() -> Path | None:
    """The folder of mmtp's caches: $MMTP_CACHE_DIR, else $XDG_CACHE_HOME/mmtp, else ~/.cache/mmtp;
    None when MMTP_CACHE_DIR is "off"."""
    chosen = os.environ.get("MMTP_CACHE_DIR")
    if chosen:
        return None if chosen.strip().lower() == "off" else Path(chosen)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mmtp"


def _source_files() -> dict[str, Path]:
    """{module path as "package/folder/file": file} of the traced sources."""
    import importlib.util

    files = {}
    for package, folder, pattern in _TRACED_SOURCES:
        root = Path(importlib.util.find_spec(package).submodule_search_locations[0])  # imports only `mmtp`
        files.update({f"{package}/{folder}/{path.name}": path for path in sorted((root / folder).glob(pattern))})
    return files


def export_key(config: Config) -> str:
    """The SHA-256 (hex) naming the export of `config` by this code and these exporter versions."""
    from mmtp.ports.onnx_export import FORMAT, OPSET

    digest = hashlib.sha256()
    versions = {}
    for package in ("torch", "onnx", "onnxscript"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    digest.update(json.dumps({"config": config.to_json(), "format": FORMAT, "opset": OPSET,
                              "versions": versions}, sort_keys=True).encode())
    for label, path in _source_files().items():
        digest.update(label.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _read_cached(path: Path, config: Config) -> bytes | None:
    """The cached export if it reads back as a graph exported for `config`, else None."""
    import onnx
    from google.protobuf.message import DecodeError

    from mmtp.ports.onnx_weights import stored_config

    try:
        data = path.read_bytes()
        if stored_config(onnx.load_model_from_string(data)) == config:
            return data
    except (OSError, ValueError, DecodeError):
        pass  # missing, truncated or another graph: exported again by the caller
    return None


def _write_cached(path: Path, data: bytes) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path.parent, prefix=path.name + ".", suffix=".tmp", delete=False) as f:
            f.write(data)
        os.replace(f.name, path)  # atomic: a concurrent reader sees the old file or the new one
    except OSError as exc:
        warnings.warn(f"ONNX export cache: could not write {path} ({exc}); set MMTP_CACHE_DIR to a writable folder "
                      "or to off", RuntimeWarning, stacklevel=3)


def exported_model(config: Config) -> bytes:
    """The ONNX export of the torch model for `config` (any weights: they are swapped in),
    cached in this process and on disk (see the module docstring)."""
    key = export_key(config)
    if key in _EXPORTED:
        return _EXPORTED[key]
    folder = cache_dir()
    path = None if folder is None else folder / "onnx" / f"{key[:32]}.onnx"
    data = None if path is None else _read_cached(path, config)
    if data is None:
        from mmtp.ports.onnx_export import export_onnx_bytes
        from mmtp.spec import init_weights

        data = export_onnx_bytes(init_weights(config, 0), config)
        if path is not None:
            _write_cached(path, data)
    _EXPORTED[key] = data
    return data


def weights_digest(weights: Mapping[str, np.ndarray]) -> str:
    """SHA-256 (hex) of every entry's name, dtype, shape and bytes, in sorted name order."""
    digest = hashlib.sha256()
    for name in sorted(weights):
        array = np.ascontiguousarray(weights[name])
        digest.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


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
            except OSError as exc:  # a folder, no permission, gone
                raise ValueError(f"ONNX model {self.model_path!r}: cannot be read ({exc.strerror or exc})") from None
            except Exception:  # noqa: BLE001 -- bytes that do not parse (protobuf's DecodeError and kin)
                raise ValueError(f"ONNX model {self.model_path!r}: not an ONNX model (its bytes do not parse as an "
                                 f"ONNX ModelProto; export one with `mmtp export onnx`)") from None
            try:
                stored = stored_config(self._graph)
            except ValueError as exc:  # no or an unusable configuration inside
                raise ValueError(f"ONNX model {self.model_path!r}: {exc}") from None
            if stored != config:
                diff = {k: (v, stored.to_dict()[k]) for k, v in config.to_dict().items() if stored.to_dict()[k] != v}
                raise ValueError(f"model_path {self.model_path!r}: exported for another configuration: {diff} "
                                 "(wanted, file)")
        self.session = None
        self._sessions: OrderedDict[str, object] = OrderedDict()  # weights digest -> InferenceSession

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        import onnx

        from mmtp.ports.onnx_weights import with_weights

        if not isinstance(weights, Mapping):
            raise ValueError(f"weights: expected a mapping of canonical names to arrays, got {type(weights).__name__}")
        digest = weights_digest(weights)
        session = self._sessions.pop(digest, None)
        if session is None:  # weights not seen (or dropped): swap them into the graph, open a session
            if self._graph is None:
                self._graph = onnx.load_model_from_string(exported_model(self.config))
            graph = with_weights(self._graph, weights, self.config)
            options = self._ort.SessionOptions()
            options.intra_op_num_threads = self.num_threads
            options.inter_op_num_threads = 1
            options.log_severity_level = 3  # errors only (not the constant-folding notes)
            session = self._ort.InferenceSession(graph.SerializeToString(), options,
                                                 providers=["CPUExecutionProvider"])
        self._sessions[digest] = session  # the most recent last
        while len(self._sessions) > SESSIONS_KEPT:
            self._sessions.popitem(last=False)
        self.session = session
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
