"""The post-norm residual part of the Transformer encoder layer, shared by both encoders."""

from __future__ import annotations

from torch import Tensor, nn

from .feed_forward import FeedForward


class EncoderBlock(nn.Module):
    """Post-norm residual block around an attention output (Vaswani et al., 2017):

        x = LN_1(query + Dropout(attended))
        y = LN_2(x + FFN(x))

    `attended` is the attention's output for this query: multi-head attention's (..., E) in
    the agent-agent encoder; in the agent-map encoder one mode's head output, with `query`
    broadcast over the modes (..., M, E), so the norms and the FFN act per mode with shared
    weights. The attention itself is not part of this module.

    Parameters: norm1, norm2: LayerNorm(E) (biased variance, eps inside the square root); ffn.
    """

    def __init__(self, embed_dim: int, ffn_dim: int, dropout: float, eps: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(embed_dim, eps=eps)
        self.ffn = FeedForward(embed_dim, ffn_dim, dropout)
        self.norm2 = nn.LayerNorm(embed_dim, eps=eps)
        self.dropout = nn.Dropout(dropout)

    def forward(self, query: Tensor, attended: Tensor) -> Tensor:
        """query, attended broadcastable to (..., E) -> (..., E)."""
        x = self.norm1(query + self.dropout(attended))  # [..., E]
        return self.norm2(x + self.ffn(x))  # [..., E]
