"""The reference as an implementation under test: `mmtp conform --impl reference`.

It runs `mmtp.reference` itself, so every equivalence check measures 0 for it; the other
checks (masking, permutation, batch independence, normalisation, loss and metrics against
their brute-force definitions, determinism) test the reference's own properties. The
reference has no autograd: its loss gradients are the closed form of the loss as defined
(`loss_gradients` below), and gradients through the model are not supported.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

import mmtp
from mmtp.reference import forward, loss, evaluate
from mmtp.spec import Config
from mmtp.reference.layers import softmax
from mmtp.spec.weights import check_weights
from mmtp.spec.schema import BEST_MODE, LOSS, SCORE_LOSS, SOFT_TARGETS, TRAJECTORY_LOSS

from ..adapter import Adapter


class ReferenceAdapter(Adapter):
    name = "reference (NumPy, float64)"
    dtype = np.float64
    capabilities = frozenset({"forward", "attention", "intermediates", "loss", "metrics", "metrics_argoverse2",
                              "loss_gradients"})

    def __init__(self, config: Config):
        super().__init__(config)
        self.version = f"mmtp {getattr(mmtp, '__version__', 'unknown')} reference, numpy {np.__version__}"
        self.weights: dict[str, np.ndarray] | None = None

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        check_weights(weights, self.config)
        self.weights = {k: np.array(v, dtype=np.float64) for k, v in weights.items()}

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if self.weights is None:
            raise RuntimeError("load_weights first")
        return forward(self.weights, batch, self.config)

    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        return loss(trajectories, scores, future, alpha=alpha, beta=beta)

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0, convention="argoverse1"):
        return evaluate(trajectories, future, probabilities, k=k, miss_threshold=miss_threshold, convention=convention)

    def loss_gradients(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        """The loss's gradients in closed form (the reference defines p_gt as a label):

            d L_traj / d Y_{b,j*}  = SmoothL1'(Y_{b,j*} - Y_gt,b) / (B 2 T_f),  0 for every other mode
            d L_score / d s_b      = (softmax(s_b) - p_gt,b) / B,               d L_score / d Y = 0
        """
        y = np.asarray(trajectories, dtype=np.float64)
        s = np.asarray(scores, dtype=np.float64)
        parts = self.loss(y, s, future, alpha=alpha, beta=beta)  # its best mode and soft targets
        b, m, t, _ = y.shape
        rows = np.arange(b)
        diff = y[rows, parts[BEST_MODE]] - np.asarray(future, dtype=np.float64)  # [B, T, 2]
        derivative = np.where(np.abs(diff) < beta, diff / beta, np.sign(diff))
        d_traj = np.zeros_like(y)
        d_traj[rows, parts[BEST_MODE]] = derivative / (b * 2 * t)
        d_score = (softmax(s, axis=1) - parts[SOFT_TARGETS]) / b
        return {
            TRAJECTORY_LOSS: {"trajectories": d_traj, "scores": np.zeros_like(s)},
            SCORE_LOSS: {"trajectories": np.zeros_like(y), "scores": d_score},
            LOSS: {"trajectories": alpha * d_traj, "scores": d_score},
        }


def make_adapter(config: Config) -> ReferenceAdapter:
    return ReferenceAdapter(config)
