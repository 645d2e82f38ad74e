"""Floating-point operations per sample, counted from the layer shapes of a configuration.

Only the matrix products (dense layers, the convolution, the LSTM's matmuls, attention's
batched products) are counted, a multiply-add as 2 FLOPs, as `torch.utils.flop_counter`
counts them: the element-wise work (activations, softmax, layer norms, gates, the folded
attention's q . b_K) is O(width) per row where the products are O(width^2); it costs time,
not FLOPs in this sense.
Padded slots are counted: every implementation computes them (shapes are static).

Three formulations, the same function:

    reference   the NumPy reference: literal attention, the map encoder's fusion layer on the
                concatenation [e, g, u] of every waypoint (L W rows of 2P + Q)
    literal     the torch model with attention="literal": keys and values projected, the
                fusion split into its per-waypoint part (L W rows of P) and its per-lane part
    fast        the production torch model: the folded attention (mmtp.torch_impl.layers.attention)
                and the split fusion

With N agents, T_c = T_h - k + 1 convolved steps, L lanes of W waypoints, K = L W keys:

    agent encoder   conv 2 N T_c C S k;  LSTM 2 N T_c (C + E) 4E
    map encoder     waypoints 2 L W D P;  attributes 2 L A Q;  fusion 2 L W (2P + Q) E (reference)
                    or 2 L W P E + 2 L (P + Q) E (torch)
    agent-agent     1 query, H heads of width d: q 2 E H d; out 2 H d E; FFN 4 E F;
                    literal: k, v 4 N E H d, scores and sum 4 H N d;
                    folded: fold W_K 2 H d E, scores and sum 4 H N E, W_V 2 H E d
    agent-map       1 query, M heads of width E over K keys: q 2 E M E; FFN 4 M E F;
                    literal: k, v 4 K E M E, scores and sum 4 M K E;
                    folded: fold 2 M E E, scores and sum 4 M K E, W_V 2 M E E
    decoders        M modes: 2 sum_i w_i w_{i+1} over (3E, *hidden, 2 T_f) and (3E, *hidden, 1)
"""

from __future__ import annotations

from mmtp.spec import Config

FORMULATIONS = ("reference", "literal", "fast")


def _mlp(widths: tuple[int, ...]) -> int:
    return sum(2 * a * b for a, b in zip(widths[:-1], widths[1:]))


def flops_per_sample(config: Config, formulation: str) -> dict[str, int]:
    """FLOPs of one sample's forward pass by part, and "total"."""
    if formulation not in FORMULATIONS:
        raise ValueError(f"formulation: expected one of {FORMULATIONS}, got {formulation!r}")
    c = config
    n, t_c, e = c.num_agents, c.conv_steps, c.embed_dim
    l, w, p, q = c.num_lanes, c.waypoints_per_lane, c.waypoint_hidden, c.lane_attribute_hidden
    k = l * w  # keys of the agent-map attention
    h, d, m, f = c.num_heads, c.head_dim, c.num_modes, c.ffn_dim
    literal = formulation != "fast"

    agent = 2 * n * t_c * c.conv_channels * c.agent_state_dim * c.conv_kernel \
        + 2 * n * t_c * (c.conv_channels + e) * 4 * e
    if formulation == "reference":
        fusion = 2 * l * w * (2 * p + q) * e
    else:
        fusion = 2 * l * w * p * e + 2 * l * (p + q) * e
    map_ = 2 * l * w * c.waypoint_dim * p + 2 * l * c.lane_attribute_dim * q + fusion
    if literal:
        agent_agent = 4 * n * e * h * d + 4 * h * n * d
        agent_map = 4 * k * e * m * e + 4 * m * k * e
    else:
        agent_agent = 2 * h * d * e + 4 * h * n * e + 2 * h * e * d
        agent_map = 2 * m * e * e + 4 * m * k * e + 2 * m * e * e
    agent_agent += 2 * e * h * d + 2 * h * d * e + 4 * e * f  # query and output projections, FFN
    agent_map += 2 * e * m * e + 4 * m * e * f  # query projection, FFN on each of the M mode features
    decoders = m * (_mlp((c.decoder_input_dim, *c.decoder_hidden, 2 * c.future_steps))
                    + _mlp((c.decoder_input_dim, *c.decoder_hidden, 1)))
    parts = {"agent_encoder": agent, "map_encoder": map_, "agent_agent": agent_agent, "agent_map": agent_map,
             "decoders": decoders}
    parts["total"] = sum(parts.values())
    return parts
