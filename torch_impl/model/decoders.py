"""Mode-wise decoders: two four-layer MLPs, weights shared across modes."""

from __future__ import annotations

from torch import Tensor

from ..layers import MLP


class TrajectoryDecoder(MLP):
    """Y_m = MLP_traj([a_0, h, z_m]) reshaped to (T_f, 2): mode m's future positions."""

    def __init__(self, d_in: int, hidden: tuple[int, ...], future_steps: int, dropout: float):
        super().__init__(d_in, hidden, 2 * future_steps, dropout)
        self.future_steps = future_steps

    def forward(self, decoder_input: Tensor) -> Tensor:
        """decoder_input (B, M, 3E) -> (B, M, T_f, 2), (x, y) interleaved per step in the output layer."""
        y = super().forward(decoder_input)  # [B, M, 2 T_f]
        return y.view(*y.shape[:-1], self.future_steps, 2)  # [B, M, T_f, 2]


class ScoreDecoder(MLP):
    """s_m = MLP_score([a_0, h, z_m]): one unnormalised score (logit) per mode."""

    def __init__(self, d_in: int, hidden: tuple[int, ...], dropout: float):
        super().__init__(d_in, hidden, 1, dropout)

    def forward(self, decoder_input: Tensor) -> Tensor:
        """decoder_input (B, M, 3E) -> (B, M)."""
        return super().forward(decoder_input)[..., 0]  # [B, M, 1] -> [B, M]


__all__ = ["ScoreDecoder", "TrajectoryDecoder"]
