"""Dropout (Srivastava et al., 2014), inverted: identity at inference."""

from __future__ import annotations

import numpy as np


def dropout(x: np.ndarray, rate: float, rng: np.random.Generator | None = None) -> np.ndarray:
    """Training: y = x * m / (1 - rate) with m ~ Bernoulli(1 - rate). Inference: y = x.

    The model runs in inference mode when `rng` is None, which is how every check in
    this project calls it; passing a generator turns on the training behaviour.
    """
    if rng is None or rate == 0.0:
        return x
    keep = rng.random(x.shape) >= rate
    return np.where(keep, x / (1.0 - rate), 0.0)
