"""Long short-term memory (Hochreiter and Schmidhuber, 1997) with a single bias, as in Keras."""

from __future__ import annotations

import math

import torch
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

        Each step is ONE matmul of the concatenation [x_t, h_{t-1}] with the stacked kernel
        [W_ih | W_hh]^T, plus the gates: the same z_t as above. The inputs of all steps are
        not projected ahead in one matmul: that (T, S, 4H) buffer (46 MB for the paper's
        batch of 64) is written and read back once per forward, and, above the allocator's
        reuse threshold, page-faulted in afresh each time; per step the (S, 4H) block stays in
        cache (measured on the 2-core dev machine, 1 thread: ~20% less CPU time for the paper's
        agent encoder, 704 sequences of 16 steps). T is a static shape, so `torch.compile` /
        `torch.export` unroll the loop into plain ops (which Inductor fuses).

        (ATen's fused LSTM kernel, `torch.lstm` with a zero second bias, needs ~20% less CPU
        time again and in torch 2.13 it compiles and exports, but it is not used: in float32,
        for a batch of one sequence, its result changes with `torch.is_grad_enabled()`
        (measured 1.8e-7), so an inference run and a gradient run of the same input could differ.)
        """
        hidden = self.hidden_size
        kernel = torch.cat([self.weight_ih, self.weight_hh], dim=1).t()  # [4H, C + H] -> [C + H, 4H]
        h = x.new_zeros(x.shape[0], hidden)  # [S, H]
        c = torch.zeros_like(h)
        steps = x.transpose(0, 1)  # [S, T, C] -> [T, S, C] (a view)
        outputs = []
        for t in range(x.shape[1]):
            z = torch.addmm(self.bias, torch.cat([steps[t], h], dim=1), kernel)  # [S, C + H] @ [C + H, 4H] -> [S, 4H]
            i, f, g, o = z.chunk(4, dim=-1)  # [S, H] each, gate order [i | f | g | o]
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h = torch.sigmoid(o) * torch.tanh(c)
            outputs.append(h)
        return torch.stack(outputs, dim=1), h  # [S, T, H], [S, H]
