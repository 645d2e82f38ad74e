"""Agent encoder (paper Fig. 2, left): Conv1d over time, then an LSTM; shared by all agents."""

from __future__ import annotations

import numpy as np

from ..layers import conv1d, elu, lstm


def agent_encoder(agents: np.ndarray, params: dict[str, np.ndarray]) -> np.ndarray:
    """a_n = LSTM(ELU(Conv1d(s_n)))_T   -- the LSTM's last output is agent n's feature.

    The ELU after the convolution is ours (the paper names ELU for its dense layers and is
    silent on the convolution's activation). Neither the convolution nor the LSTM is a fully
    connected layer, so no dropout here (the paper puts dropout after every fully connected layer).

    Args:
        agents: (B, N, T_h, S) agent histories (padded slots already zero)
        params: "conv.weight" (k, S, C), "conv.bias" (C,), "lstm.input_weight" (C, 4E),
            "lstm.recurrent_weight" (E, 4E), "lstm.bias" (4E,)

    Returns:
        (B, N, E) one feature per agent (padded agents get a feature too; it is masked later).
    """
    x = conv1d(agents, params["conv.weight"], params["conv.bias"])  # [B, N, T_h, S] -> [B, N, T_h - k + 1, C]
    x = elu(x)
    _, last = lstm(x, params["lstm.input_weight"], params["lstm.recurrent_weight"], params["lstm.bias"])  # [B, N, E]
    return last
