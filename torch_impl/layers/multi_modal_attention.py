"""The paper's multi-modal attention: multi-head attention whose heads are kept apart."""

from __future__ import annotations

from torch import Tensor, nn

from .attention import _check_formulation, attend


class MultiModalAttention(nn.Module):
    """head_m = Attention(q W_Q^m + b_Q^m, X W_K^m + b_K^m, X W_V^m + b_V^m),  m = 1 .. M.

    Unlike multi-head attention there is no Concat and no output projection W_O: each head's
    output is returned on its own, as the feature of one mode of the prediction (paper,
    Sec. III-B). Each head has its own attention distribution over the keys, which lets
    different modes look at different lanes. The per-head width is E, since each head's
    output is an E-wide mode feature (so M E = 1536 for the paper: not `nn.MultiheadAttention`).

    `formulation="fast"` (default) folds the key projection into the query and applies the
    value projection after the weighted sum; "literal" projects all K keys and values first.
    Both compute the same function (see `attention.attend`); the fast one is ~K times
    cheaper in the projections, which dominate the literal forward pass.

    Parameters (torch layout, (out, in)): query, key, value: Linear(E, M E); mode m owns rows [m E, (m + 1) E).
    """

    def __init__(self, embed_dim: int, num_modes: int, formulation: str = "fast"):
        super().__init__()
        self.embed_dim, self.num_modes = embed_dim, num_modes
        self.formulation = _check_formulation(formulation)
        width = num_modes * embed_dim
        self.query = nn.Linear(embed_dim, width)
        self.key = nn.Linear(embed_dim, width)
        self.value = nn.Linear(embed_dim, width)

    def forward(self, query: Tensor, keys: Tensor, key_mask: Tensor) -> tuple[Tensor, Tensor]:
        """query (B, E), keys (B, K, E), key_mask (B, K) bool -> mode features (B, M, E), weights (B, M, K)."""
        b = query.shape[0]
        q = self.query(query).view(b, self.num_modes, 1, self.embed_dim)  # [B, E] -> [B, M E] -> [B, M, 1, E]
        heads, weights = attend(q, keys, key_mask, self.key, self.value, self.formulation)  # [B, M, 1, E], [B, M, 1, K]
        return heads[:, :, 0, :], weights[:, :, 0, :]  # [B, M, E], [B, M, K]
