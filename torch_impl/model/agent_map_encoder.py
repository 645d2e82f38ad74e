"""Agent-map encoder: the Transformer encoder layer with multi-modal attention over all waypoints."""

from __future__ import annotations

from torch import Tensor

from ..layers import EncoderBlock, MultiModalAttention


class AgentMapEncoder(EncoderBlock):
    """z_m = Block(h, head_m),  head_m = MultiModal(h, {m_lw : lane l present})_m,  m = 1 .. M.

    Query: the interaction feature h. Keys and values: all L W waypoint features (lane-major),
    those of padded lanes masked. Each head's output is one mode's map feature; the residual
    adds h to every mode, and the norms and FFN act on each mode with shared weights.

    An `EncoderBlock` (norm1, ffn, norm2) with its attention, so the parameter names are the
    canonical ones: attention.{query,key,value}, norm1, ffn.{hidden,output}, norm2.
    """

    def __init__(self, embed_dim: int, num_modes: int, ffn_dim: int, dropout: float, eps: float,
                 formulation: str = "fast"):
        super().__init__(embed_dim, ffn_dim, dropout, eps)
        self.num_modes = num_modes
        self.attention = MultiModalAttention(embed_dim, num_modes, formulation)

    def forward(self, interaction: Tensor, waypoint_features: Tensor,
                lanes_mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """interaction (B, E), waypoint_features (B, L, W, E), lanes_mask (B, L) bool ->

        mode features (B, M, E), attention weights (B, M, L, W), raw head outputs (B, M, E).
        """
        b, l, w, e = waypoint_features.shape
        keys = waypoint_features.reshape(b, l * w, e)  # [B, L, W, E] -> [B, L W, E], lane-major
        key_mask = lanes_mask[:, :, None].expand(b, l, w).reshape(b, l * w)  # [B, L] -> [B, L W]
        heads, weights = self.attention(interaction, keys, key_mask)  # [B, M, E], [B, M, L W]
        z = super().forward(interaction[:, None, :], heads)  # [B, M, E]
        return z, weights.view(b, self.num_modes, l, w), heads  # [B, M, E], [B, M, L, W], [B, M, E]
