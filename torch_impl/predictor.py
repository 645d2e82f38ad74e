"""Predict where the future is unknown: a trained model asked about a scene, now.

    from mmtp.torch_impl import Predictor
    predictor = Predictor.from_checkpoint("runs/av2/best.pt")    # a checkpoint, or canonical weights (.npz)
    prediction = predictor(scene, "car-7", step=49)             # any Scene: a loader's or scene_from_arrays(...)
    prediction.trajectories                                     # (K, T_f, 2) city frame, metres, float64
    prediction.probabilities                                    # (K,) float64, summing to 1

`predictor(scene, target_id, step)` encodes the target at `step` with the one encoder
(`mmtp.scenes.SceneEncoder`, `future="none"`: nothing after `step` is needed or read),
`predictor.batch(samples)` predicts any number of encoded samples (a test split's, or any
other), and `attention=True` adds the model's attention maps to either. Every batch goes
through the contract before the model sees it (`mmtp.spec.validate_batch` and the working
range, `check_working_range`): a bad value is a ValueError naming the input. The model runs
under `torch.inference_mode()` (no autograd records), and the input tensors are allocated
once per batch shape and refilled in place on later calls (on a GPU from pinned host
memory), so the steady state of an online loop allocates no input memory. A Predictor is not
thread-safe: give each thread its own.

Trajectories come back to the city frame with each sample's own frame in float64,

    P_city = R(heading) P + origin,    R(h) = [[cos h, -sin h], [sin h, cos h]]

(`to_city`; `mmtp.scenes.frame`), and the probabilities are the model's softmax in float64,
renormalised to sum to 1 (`normalised`).
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mmtp.scenes.encoding import EncodingOptions, Sample, SceneEncoder, sample_meta
from mmtp.scenes.frame import points_to_city
from mmtp.scenes.scene import Scene
from mmtp.spec import INPUT_KEYS, Config, validate_batch
from mmtp.spec.batch import check_working_range

ATTENTION_KEYS = ("agent_attention", "map_attention")
MAX_BUFFER_SHAPES = 4  # input buffers kept for this many batch shapes (the least recently used go)


def to_city(trajectories: np.ndarray, origin: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """(B, K, T, 2) target-frame points -> city frame, sample b by its (origin (B, 2), heading (B,))."""
    out = np.empty(np.shape(trajectories), dtype=np.float64)
    for b in range(len(out)):
        out[b] = points_to_city(np.asarray(trajectories[b], dtype=np.float64), origin[b], float(heading[b]))
    return out


def normalised(probabilities: np.ndarray) -> np.ndarray:
    """(B, K) probabilities in float64, each row divided by its sum (exactly 1 to rounding)."""
    p = np.asarray(probabilities, dtype=np.float64)
    return p / p.sum(axis=1, keepdims=True)


@dataclass(frozen=True)
class Prediction:
    """One target's prediction: K trajectories (K, T_f, 2) in the city frame and their
    probabilities (K,), from the sample's frame (origin (2,), heading); with attention, the
    target's attention over the agents (H, N) and each mode's over the lanes' waypoints
    (K, L, W), their slots named by `agent_ids` and `lane_ids` ("" for padding)."""

    scene_id: str
    target_id: str
    current_step: int
    trajectories: np.ndarray
    probabilities: np.ndarray
    origin: np.ndarray
    heading: float
    agent_ids: tuple[str, ...] = ()
    lane_ids: tuple[str, ...] = ()
    agent_attention: np.ndarray | None = None
    map_attention: np.ndarray | None = None


@dataclass(frozen=True)
class Predictions:
    """A batch of predictions: the fields of `Prediction` with a leading B (`[b]` is one)."""

    scene_ids: tuple[str, ...]
    target_ids: tuple[str, ...]
    current_steps: np.ndarray  # (B,)
    trajectories: np.ndarray  # (B, K, T_f, 2) city frame
    probabilities: np.ndarray  # (B, K)
    origin: np.ndarray  # (B, 2)
    heading: np.ndarray  # (B,)
    agent_ids: tuple[tuple[str, ...], ...] = ()
    lane_ids: tuple[tuple[str, ...], ...] = ()
    agent_attention: np.ndarray | None = None  # (B, H, N)
    map_attention: np.ndarray | None = None  # (B, K, L, W)

    def __len__(self) -> int:
        return len(self.trajectories)

    def __getitem__(self, b: int) -> Prediction:
        def ids(table, k):
            return tuple(table[k]) if table else ()

        return Prediction(self.scene_ids[b], self.target_ids[b], int(self.current_steps[b]), self.trajectories[b],
                          self.probabilities[b], self.origin[b], float(self.heading[b]), ids(self.agent_ids, b),
                          ids(self.lane_ids, b),
                          None if self.agent_attention is None else self.agent_attention[b],
                          None if self.map_attention is None else self.map_attention[b])


class Predictor:
    """A trained `MultiModalTransformer` ready to predict (module docstring).

    Args:
        model: the model (put in eval mode; its parameters' device and dtype are used).
        encoding: how a scene's target is encoded (neighbour and target types, history rule);
            `future` is always "none". Default: `EncodingOptions()`; `from_checkpoint` takes the
            training caches' options.
    """

    def __init__(self, model: torch.nn.Module, *, encoding: EncodingOptions | None = None) -> None:
        from .model import MultiModalTransformer

        if not isinstance(model, MultiModalTransformer):
            raise ValueError(f"model: expected a mmtp.torch_impl.MultiModalTransformer, got {type(model).__name__}")
        self.model = model.eval()
        self.config: Config = model.config
        first = next(model.parameters())
        self.device, self.dtype = first.device, first.dtype
        if self.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"model: expected float32 or float64 parameters, got {self.dtype}")
        self.options = dataclasses.replace(encoding or EncodingOptions(), future="none")
        self._buffers: OrderedDict[tuple, dict[str, tuple[torch.Tensor, torch.Tensor]]] = OrderedDict()

    @classmethod
    def from_checkpoint(cls, path: str | Path, *, device: str | torch.device = "cpu",
                        dtype: torch.dtype = torch.float32, config: Config | None = None) -> Predictor:
        """From a checkpoint (`RUN/best.pt`) or a canonical weights file (`.npz`); a checkpoint's
        training caches' encoding options are kept (the ones their samples were made with)."""
        from .training.checkpoint import is_checkpoint_file, load_checkpoint, load_model

        model = load_model(path, config, device=device, dtype=dtype)
        encoding = None
        if is_checkpoint_file(Path(path)):
            manifests = load_checkpoint(path).encoding
            options = manifests[0].get("options") if manifests and isinstance(manifests[0], dict) else None
            if isinstance(options, dict):
                encoding = EncodingOptions.from_dict({k: v for k, v in options.items()
                                                      if k in ("target_types", "neighbour_types", "target_history")})
        return cls(model, encoding=encoding)

    @classmethod
    def from_weights(cls, weights: Mapping[str, np.ndarray], config: Config, *, device: str | torch.device = "cpu",
                     dtype: torch.dtype = torch.float32, encoding: EncodingOptions | None = None) -> Predictor:
        """From canonical weights in memory (`mmtp.spec.load_weights`, `init_weights`)."""
        from .model import MultiModalTransformer

        model = MultiModalTransformer(config).load_canonical(weights).to(device=device, dtype=dtype)
        return cls(model, encoding=encoding)

    # ---- scenes -> samples ---------------------------------------------------------------
    def sample(self, scene: Scene, target_id: str | None = None, step: int | None = None) -> Sample:
        """The encoded sample of `target_id` (default the focal track) at `step` (default the
        scene's present: its current step, else its last step), without a future."""
        if not isinstance(scene, Scene):
            raise ValueError(f"scene: expected a mmtp.scenes.Scene (from a loader, or mmtp.scenes.scene_from_arrays), "
                             f"got {type(scene).__name__}")
        if target_id is None:
            if scene.focal_id is None:
                raise ValueError(f"target_id: the scene {scene.scene_id!r} has no focal track; name the target "
                                 f"(one of {list(scene.tracks.ids[:5])}{' ...' if scene.tracks.num_tracks > 5 else ''})")
            target_id = scene.focal_id
        if not isinstance(target_id, str):
            raise ValueError(f"target_id: expected a track id (a str), got {target_id!r}")
        if step is None:
            step = scene.default_current_step if scene.default_current_step is not None else scene.tracks.num_steps - 1
        if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
            raise ValueError(f"step: expected an int step of the scene, got {step!r}")
        return SceneEncoder(scene, self.config, self.options).sample(target_id, int(step))

    # ---- predicting ----------------------------------------------------------------------
    def __call__(self, scene: Scene, target_id: str | None = None, step: int | None = None, *,
                 attention: bool = False) -> Prediction:
        """The prediction for one target of `scene` at `step` (see `sample`)."""
        return self.batch([self.sample(scene, target_id, step)], attention=attention)[0]

    def batch(self, samples: Sequence[Sample] | Mapping[str, Any], *, attention: bool = False) -> Predictions:
        """Predictions for encoded samples (`Sample`s, or a batch with their provenance:
        `stack_samples(samples, meta=True)`, or a collated batch of `mmtp.scenes.dataset`)."""
        if isinstance(samples, Mapping):
            batch = samples
        else:
            samples = list(samples)
            if not samples or not all(isinstance(s, Sample) for s in samples):
                raise ValueError("samples: expected a non-empty sequence of mmtp.scenes.Sample, or a batch mapping")
            batch = {**{k: np.stack([getattr(s, k) for s in samples]) for k in INPUT_KEYS}, **sample_meta(samples)}
        for key in ("origin", "heading"):
            if key not in batch:
                raise ValueError(f"batch: missing {key!r}, the samples' frame, needed to return city coordinates "
                                 f"(stack_samples(samples, meta=True) includes it)")
        out = self.outputs(batch, attention=attention)
        origin = np.asarray(batch["origin"], dtype=np.float64).reshape(-1, 2)
        heading = np.asarray(batch["heading"], dtype=np.float64).reshape(-1)
        n = len(out["trajectories"])
        if len(origin) != n or len(heading) != n:
            raise ValueError(f"batch: origin {origin.shape} and heading {heading.shape} do not hold one row per sample "
                             f"({n})")

        def strings(key, default):
            value = batch.get(key)
            return tuple(str(v) for v in np.asarray(value).reshape(-1)) if value is not None else (default,) * n

        def slot_names(key):
            value = batch.get(key)
            return tuple(tuple(str(v) for v in row) for row in np.asarray(value)) if value is not None else ()

        steps = batch.get("current_step")
        return Predictions(
            scene_ids=strings("scene_id", ""), target_ids=strings("target_id", ""),
            current_steps=np.full(n, -1, np.int64) if steps is None else np.asarray(steps, np.int64).reshape(-1),
            trajectories=to_city(out["trajectories"], origin, heading), probabilities=normalised(out["probabilities"]),
            origin=origin, heading=heading, agent_ids=slot_names("agent_ids"), lane_ids=slot_names("lane_ids"),
            agent_attention=out.get("agent_attention"), map_attention=out.get("map_attention"))

    def outputs(self, batch: Mapping[str, Any], *, attention: bool = False) -> dict[str, np.ndarray]:
        """The model's outputs on a batch (the layout of `mmtp.spec.batch`; extra keys are
        ignored) in the target frame, float64 NumPy: trajectories (B, K, T_f, 2) and
        probabilities (B, K), and with `attention` agent_attention (B, H, N) and map_attention
        (B, K, L, W)."""
        if not isinstance(batch, Mapping):
            raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
        host = {k: v.numpy() if isinstance(v, torch.Tensor) else v for k, v in batch.items() if k in INPUT_KEYS}
        np_dtype = np.float64 if self.dtype == torch.float64 else np.float32
        clean = validate_batch(host, self.config, dtype=np_dtype)  # the contract: layout, then values
        check_working_range(clean, np_dtype)
        inputs = self._fill(clean)
        with torch.inference_mode():
            out = self.model(*inputs)
        keys = ("trajectories", "probabilities") + (ATTENTION_KEYS if attention else ())
        return {k: out[k].double().cpu().numpy() for k in keys}

    def target_frame(self, batch: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """(trajectories, probabilities) in the target frame: the predictor protocol of
        `mmtp.torch_impl.training.evaluate` (what `evaluate_predictors` and `predictions` call)."""
        out = self.outputs(batch)
        return out["trajectories"], out["probabilities"]

    def _fill(self, clean: dict[str, np.ndarray]) -> list[torch.Tensor]:
        """The model's inputs, in buffers allocated once per batch shape and refilled in place."""
        key = tuple(clean[k].shape for k in INPUT_KEYS)
        buffers = self._buffers.get(key)
        if buffers is None:
            cuda = self.device.type == "cuda"
            buffers = {}
            for k in INPUT_KEYS:
                dtype = self.dtype if clean[k].dtype.kind == "f" else torch.from_numpy(clean[k][:0]).dtype
                staging = torch.empty(clean[k].shape, dtype=dtype, pin_memory=cuda)
                buffers[k] = (staging, staging if not cuda else torch.empty_like(staging, device=self.device))
            self._buffers[key] = buffers
            while len(self._buffers) > MAX_BUFFER_SHAPES:
                self._buffers.popitem(last=False)
        self._buffers.move_to_end(key)
        inputs = []
        for k in INPUT_KEYS:
            staging, device_tensor = buffers[k]
            staging.copy_(torch.from_numpy(clean[k]))
            if device_tensor is not staging:
                device_tensor.copy_(staging, non_blocking=True)
            inputs.append(device_tensor)
        return inputs


__all__ = ["ATTENTION_KEYS", "Prediction", "Predictions", "Predictor", "normalised", "to_city"]
