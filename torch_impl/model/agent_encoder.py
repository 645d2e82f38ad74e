"""Agent encoder (paper Fig. 2, left): Conv1d over time, then an LSTM; shared by all agents."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn

from ..layers import LSTM


class AgentEncoder(nn.Module):
    """a_n = LSTM(ELU(Conv1d(s_n)))_T   -- the LSTM's last output is agent n's feature.

    No dropout: neither the convolution nor the LSTM is a fully connected layer.

    The convolution is "valid" (no padding, stride 1): y[t] = b + sum_j W[j] x[t + j].

    Parameters: conv: Conv1d(S, C, k) (weight (C, S, k): the canonical (k, S, C) permuted (2, 1, 0));
    lstm: the single-bias LSTM(C, E).
    """

    def __init__(self, state_dim: int, conv_channels: int, conv_kernel: int, embed_dim: int):
        super().__init__()
        self.conv = nn.Conv1d(state_dim, conv_channels, conv_kernel)
        self.lstm = LSTM(conv_channels, embed_dim)

    def forward(self, agents: Tensor) -> Tensor:
        """agents (B, N, T_h, S), padded slots already zero -> features (B, N, E), one per slot."""
        b, n, t_h, s = agents.shape
        x = agents.reshape(b * n, t_h, s).transpose(1, 2)  # [B N, S, T_h]: channels first for Conv1d
        x = self.conv(x).transpose(1, 2)  # [B N, C, T_h - k + 1] -> [B N, T_h - k + 1, C]
        x = F.elu(x)
        _, last = self.lstm(x, return_sequences=False)  # [B N, E]
        return last.view(b, n, -1)  # [B, N, E]
