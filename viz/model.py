"""Which weights a figure shows, and the model's own outputs on one sample.

    predictor = load_predictor(weights="w.npz")             # canonical weights (mmtp.spec.load_weights)
    predictor = load_predictor(checkpoint="best.pt")        # a training checkpoint (issue 8's loader)
    predictor = load_predictor(seed=0)                      # random weights (mmtp.spec.init_weights)
    out = predictor.predict(sample)                         # trajectories, probabilities, map_attention

`predict` runs the production torch model (`impl="torch"`, the default) or the NumPy
reference (`impl="reference"`, no torch needed) in inference mode and returns their outputs
as they are: the attention drawn in Fig. 4 is the model's own `map_attention`, never
recomputed beside it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mmtp.scenes import Sample, stack_samples
from mmtp.spec import Config, init_weights, load_weights

IMPLS = ("torch", "reference")
DRAWN_OUTPUTS = ("trajectories", "probabilities", "map_attention")


@dataclass
class Predictor:
    """Canonical weights, their configuration, the implementation that runs them and a label
    for figure titles ("random weights (seed 0)", "weights w.npz", "checkpoint best.pt")."""

    weights: dict[str, np.ndarray]
    config: Config
    label: str
    impl: str = "torch"
    _model: Any = None

    def __post_init__(self) -> None:
        if self.impl not in IMPLS:
            raise ValueError(f"impl: expected one of {IMPLS}, got {self.impl!r}")

    def predict(self, sample: Sample) -> dict[str, np.ndarray]:
        """The model's outputs for one sample, batch axis dropped: trajectories (M, T_f, 2),
        probabilities (M,), map_attention (M, L, W), in the sample's target frame."""
        batch = stack_samples([sample])  # B = 1
        if self.impl == "reference":
            from mmtp.reference import forward

            out = forward(self.weights, batch, self.config)
        else:
            import torch

            from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors

            if self._model is None:
                self._model = MultiModalTransformer(self.config).load_canonical(self.weights).eval()
            with torch.no_grad():
                tensors = batch_to_tensors(batch, config=self.config)
                out = {k: v.numpy() for k, v in self._model.forward_batch(tensors).items()}
        return {k: np.asarray(out[k], dtype=np.float64)[0] for k in DRAWN_OUTPUTS}  # drop B


def load_predictor(*, weights: str | Path | None = None, checkpoint: str | Path | None = None,
                   config: Config | None = None, seed: int = 0, impl: str = "torch") -> Predictor:
    """Canonical weights from an `.npz` file, from a training checkpoint, or random (`seed`,
    for `config`, the paper's by default). `config`, where given with a file, must match it."""
    if weights is not None and checkpoint is not None:
        raise ValueError("--weights and --checkpoint: give one of them, not both")
    if weights is not None:
        w, stored = load_weights(weights, config)
        return Predictor(w, stored, f"weights {Path(weights).name}", impl)
    if checkpoint is not None:
        w, stored = checkpoint_weights(checkpoint)
        if config is not None and config != stored:
            raise ValueError(f"--config: differs from the configuration stored in checkpoint {checkpoint}")
        return Predictor(w, stored, f"checkpoint {Path(checkpoint).name}", impl)
    config = config or Config()
    return Predictor(init_weights(config, seed=seed), config, f"random weights (seed {seed})", impl)


def checkpoint_weights(path: str | Path) -> tuple[dict[str, np.ndarray], Config]:
    """Canonical weights and configuration of a training checkpoint, read by the trainer's own
    loader (`mmtp.torch_impl.training.load_model`: torch.load with weights_only=True only)."""
    from mmtp.torch_impl.training import load_model

    model = load_model(path)
    return model.canonical_weights(), model.config


__all__ = ["DRAWN_OUTPUTS", "IMPLS", "Predictor", "checkpoint_weights", "load_predictor"]
