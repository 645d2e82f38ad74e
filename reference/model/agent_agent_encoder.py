"""Agent-agent encoder: one Transformer encoder layer, the target querying all agents."""

from __future__ import annotations

import numpy as np

from ..layers import multi_head_attention, transformer_encoder_block
from mmtp.spec.weights import subtree


def agent_agent_encoder(agent_features: np.ndarray, agents_mask: np.ndarray, params: dict[str, np.ndarray],
                        num_heads: int, eps: float, rate: float = 0.0,
                        rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """h = Block(a_0, MultiHead(a_0, {a_n : n present}))   -- the interaction feature.

    Query: the target's feature a_0 (slot 0). Keys and values: every present agent's
    feature, the target itself included (the self-loop); padded agents are masked.

    Args:
        agent_features: (B, N, E); agents_mask: (B, N) bool
        params: "attention.{query,key,value,output}.*", "norm1.*", "ffn.*", "norm2.*"

    Returns:
        interaction feature (B, E) and attention weights (B, H, N).
    """
    target = agent_features[:, :1, :]  # [B, 1, E]
    attended, weights = multi_head_attention(
        target, agent_features, agents_mask, subtree(params, "attention"), num_heads
    )  # [B, 1, E], [B, H, 1, N]
    block = {k: v for k, v in params.items() if not k.startswith("attention.")}
    h = transformer_encoder_block(target, attended, block, eps, rate, rng)  # [B, 1, E]
    return h[:, 0, :], weights[:, :, 0, :]  # [B, E], [B, H, N]
