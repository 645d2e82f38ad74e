"""Mode-wise decoders: two four-layer MLPs, weights shared across modes."""

from __future__ import annotations

import numpy as np

from ..layers import dropout, elu, linear


def mlp(x: np.ndarray, params: dict[str, np.ndarray], rate: float = 0.0,
        rng: np.random.Generator | None = None) -> np.ndarray:
    """x_{i+1} = Dropout(ELU(x_i W_i + b_i)) for the hidden layers i < n - 1; the last layer
    is linear, with no activation and no dropout: y = x_{n-1} W_{n-1} + b_{n-1}.

    Args:
        x: (..., d_0); params: "layers.{i}.weight" (d_i, d_{i+1}), "layers.{i}.bias" (d_{i+1},)
            for i = 0 .. n - 1 (n layers)

    Returns:
        (..., d_n), the last layer's width.
    """
    n_layers = len([k for k in params if k.endswith(".weight")])
    for i in range(n_layers):
        x = linear(x, params[f"layers.{i}.weight"], params[f"layers.{i}.bias"])  # [..., d_i] -> [..., d_{i+1}]
        if i < n_layers - 1:
            x = dropout(elu(x), rate, rng)
    return x


def trajectory_decoder(decoder_input: np.ndarray, params: dict[str, np.ndarray], future_steps: int,
                       rate: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Y_m = MLP_traj([a_0, h, z_m]) reshaped to (T_f, 2): mode m's future positions.

    Args:
        decoder_input: (B, M, 3E) = [target feature, interaction feature, mode map feature]

    Returns:
        (B, M, T_f, 2) in the target-centred frame.
    """
    y = mlp(decoder_input, params, rate, rng)  # [B, M, 3E] -> [B, M, 2 T_f]
    return y.reshape(*y.shape[:-1], future_steps, 2)  # [B, M, T_f, 2], (x, y) interleaved per step


def score_decoder(decoder_input: np.ndarray, params: dict[str, np.ndarray], rate: float = 0.0,
                  rng: np.random.Generator | None = None) -> np.ndarray:
    """s_m = MLP_score([a_0, h, z_m]): one unnormalised score (logit) per mode, (B, M)."""
    return mlp(decoder_input, params, rate, rng)[..., 0]  # [B, M, 1] -> [B, M]
