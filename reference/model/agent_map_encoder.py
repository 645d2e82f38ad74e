"""Agent-map encoder: the Transformer encoder layer with multi-modal attention over all waypoints."""

from __future__ import annotations

import numpy as np

from ..layers import multi_modal_attention, transformer_encoder_block
from mmtp.spec.weights import subtree


def agent_map_encoder(interaction: np.ndarray, waypoint_features: np.ndarray, lanes_mask: np.ndarray,
                      params: dict[str, np.ndarray], num_modes: int, eps: float, rate: float = 0.0,
                      rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """z_m = Block(h, head_m),  head_m = MultiModal(h, {m_lw : lane l present})_m,  m = 1 .. M.

    Query: the interaction feature h. Keys and values: all L * W waypoint features, those
    of padded lanes masked. Each head's output is one mode's map feature; the residual adds
    h to every mode, and the norms and FFN act on each mode with shared weights.

    Args:
        interaction: (B, E); waypoint_features: (B, L, W, E); lanes_mask: (B, L) bool

    Returns:
        mode features (B, M, E), attention weights (B, M, L, W), and the raw head outputs
        (B, M, E) before the residual, norms and FFN.
    """
    b, l, w, e = waypoint_features.shape
    keys = waypoint_features.reshape(b, l * w, e)  # [B, L, W, E] -> [B, L W, E], lane-major
    key_mask = np.repeat(lanes_mask, w, axis=1)  # [B, L] -> [B, L W]
    heads, weights = multi_modal_attention(
        interaction, keys, key_mask, subtree(params, "attention"), num_modes
    )  # [B, M, E], [B, M, L W]
    block = {k: v for k, v in params.items() if not k.startswith("attention.")}
    z = transformer_encoder_block(interaction[:, None, :], heads, block, eps, rate, rng)  # [B, M, E]
    return z, weights.reshape(b, num_modes, l, w), heads  # [B, M, E], [B, M, L, W], [B, M, E]
