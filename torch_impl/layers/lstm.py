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

    def forward(self, x: Tensor, return_sequences: bool = True) -> tuple[Tensor | None, Tensor]:
        """x (S, T, C), T >= 1 -> outputs (S, T, H) (None with `return_sequences=False`), last
        output h_T (S, H). S is any flattened batch.

        Two computations of the same z_t and gates, chosen by whether autograd records:

        inference (no gradient is recorded: `torch.no_grad`, `torch.inference_mode`, or no
        tensor requiring one; and not under `torch.compile` / `torch.export`): ATen's fused
        LSTM (`torch.lstm` with a zero second bias; oneDNN's RNN kernel in float32 on CPU),
        one call for all T steps.

        gradient runs, compiled and exported graphs: `_stepwise`, one matmul per step of
        [x_t, h_{t-1}] with the stacked kernel [W_ih | W_hh]^T and the gates as separate ops
        (T is a static shape: `torch.compile` / `torch.export` unroll the loop into plain ops,
        which Inductor fuses, and the ONNX export has no LSTM operator to map).

        The two round differently (the fused kernel sums the input and recurrent products in
        another order). Measured over the paper's and the small sizes, S = 1, 11, 704, inputs
        of scale 3: max |fused - stepwise| = 4.4e-7 in float32 and 1.3e-15 in float64, on
        outputs of magnitude < 1 (tests/test_torch_layers.py allows 1e-6 and 1e-13): far
        inside the suite's float32 tolerances, but an inference run and a gradient run of the
        same input agree to rounding, not to the bit (tests/test_torch_forward.py).

        Why not the input projections of all steps in one matmul, with only h W_hh in the
        loop: the (T, S, 4H) buffer (46 MB for the paper's batch of 64) is written and read
        back once per forward and, above the allocator's reuse threshold, page-faulted in
        afresh each time; measured on the 2-core dev machine (1 thread, paper sizes, S = 704):
        inference 195-210 ms against 150-165 ms stepwise and fused; a gradient run 500 ms
        against 390 ms stepwise (ATen's fused LSTM with autograd: 480-500 ms, which is why
        gradient runs stay stepwise). At S = 11 (a batch of one) the fused kernel takes
        2.8 ms against 5.0 ms stepwise.
        """
        if _records_gradient(x, self) or torch.compiler.is_compiling():
            return self._stepwise(x, return_sequences)
        return self._fused(x, return_sequences)

    def _stepwise(self, x: Tensor, return_sequences: bool) -> tuple[Tensor | None, Tensor]:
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
        return (torch.stack(outputs, dim=1) if return_sequences else None), h  # [S, T, H], [S, H]

    def _fused(self, x: Tensor, return_sequences: bool) -> tuple[Tensor | None, Tensor]:
        state = x.new_zeros(1, x.shape[0], self.hidden_size)  # h_0 = c_0 = 0: [1 layer, S, H]
        params = (self.weight_ih, self.weight_hh, self.bias, torch.zeros_like(self.bias))  # b_ih = b, b_hh = 0
        outputs, h, _ = torch.lstm(x, (state, state), params, True, 1, 0.0, False, False, True)  # batch first
        return (outputs if return_sequences else None), h[0]  # [S, T, H], [S, H]


def _records_gradient(x: Tensor, module: nn.Module) -> bool:
    """Whether autograd records this call: grad mode on and a tensor that requires a gradient."""
    return torch.is_grad_enabled() and (x.requires_grad or any(p.requires_grad for p in module.parameters()))
