"""One-dimensional convolution over time (cross-correlation, as in every DL framework)."""

import numpy as np


def conv1d(x: np.ndarray, weight: np.ndarray, bias: np.ndarray) -> np.ndarray:
    """y[t] = b + sum_{j=0}^{k-1} x[t + j] W[j],   t = 0 .. T - k   ("valid" padding, stride 1).

    Args:
        x: (..., T, c_in) -- time before channels
        weight: (k, c_in, c_out) -- Keras' Conv1D kernel layout; PyTorch's `nn.Conv1d.weight`
            is (c_out, c_in, k), i.e. this array transposed with axes (2, 1, 0).
        bias: (c_out,)

    Returns:
        (..., T - k + 1, c_out)
    """
    k = weight.shape[0]
    steps = x.shape[-2] - k + 1
    if steps < 1:
        raise ValueError(f"conv1d: x has {x.shape[-2]} time steps, fewer than the kernel's {k}")
    y = np.zeros(x.shape[:-2] + (steps, weight.shape[2]), dtype=np.result_type(x, weight))
    for j in range(k):  # one tap of the kernel at a time
        y += x[..., j : j + steps, :] @ weight[j]  # [..., steps, c_in] @ [c_in, c_out]
    return y + bias  # [..., T - k + 1, c_out]
