"""Scaled dot-product attention with a key mask, and multi-head attention.

Convention (as in ONNX's reference): a query whose keys are all masked attends to nothing.
Its weights are all zero and its output is the zero vector, never NaN.
"""

from __future__ import annotations

import numpy as np

from .linear import linear


def masked_softmax(scores: np.ndarray, key_mask: np.ndarray) -> np.ndarray:
    """a_i = m_i exp(s_i - s_max) / sum_j m_j exp(s_j - s_max), over the last axis.

    s_max is the largest unmasked score; masked entries get exactly 0 and an all-masked
    row gets all zeros. Scores at masked positions never enter the arithmetic, so
    whatever they hold (inf, NaN) changes nothing.

    Args:
        scores: (..., K)
        key_mask: (..., K) bool, broadcastable to `scores`; True = the key is present.
    """
    key_mask = np.broadcast_to(key_mask, scores.shape)
    masked = np.where(key_mask, scores, -np.inf)
    s_max = np.max(masked, axis=-1, keepdims=True, initial=-np.inf)  # [..., 1]
    s_max = np.where(np.isfinite(s_max), s_max, 0.0)  # all-masked rows
    e = np.exp(np.where(key_mask, scores - s_max, -np.inf))  # masked -> exp(-inf) = 0, never computed from them
    total = np.sum(e, axis=-1, keepdims=True)  # [..., 1]
    return e / np.where(total > 0, total, 1.0)


def scaled_dot_product_attention(q: np.ndarray, k: np.ndarray, v: np.ndarray,
                                 key_mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Attention(Q, K, V) = softmax_masked(Q K^T / sqrt(d_k)) V   (Vaswani et al., 2017, Eq. 1).

    Args:
        q: (..., Q, d_k); k: (..., K, d_k); v: (..., K, d_v)
        key_mask: (..., K) bool; True = the key is present.

    Returns:
        output (..., Q, d_v) and the attention weights (..., Q, K).
    """
    d_k = q.shape[-1]
    scores = q @ np.swapaxes(k, -1, -2) / np.sqrt(d_k)  # [..., Q, d_k] @ [..., d_k, K] -> [..., Q, K]
    weights = masked_softmax(scores, key_mask[..., None, :])  # [..., Q, K]
    return weights @ v, weights  # [..., Q, K] @ [..., K, d_v] -> [..., Q, d_v]


def split_heads(x: np.ndarray, num_heads: int) -> np.ndarray:
    """(..., S, H * d) -> (..., H, S, d): head h owns columns [h d, (h + 1) d)."""
    *lead, steps, width = x.shape
    x = x.reshape(*lead, steps, num_heads, width // num_heads)  # [..., S, H, d]
    return np.swapaxes(x, -2, -3)  # [..., H, S, d]


def multi_head_attention(query: np.ndarray, keys: np.ndarray, key_mask: np.ndarray,
                         params: dict[str, np.ndarray], num_heads: int) -> tuple[np.ndarray, np.ndarray]:
    """MultiHead(Q, K, V) = Concat(head_1, ..., head_H) W_O + b_O,
    head_h = Attention(Q W_Q^h + b_Q^h, K W_K^h + b_K^h, V W_V^h + b_V^h).

    The per-head width d is its own setting (H d need not equal the model width: the
    paper's 6 heads on 256-wide features have d = 256, H d = 1536).

    Args:
        query: (..., Q, E); keys: (..., K, E) -- keys and values are the same tensor here.
        key_mask: (..., K) bool
        params: "query.weight" (E, H d), "query.bias" (H d), likewise "key.*", "value.*";
            "output.weight" (H d, E), "output.bias" (E).

    Returns:
        output (..., Q, E) and attention weights (..., H, Q, K).
    """
    q = split_heads(linear(query, params["query.weight"], params["query.bias"]), num_heads)  # [..., H, Q, d]
    k = split_heads(linear(keys, params["key.weight"], params["key.bias"]), num_heads)  # [..., H, K, d]
    v = split_heads(linear(keys, params["value.weight"], params["value.bias"]), num_heads)  # [..., H, K, d]
    heads, weights = scaled_dot_product_attention(q, k, v, key_mask[..., None, :])  # [..., H, Q, d], [..., H, Q, K]
    heads = np.swapaxes(heads, -2, -3)  # [..., Q, H, d]
    concat = heads.reshape(*heads.shape[:-2], -1)  # [..., Q, H d]
    return linear(concat, params["output.weight"], params["output.bias"]), weights  # [..., Q, E]
