"""The Keras 3 port (`mmtp.ports.keras_model`) on the JAX backend, as an implementation under test.

    mmtp conform --impl keras                float32
    mmtp vectors check DIR --impl keras

Inference is the model's `stateless_call` under `jax.jit` (what `model.predict` compiles),
in float32, dropout off. XLA compiles one program per input shape (measured ~2-6 s each on
this project's loaded 2-core dev machine; a run then takes ~1 ms), and the suite draws
hundreds of shapes; so by default (`bucket=True`) a batch is padded up to a few static
shapes before the call: B to a multiple of 8, N to a multiple of 16 and L to a multiple of
48 (at least 48, so L = 0 becomes 48 masked lanes), with masked (padded) agent and lane
slots and extra samples that are copies of a target alone; outputs are sliced back to the
given shape. That is the standard way to serve an XLA model, and it is exact here because
padded slots are masked (which the masking checks test on the padded shapes too). W is
never padded: waypoints have no mask. `bucket=False` runs every shape as given.

Lane attributes go in as int32 (JAX's default integer width): values beyond int32 are
clipped to its range first, which keeps every out-of-range category out of range.

Capabilities: forward, attention, intermediates (no loss, metrics or gradients in the port).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

import mmtp
from mmtp.spec import INPUT_KEYS, Config, check_layout
from mmtp.spec.arguments import dtype_kind

from ..adapter import Adapter

os.environ.setdefault("KERAS_BACKEND", "jax")

BUCKETS = {"B": 8, "N": 16, "L": 48}
_INT32 = np.iinfo(np.int32)


def _round_up(n: int, step: int) -> int:
    return max(step, -(-n // step) * step)


def pad_batch(batch: Mapping[str, np.ndarray], sizes: tuple[int, int, int]) -> dict[str, np.ndarray]:
    """The batch padded to (B', N', L') with masked slots: padded agents and lanes are zeros
    with mask False, attributes -1; padded samples hold a target alone (zeros, present)."""
    b2, n2, l2 = sizes
    b, n = batch["agents_mask"].shape
    l = batch["lanes_mask"].shape[1]
    out = {}
    for key in INPUT_KEYS:
        a = batch[key]
        pad = [(0, b2 - b), (0, n2 - n if key.startswith("agents") else l2 - l)] + [(0, 0)] * (a.ndim - 2)
        out[key] = np.pad(a, pad, constant_values=-1 if key == "lane_attributes" else 0)
    out["agents_mask"][b:, 0] = True  # a padded sample: its target alone
    return out


class KerasAdapter(Adapter):
    dtype = np.float32
    capabilities = frozenset({"forward", "attention", "intermediates"})

    def __init__(self, config: Config, bucket: bool = True):
        super().__init__(config)
        import jax
        import keras

        if keras.backend.backend() != "jax":
            raise ValueError(f"the Keras adapter runs on the JAX backend; KERAS_BACKEND is "
                             f"{keras.backend.backend()!r}")
        self._jax = jax
        self.bucket = bool(bucket)
        self.name = "keras float32 (JAX backend)" + ("" if self.bucket else ", exact shapes")
        self.version = (f"mmtp {getattr(mmtp, '__version__', 'unknown')} Keras port, keras {keras.__version__}, "
                        f"jax {jax.__version__}")
        self.model = None
        self._call = None

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        from mmtp.ports.keras_model import build_model
        from mmtp.ports.keras_weights import load_canonical

        if self.model is None:
            self.model = build_model(self.config, initialize=False)
            model = self.model
            self._call = self._jax.jit(lambda tv, ntv, x: model.stateless_call(tv, ntv, x)[0])
        load_canonical(self.model, weights)
        self._state = ([v.value for v in self.model.trainable_variables],
                       [v.value for v in self.model.non_trainable_variables])

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.model is None:
            raise RuntimeError("load_weights first")
        if not isinstance(batch, Mapping):
            raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
        arrays = {k: np.asarray(batch[k]) for k in INPUT_KEYS if k in batch}
        b, n, l, _ = check_layout({k: a.shape for k, a in arrays.items()},
                                  {k: dtype_kind(a.dtype) for k, a in arrays.items()}, self.config)
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 in a padded slot: inf here, zeroed in the model
            x = {
                "agents": arrays["agents"].astype(np.float32),
                "agents_mask": arrays["agents_mask"].astype(np.bool_),
                "lanes": arrays["lanes"].astype(np.float32),
                "lane_attributes": np.clip(arrays["lane_attributes"], _INT32.min, _INT32.max).astype(np.int32),
                "lanes_mask": arrays["lanes_mask"].astype(np.bool_),
            }
        if self.bucket:
            x = pad_batch(x, (_round_up(b, BUCKETS["B"]), _round_up(n, BUCKETS["N"]), _round_up(l, BUCKETS["L"])))
        out = self._call(*self._state, x)
        sliced = {}
        for key, value in out.items():
            value = np.asarray(value)[:b]  # [B', ...] -> [B, ...]
            if key in ("agent_attention", "agent_features"):
                value = value[:, :, :n] if key == "agent_attention" else value[:, :n]  # N' -> N
            elif key in ("map_attention", "waypoint_features"):
                value = value[:, :, :l] if key == "map_attention" else value[:, :l]  # L' -> L
            sliced[key] = np.array(value)
        return sliced


def make_adapter(config: Config) -> KerasAdapter:
    return KerasAdapter(config)
