"""Map encoder (paper Fig. 2, right): waypoint layer, max-pool per lane, lane-attribute layer, fusion."""

from __future__ import annotations

import numpy as np

from ..layers import dropout, elu, linear


def one_hot_lane_attributes(attributes: np.ndarray, classes: tuple[int, ...]) -> np.ndarray:
    """Concatenate one one-hot group per attribute: [onehot(a_1, C_1), ..., onehot(a_A, C_A)].

    An attribute of -1 (unknown) gives an all-zero group.

    Args:
        attributes: (..., A) int categories; classes: (C_1, ..., C_A)

    Returns:
        (..., C_1 + ... + C_A) float (7 wide for the paper's turn/intersection/control)
    """
    groups = []
    for a, n_classes in enumerate(classes):
        category = attributes[..., a, None]  # [..., 1]
        groups.append((category == np.arange(n_classes)).astype(np.float64))  # [..., C_a]
    return np.concatenate(groups, axis=-1)  # [..., sum C_a]


def map_encoder(lanes: np.ndarray, lane_attributes: np.ndarray, params: dict[str, np.ndarray],
                classes: tuple[int, ...], rate: float = 0.0,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """Waypoint features of every lane:

        e_lw = ELU(w_lw W_p + b_p)                      waypoint layer
        g_l  = max_w e_lw                               lane aggregate (max-pool over its waypoints)
        u_l  = ELU(onehot(attr_l) W_a + b_a)            lane-attribute layer
        m_lw = ELU([e_lw, g_l, u_l] W_f + b_f)          fusion layer

    Args:
        lanes: (B, L, W, D) waypoint features (x, y, direction); padded lanes already zero
        lane_attributes: (B, L, A) int categories, -1 = unknown
        params: "waypoint.*" (D -> P), "lane_attributes.*" (sum C -> Q), "fusion.*" (2P + Q -> E)

    Returns:
        (B, L, W, E)
    """
    e = dropout(elu(linear(lanes, params["waypoint.weight"], params["waypoint.bias"])), rate, rng)  # [B, L, W, P]
    g = np.max(e, axis=-2, keepdims=True)  # [B, L, W, P] -> [B, L, 1, P]
    onehot = one_hot_lane_attributes(lane_attributes, classes)  # [B, L, A] -> [B, L, sum C]
    u = dropout(elu(linear(onehot, params["lane_attributes.weight"], params["lane_attributes.bias"])), rate, rng)  # [B, L, Q]
    w = e.shape[-2]
    fused = np.concatenate(
        [e, np.repeat(g, w, axis=-2), np.repeat(u[..., None, :], w, axis=-2)], axis=-1
    )  # [B, L, W, 2P + Q]
    return dropout(elu(linear(fused, params["fusion.weight"], params["fusion.bias"])), rate, rng)  # [B, L, W, E]
