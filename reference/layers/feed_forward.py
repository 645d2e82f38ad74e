"""Position-wise feed-forward network."""

from __future__ import annotations

import numpy as np

from .activations import elu
from .dropout import dropout
from .linear import linear


def feed_forward(x: np.ndarray, params: dict[str, np.ndarray], rate: float = 0.0,
                 rng: np.random.Generator | None = None) -> np.ndarray:
    """FFN(x) = ELU(x W_1 + b_1) W_2 + b_2, dropout after each dense layer in training.

    (Vaswani et al.'s Eq. 2 with the paper's ELU in place of ReLU.)

    Args:
        x: (..., E); params: "hidden.weight" (E, F), "hidden.bias" (F),
            "output.weight" (F, E), "output.bias" (E).
    """
    h = dropout(elu(linear(x, params["hidden.weight"], params["hidden.bias"])), rate, rng)  # [..., F]
    return dropout(linear(h, params["output.weight"], params["output.bias"]), rate, rng)  # [..., E]
