"""Scaled dot-product attention with a key mask, in two exact formulations, and multi-head attention.

Convention (the reference's, as in ONNX): a query whose keys are all masked attends to
nothing. Its weights are all zero and its output is the zero vector, never NaN. This holds
for K = 0 keys too.

The attention core is shared by both encoders. It takes the queries already projected and
split into heads, and the *unprojected* keys/values x_i (the same tensor for both), together
with the key and value projections. Two formulations compute the same function:

literal (`literal_attention`) -- project every key and value, then attend (Vaswani et al., 2017, Eq. 1):

    k_i = W_K x_i + b_K,  v_i = W_V x_i + b_V,  a = softmax_masked(q . k_i / sqrt(d)),  out = sum_i a_i v_i

folded (`folded_attention`, the "fast" formulation) -- the same numbers without projecting the keys and values:

    q . k_i = (W_K^T q) . x_i + q . b_K            fold W_K into the query instead; the key bias adds
                                                   a constant per query (which the softmax removes)
    sum_i a_i (W_V x_i + b_V) = W_V (sum_i a_i x_i) + (sum_i a_i) b_V
                                                   sum_i a_i is 1, or 0 for an all-masked query,
                                                   which keeps the zero-output convention exact

With K keys of width E, H heads of width d and Q queries, the literal form costs about
2 K E H d multiply-adds per batch element for the projections; the folded one about
2 H Q (K E + E d). For the agent-map encoder (K = 400, Q = 1, H = 6, d = E = 256) that is
315 M against 2 M, ~150x fewer.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

FORMULATIONS = ("fast", "literal")


def masked_softmax(scores: Tensor, key_mask: Tensor) -> Tensor:
    """a_i = m_i exp(s_i - s_max) / sum_j m_j exp(s_j - s_max), over the last axis.

    s_max is the largest unmasked score (a constant shift, so it is detached: the value and
    the gradient are those of the plain softmax); masked entries get exactly 0 and an
    all-masked row gets all zeros. Scores at masked positions never enter the arithmetic,
    so whatever they hold (inf, NaN) changes neither the values nor the gradients; they are
    replaced by -inf before the shift, so that they exponentiate to exactly 0 whatever
    s_max is (nothing masked overflows: exp(0 - s_max) would be inf for s_max < -88 in
    float32, and its backward 0 * inf = NaN, which `detect_anomaly` reports), and the
    replacement passes no gradient back to them.

    Args:
        scores: (..., K)
        key_mask: (..., K) bool, broadcastable to `scores`; True = the key is present.
    """
    if scores.shape[-1] == 0:  # a static shape, not a value: no keys at all, nothing to attend to
        return torch.zeros_like(scores)
    present = torch.where(key_mask, scores, float("-inf"))  # [..., K]: masked scores replaced, never read
    s_max = present.amax(dim=-1, keepdim=True).detach()  # [..., 1]
    s_max = torch.where(torch.isfinite(s_max), s_max, 0.0)  # all-masked rows: -inf -> 0
    e = torch.exp(present - s_max)  # [..., K]: masked positions exp(-inf) = 0 exactly, gradient 0
    total = e.sum(dim=-1, keepdim=True)  # [..., 1]: >= 1 where a key is present, 0 where none is
    return e / torch.where(total > 0, total, 1.0)


def _check_formulation(formulation: str) -> str:
    if formulation not in FORMULATIONS:
        raise ValueError(f"attention: expected one of {FORMULATIONS}, got {formulation!r}")
    return formulation


def literal_attention(q: Tensor, x: Tensor, key_mask: Tensor, key: nn.Linear,
                      value: nn.Linear) -> tuple[Tensor, Tensor]:
    """head_h = sum_i a_hi v_hi,  a_h = softmax_masked(q_h . k_hi / sqrt(d)),
    k_hi = W_K^h x_i + b_K^h,  v_hi = W_V^h x_i + b_V^h   (Vaswani et al., 2017, Eq. 1).

    Args:
        q: (B, H, Q, d) projected queries, head h in [:, h]
        x: (B, K, E) keys = values, before their projections
        key_mask: (B, K) bool; True = the key is present
        key, value: nn.Linear(E, H d); head h owns output rows [h d, (h + 1) d)

    Returns:
        head outputs (B, H, Q, d) and attention weights (B, H, Q, K).
    """
    b, h, n_q, d = q.shape
    n_k = x.shape[1]
    k = key(x).view(b, n_k, h, d).transpose(1, 2)  # [B, K, E] -> [B, K, H d] -> [B, H, K, d]
    v = value(x).view(b, n_k, h, d).transpose(1, 2)  # [B, H, K, d]
    scores = (q @ k.transpose(-1, -2)) / math.sqrt(d)  # [B, H, Q, d] @ [B, H, d, K] -> [B, H, Q, K]
    weights = masked_softmax(scores, key_mask[:, None, None, :])  # [B, H, Q, K]
    return weights @ v, weights  # [B, H, Q, K] @ [B, H, K, d] -> [B, H, Q, d]


def folded_attention(q: Tensor, x: Tensor, key_mask: Tensor, key: nn.Linear,
                     value: nn.Linear) -> tuple[Tensor, Tensor]:
    """The same function as `literal_attention`, without projecting the keys and values:

        q_h . k_hi = ((W_K^h)^T q_h) . x_i + q_h . b_K^h
        head_h     = W_V^h (sum_i a_hi x_i) + (sum_i a_hi) b_V^h

    Arguments and returns as `literal_attention`.
    """
    b, h, n_q, d = q.shape
    n_k, e = x.shape[1], x.shape[2]
    w_k = key.weight.view(h, d, e)  # [H d, E] -> [H, d, E]: W_K^h as (d, E)
    w_v = value.weight.view(h, d, e)  # [H, d, E]
    q_folded = torch.einsum("bhqd,hde->bhqe", q, w_k)  # [B, H, Q, E]: (W_K^h)^T q_h
    scores = q_folded.reshape(b, h * n_q, e) @ x.transpose(1, 2)  # [B, H Q, E] @ [B, E, K] -> [B, H Q, K]
    # q . b_K is constant over the keys, so the softmax removes it; it is kept (H Q d multiply-adds)
    # so that the scores are the literal ones and b_K stays in the graph like every other
    # parameter (a parameter without gradient trips DistributedDataParallel's unused-parameter check).
    key_offset = (q * key.bias.view(1, h, 1, d)).sum(dim=-1)  # [B, H, Q]
    scores = (scores.view(b, h, n_q, n_k) + key_offset[..., None]) / math.sqrt(d)  # [B, H, Q, K]
    weights = masked_softmax(scores, key_mask[:, None, None, :])  # [B, H, Q, K]
    pooled = (weights.reshape(b, h * n_q, n_k) @ x).view(b, h, n_q, e)  # [B, H Q, K] @ [B, K, E] -> [B, H, Q, E]
    heads = torch.einsum("bhqe,hde->bhqd", pooled, w_v)  # [B, H, Q, d]: W_V^h sum_i a_i x_i
    mass = weights.sum(dim=-1, keepdim=True)  # [B, H, Q, 1]: 1, or 0 when every key is masked
    return heads + mass * value.bias.view(1, h, 1, d), weights  # [B, H, Q, d]


_ATTENTION = {"fast": folded_attention, "literal": literal_attention}


def attend(q: Tensor, x: Tensor, key_mask: Tensor, key: nn.Linear, value: nn.Linear,
           formulation: str = "fast") -> tuple[Tensor, Tensor]:
    """`folded_attention` ("fast") or `literal_attention` ("literal"): the same function."""
    return _ATTENTION[_check_formulation(formulation)](q, x, key_mask, key, value)


class MultiHeadAttention(nn.Module):
    """MultiHead(Q, X) = Concat(head_1, ..., head_H) W_O + b_O,
    head_h = Attention(Q W_Q^h + b_Q^h, X W_K^h + b_K^h, X W_V^h + b_V^h).

    The per-head width d is its own setting: H d need not equal the model width E (the
    paper's 6 heads on 256-wide features use d = 256, H d = 1536), which is why this is not
    `nn.MultiheadAttention`. Keys and values are the same tensor.

    Parameters (torch layout, (out, in)): query, key, value: Linear(E, H d); output: Linear(H d, E).
    """

    def __init__(self, embed_dim: int, num_heads: int, head_dim: int, formulation: str = "fast"):
        super().__init__()
        self.num_heads, self.head_dim = num_heads, head_dim
        self.formulation = _check_formulation(formulation)
        width = num_heads * head_dim
        self.query = nn.Linear(embed_dim, width)
        self.key = nn.Linear(embed_dim, width)
        self.value = nn.Linear(embed_dim, width)
        self.output = nn.Linear(width, embed_dim)

    def forward(self, query: Tensor, keys: Tensor, key_mask: Tensor) -> tuple[Tensor, Tensor]:
        """query (B, Q, E), keys (B, K, E), key_mask (B, K) bool -> output (B, Q, E), weights (B, H, Q, K)."""
        b, n_q, _ = query.shape
        q = self.query(query).view(b, n_q, self.num_heads, self.head_dim).transpose(1, 2)  # [B, H, Q, d]
        heads, weights = attend(q, keys, key_mask, self.key, self.value, self.formulation)  # [B, H, Q, d]
        concat = heads.transpose(1, 2).reshape(b, n_q, self.num_heads * self.head_dim)  # [B, Q, H d]
        return self.output(concat), weights  # [B, Q, E], [B, H, Q, K]
