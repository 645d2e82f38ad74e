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
    return x @ weight + bias  # [..., d_in] @ [d_in, d_out] -> [..., d_out]
