"""Long short-term memory (Hochreiter and Schmidhuber, 1997) with a single bias, as in Keras."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor, nn

# Gate order of the 4H rows (and of the canonical 4H columns): [i | f | g | o], PyTorch's and
# Keras' order. ONNX's LSTM uses [i | o | f | c] -- a classic porting bug.
GATE_ORDER = ("input", "forget", "cell", "output")


class LSTM(nn.Module):
    """One LSTM layer over time from h_0 = c_0 = 0, returning every output and the last:

        z_t = W_ih x_t + W_hh h_{t-1} + b                           [..., 4H]
        i_t = sigma(z_t[0:H])       f_t = sigma(z_t[H:2H])
        g_t = tanh(z_t[2H:3H])      o_t = sigma(z_t[3H:4H])
        c_t = f_t * c_{t-1} + i_t * g_t
        h_t = o_t * tanh(c_t)

    Unlike `nn.LSTM` there is ONE bias b (nn.LSTM's b_ih + b_hh), so the canonical weights
    round-trip losslessly and the parameter count is the paper's.

    Parameters: weight_ih (4H, C), weight_hh (4H, H), bias (4H,) -- nn.LSTM's names and layouts
    (the canonical `input_weight` / `recurrent_weight` are their transposes).
    """

    def __init__(self, input_size: int, hidden_size: int):
        super().__init__()
        self.hidden_size = hidden_size
        self.weight_ih = nn.Parameter(torch.empty(4 * hidden_size, input_size))
        self.weight_hh = nn.Parameter(torch.empty(4 * hidden_size, hidden_size))
        self.bias = nn.Parameter(torch.empty(4 * hidden_size))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.hidden_size)  # nn.LSTM's default
        for p in (self.weight_ih, self.weight_hh, self.bias):
            nn.init.uniform_(p, -bound, bound)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """x (S, T, C), T >= 1 -> outputs (S, T, H), last output h_T (S, H). S is any flattened batch.

        One matmul projects the inputs of all T steps; the recurrent matmul and the gates run
        per step. T is a static shape, so `torch.compile` / `torch.export` unroll the loop into
        plain ops (which Inductor fuses).

        (ATen's fused LSTM kernel, `torch.lstm` with a zero second bias, is ~1.5x faster in
        eager on CPU but is not used: for a batch of one sequence its result changes with
        `torch.is_grad_enabled()`, so an inference run and a gradient run of the same input
        could differ, and Inductor cannot compile it.)
        """
        hidden = self.hidden_size
        inputs = F.linear(x.transpose(0, 1), self.weight_ih, self.bias)  # [S, T, C] -> [T, S, 4H], all steps
        h = x.new_zeros(x.shape[0], hidden)  # [S, H]
        c = torch.zeros_like(h)
        recurrent = self.weight_hh.t()  # [H, 4H]
        outputs = []
        for t in range(x.shape[1]):
            z = torch.addmm(inputs[t], h, recurrent)  # [S, 4H]
            i, f, g, o = z.chunk(4, dim=-1)  # [S, H] each, gate order [i | f | g | o]
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=1), h  # [S, T, H], [S, H]
