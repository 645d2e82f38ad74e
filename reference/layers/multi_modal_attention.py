"""The paper's multi-modal attention: multi-head attention whose heads are kept apart."""

from __future__ import annotations

import numpy as np

from .attention import scaled_dot_product_attention, split_heads
from .linear import linear


def multi_modal_attention(query: np.ndarray, keys: np.ndarray, key_mask: np.ndarray,
                          params: dict[str, np.ndarray], num_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """head_m = Attention(q W_Q^m + b_Q^m, X W_K^m + b_K^m, X W_V^m + b_V^m),  m = 1 .. M.

    Unlike multi-head attention there is no Concat and no output projection W_O: each head's
    output is returned on its own, as the feature of one mode of the prediction (paper,
    Sec. III-B, "multi-modal attention"). Each head has its own attention distribution over
    the keys, which is what lets different modes look at different lanes.

    Args:
        query: (..., E) -- one query (the interaction feature)
        keys: (..., K, E) -- keys and values (all waypoint features)
        key_mask: (..., K) bool
        params: "query.weight" (E, M d), "query.bias" (M d), likewise "key.*", "value.*";
            head m owns columns [m d, (m + 1) d).
        num_modes: M, the number of heads = modes.

    Returns:
        mode features (..., M, d) and attention weights (..., M, K).
    """
    q = linear(query[..., None, :], params["query.weight"], params["query.bias"])  # [..., 1, M d]
    q = split_heads(q, num_modes)  # [..., M, 1, d]
    k = split_heads(linear(keys, params["key.weight"], params["key.bias"]), num_modes)  # [..., M, K, d]
    v = split_heads(linear(keys, params["value.weight"], params["value.bias"]), num_modes)  # [..., M, K, d]
    heads, weights = scaled_dot_product_attention(q, k, v, key_mask[..., None, :])  # [..., M, 1, d], [..., M, 1, K]
    return heads[..., 0, :], weights[..., 0, :]  # [..., M, d], [..., M, K]
