"""Position-wise feed-forward network."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class FeedForward(nn.Module):
    """FFN(x) = Dropout(Dropout(ELU(x W_1 + b_1)) W_2 + b_2)

    (Vaswani et al.'s Eq. 2 with the paper's ELU in place of ReLU; dropout after each dense
    layer in training, as the reference places it.)

    Parameters: hidden: Linear(E, F), output: Linear(F, E).
    """

    def __init__(self, embed_dim: int, ffn_dim: int, dropout: float):
        super().__init__()
        self.hidden = nn.Linear(embed_dim, ffn_dim)
        self.output = nn.Linear(ffn_dim, embed_dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        """x (..., E) -> (..., E)."""
        h = self.dropout(F.elu(self.hidden(x), inplace=True))  # [..., F]; in place on the layer's own output
        return self.dropout(self.output(h))  # [..., E]
