"""The multilayer perceptron of both decoders."""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor, nn


class MLP(nn.Module):
    """x_{i+1} = Dropout(ELU(x_i W_i + b_i)) for the hidden layers; the last layer is linear.

    Parameters: layers.{i}: Linear(widths[i], widths[i + 1]) for widths = (d_in, *hidden, d_out).
    """

    def __init__(self, d_in: int, hidden: tuple[int, ...], d_out: int, dropout: float):
        super().__init__()
        widths = (d_in, *hidden, d_out)
        self.layers = nn.ModuleList(nn.Linear(widths[i], widths[i + 1]) for i in range(len(widths) - 1))
        self.dropout = nn.Dropout(dropout)

    def forward(self, x: Tensor) -> Tensor:
        """x (..., d_in) -> (..., d_out)."""
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x)  # [..., widths[i + 1]]
            if i < last:
                x = self.dropout(F.elu(x, inplace=True))  # in place on the layer's own output
        return x
