"""Map encoder (paper Fig. 2, right): waypoint layer, max-pool per lane, lane-attribute layer, fusion."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def one_hot_lane_attributes(attributes: Tensor, classes: tuple[int, ...], dtype: torch.dtype) -> Tensor:
    """[onehot(a_1, C_1), ..., onehot(a_A, C_A)]: (..., A) int -> (..., C_1 + ... + C_A) of `dtype`.

    An attribute of -1 (unknown) gives an all-zero group.
    """
    groups = []
    for a, n_classes in enumerate(classes):
        category = attributes[..., a, None]  # [..., 1]
        groups.append((category == torch.arange(n_classes, device=attributes.device)).to(dtype))  # [..., C_a]
    return torch.cat(groups, dim=-1)  # [..., sum C_a]


class MapEncoder(nn.Module):
    """Waypoint features of every lane:

        e_lw = Dropout(ELU(w_lw W_p + b_p))                      waypoint layer
        g_l  = max_w e_lw                                        lane aggregate (max-pool over its waypoints)
        u_l  = Dropout(ELU(onehot(attr_l) W_a + b_a))            lane-attribute layer
        m_lw = Dropout(ELU([e_lw, g_l, u_l] W_f + b_f))          fusion layer

    The fusion is computed without materialising the (B, L, W, 2P + Q) concatenation: with
    W_f split by rows into [W_fe; W_fg; W_fu], [e, g, u] W_f + b_f = e W_fe + (g W_fg + u W_fu + b_f),
    and the bracket is per lane, so it is computed L times instead of L W times.

    Memory: the biases are added inside the matrix products (`addmm`), the per-lane bracket is
    added and the ELUs applied in place on each product's own output, so an inference
    forward allocates the (B, L, W, P) and (B, L, W, E) tensors once each (PyTorch's eager CPU
    path has no public fused linear + ELU kernel; `torch.compile` makes one). In training the
    dropout after each ELU writes its own output, which autograd needs the ELU's result apart from.

    Parameters: waypoint: Linear(D, P); lane_attributes: Linear(sum C, Q); fusion: Linear(2P + Q, E).
    """

    def __init__(self, waypoint_dim: int, waypoint_hidden: int, attribute_classes: tuple[int, ...],
                 attribute_hidden: int, embed_dim: int, dropout: float):
        super().__init__()
        self.attribute_classes = tuple(attribute_classes)
        self.waypoint = nn.Linear(waypoint_dim, waypoint_hidden)
        self.lane_attributes = nn.Linear(sum(self.attribute_classes), attribute_hidden)
        self.fusion = nn.Linear(2 * waypoint_hidden + attribute_hidden, embed_dim)
        self.dropout = nn.Dropout(dropout)

    def forward(self, lanes: Tensor, lane_attributes: Tensor) -> Tensor:
        """lanes (B, L, W, D), padded lanes zero; lane_attributes (B, L, A) int, -1 unknown -> (B, L, W, E)."""
        p = self.waypoint.out_features
        e = self.dropout(F.elu(self.waypoint(lanes), inplace=True))  # [B, L, W, D] -> [B, L, W, P]
        g = e.amax(dim=-2)  # [B, L, W, P] -> [B, L, P]
        onehot = one_hot_lane_attributes(lane_attributes, self.attribute_classes, lanes.dtype)  # [B, L, sum C]
        u = self.dropout(F.elu(self.lane_attributes(onehot), inplace=True))  # [B, L, Q]
        w_f = self.fusion.weight  # [E, 2P + Q]
        per_lane = F.linear(torch.cat([g, u], dim=-1), w_f[:, p:], self.fusion.bias)  # [B, L, P + Q] -> [B, L, E]
        fused = F.linear(e, w_f[:, :p])  # [B, L, W, P] -> [B, L, W, E]
        fused += per_lane[:, :, None, :]  # in place: saves a (B, L, W, E) temporary; autograd-safe
        return self.dropout(F.elu(fused, inplace=True))  # [B, L, W, E]
