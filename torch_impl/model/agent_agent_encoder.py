"""Agent-agent encoder: one Transformer encoder layer, the target querying all agents."""

from __future__ import annotations

from torch import Tensor

from ..layers import EncoderBlock, MultiHeadAttention


class AgentAgentEncoder(EncoderBlock):
    """h = Block(a_0, MultiHead(a_0, {a_n : n present}))   -- the interaction feature.

    Query: the target's feature a_0 (slot 0). Keys and values: every present agent's
    feature, the target itself included (the self-loop); padded agents are masked.

    An `EncoderBlock` (norm1, ffn, norm2) with its attention, so the parameter names are the
    canonical ones: attention.{query,key,value,output}, norm1, ffn.{hidden,output}, norm2.
    """

    def __init__(self, embed_dim: int, num_heads: int, head_dim: int, ffn_dim: int, dropout: float,
                 eps: float, formulation: str = "fast"):
        super().__init__(embed_dim, ffn_dim, dropout, eps)
        self.attention = MultiHeadAttention(embed_dim, num_heads, head_dim, formulation)

    def forward(self, agent_features: Tensor, agents_mask: Tensor) -> tuple[Tensor, Tensor]:
        """agent_features (B, N, E), agents_mask (B, N) bool -> interaction (B, E), weights (B, H, N)."""
        target = agent_features[:, :1, :]  # [B, 1, E]
        attended, weights = self.attention(target, agent_features, agents_mask)  # [B, 1, E], [B, H, 1, N]
        h = super().forward(target, attended)  # [B, 1, E]
        return h[:, 0, :], weights[:, :, 0, :]  # [B, E], [B, H, N]
