"""Long short-term memory (Hochreiter and Schmidhuber, 1997), one layer, zero initial state."""

from __future__ import annotations

import numpy as np

from .activations import sigmoid

# Gate order in the canonical weights: the 4H columns are [i | f | g | o].
# This is Keras' and PyTorch's order; ONNX's LSTM uses [i | o | f | c] -- a classic porting bug.
GATE_ORDER = ("input", "forget", "cell", "output")


def lstm(x: np.ndarray, input_weight: np.ndarray, recurrent_weight: np.ndarray,
         bias: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Run an LSTM over time from h_0 = c_0 = 0.

        z_t = x_t W + h_{t-1} U + b                                [..., 4H]
        i_t = sigma(z_t[0:H])       f_t = sigma(z_t[H:2H])
        g_t = tanh(z_t[2H:3H])      o_t = sigma(z_t[3H:4H])
        c_t = f_t * c_{t-1} + i_t * g_t
        h_t = o_t * tanh(c_t)

    Args:
        x: (..., T, c_in)
        input_weight: W, (c_in, 4H)
        recurrent_weight: U, (H, 4H)
        bias: b, (4H,) -- a single bias (Keras' layout). PyTorch's `nn.LSTM` has two,
            b_ih + b_hh; their sum is this b.

    Returns:
        outputs h_1..h_T, (..., T, H), and the last output h_T, (..., H).
    """
    hidden = recurrent_weight.shape[0]
    inputs = x @ input_weight + bias  # [..., T, c_in] -> [..., T, 4H], all steps at once
    h = np.zeros(x.shape[:-2] + (hidden,), dtype=inputs.dtype)  # [..., H]
    c = np.zeros_like(h)
    outputs = []
    for t in range(x.shape[-2]):
        z = inputs[..., t, :] + h @ recurrent_weight  # [..., 4H]
        i = sigmoid(z[..., 0 * hidden : 1 * hidden])  # [..., 4H] -> [..., H], likewise f, g, o
        f = sigmoid(z[..., 1 * hidden : 2 * hidden])
        g = np.tanh(z[..., 2 * hidden : 3 * hidden])
        o = sigmoid(z[..., 3 * hidden : 4 * hidden])
        c = f * c + i * g
        h = o * np.tanh(c)
        outputs.append(h)
    return np.stack(outputs, axis=-2), h  # [..., T, H], [..., H]
