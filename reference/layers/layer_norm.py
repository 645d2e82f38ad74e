"""Layer normalisation (Ba et al., 2016)."""

import numpy as np


def layer_norm(x: np.ndarray, gamma: np.ndarray, beta: np.ndarray, eps: float) -> np.ndarray:
    """LN(x) = gamma * (x - mu) / sqrt(sigma^2 + eps) + beta over the last axis.

    mu and sigma^2 are the mean and the biased (1/d) variance of the last axis.

    Args:
        x: (..., d); gamma, beta: (d,)
    """
    mu = np.mean(x, axis=-1, keepdims=True)  # [..., d] -> [..., 1]
    var = np.mean((x - mu) ** 2, axis=-1, keepdims=True)  # [..., 1]
    return gamma * (x - mu) / np.sqrt(var + eps) + beta
