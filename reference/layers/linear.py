"""Fully connected (dense) layer."""

import numpy as np


def linear(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """y = x W + b.

    Args:
        x: (..., d_in)
        weight: (d_in, d_out) -- the canonical layout is input-major (Keras' `kernel`);
            PyTorch's `nn.Linear.weight` is its transpose.
        bias: (d_out,)

    Returns:
        (..., d_out)
    """
    y = x @ weight  # [..., d_in] @ [d_in, d_out] -> [..., d_out]
    y += bias  # in place: no second (..., d_out) temporary (the agent-map keys and values: 315 MB each in float64 at B = 64)
    return y
