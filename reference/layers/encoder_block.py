"""The Transformer encoder block shared by the agent-agent and agent-map encoders."""

from __future__ import annotations

import numpy as np

from .dropout import dropout
from .feed_forward import feed_forward
from .layer_norm import layer_norm


def transformer_encoder_block(query: np.ndarray, attended: np.ndarray, params: dict[str, np.ndarray],
                              eps: float, rate: float = 0.0,
                              rng: np.random.Generator | None = None) -> np.ndarray:
    """Post-norm residual block around an attention output (Vaswani et al., 2017):

        x = LN_1(query + Dropout(attended))
        y = LN_2(x + FFN(x))

    `attended` is the attention's output for this query: multi-head attention's (..., E) in
    the agent-agent encoder; in the agent-map encoder, one mode's head output, with `query`
    broadcast over the modes (..., M, E), so norms and FFN are applied per mode with shared
    weights.

    Args:
        query, attended: broadcastable to (..., E)
        params: "norm1.weight", "norm1.bias", "norm2.weight", "norm2.bias" (E,) and "ffn.*"
    """
    x = layer_norm(query + dropout(attended, rate, rng), params["norm1.weight"], params["norm1.bias"], eps)
    ffn = {name[len("ffn."):]: value for name, value in params.items() if name.startswith("ffn.")}
    return layer_norm(x + feed_forward(x, ffn, rate, rng), params["norm2.weight"], params["norm2.bias"], eps)
