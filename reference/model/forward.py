"""The whole forward pass: inputs -> trajectories, probabilities and attention maps."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mmtp.spec import INTERMEDIATE_KEYS, OUTPUT_KEYS, Config, check_weights, subtree, validate_batch
from mmtp.spec.batch import check_working_range

from ..layers import softmax
from .agent_agent_encoder import agent_agent_encoder
from .agent_encoder import agent_encoder
from .agent_map_encoder import agent_map_encoder
from .decoders import score_decoder, trajectory_decoder
from .map_encoder import map_encoder

def forward(weights: Mapping[str, np.ndarray], batch: Mapping, config: Config | None = None,
            rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
    """Run the model (paper Fig. 1) in float64.

        a   = AgentEncoder(agents)                          (B, N, E)
        m   = MapEncoder(lanes, lane_attributes)            (B, L, W, E)
        h   = AgentAgent(a_0; a, agents_mask)               (B, E)
        z   = AgentMap(h; m, lanes_mask)                    (B, M, E)
        x_m = [a_0, h, z_m]                                 (B, M, 3E)
        Y   = TrajectoryDecoder(x)                          (B, M, T_f, 2)
        p   = softmax_m(ScoreDecoder(x))                    (B, M)

    `config` defaults to the paper's (`Config()`); weights made for another configuration
    are refused with the names of the entries that do not fit. `rng=None` is inference
    (dropout off); a generator turns training dropout on.

    Returns:
        a dict with `mmtp.spec.OUTPUT_KEYS` and `INTERMEDIATE_KEYS` (shapes in `mmtp.spec.schema`).
    """
    config = Config() if config is None else config
    if not isinstance(config, Config):
        raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
    if not isinstance(weights, Mapping):
        raise ValueError(f"weights: expected a mapping of canonical names to arrays, got {type(weights).__name__}")
    check_weights(weights, config)
    x = validate_batch(batch, config)
    check_working_range(x)  # |x| <= 1e100 m, where the layer norms stay finite
    w = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
    rate = config.dropout if rng is not None else 0.0

    agent_features = agent_encoder(x["agents"], subtree(w, "agent_encoder"))  # [B, N, E]
    waypoint_features = map_encoder(
        x["lanes"], x["lane_attributes"], subtree(w, "map_encoder"), config.lane_attribute_classes, rate, rng
    )  # [B, L, W, E]
    interaction, agent_attention = agent_agent_encoder(
        agent_features, x["agents_mask"], subtree(w, "agent_agent"), config.num_heads,
        config.layer_norm_eps, rate, rng,
    )  # [B, E], [B, H, N]
    mode_features, map_attention, map_heads = agent_map_encoder(
        interaction, waypoint_features, x["lanes_mask"], subtree(w, "agent_map"), config.num_modes,
        config.layer_norm_eps, rate, rng,
    )  # [B, M, E], [B, M, L, W]

    m = config.num_modes
    decoder_input = np.concatenate(
        [
            np.repeat(agent_features[:, None, 0, :], m, axis=1),  # [B, M, E] target feature
            np.repeat(interaction[:, None, :], m, axis=1),  # [B, M, E] interaction feature
            mode_features,  # [B, M, E]
        ],
        axis=-1,
    )  # [B, M, 3E]
    trajectories = trajectory_decoder(decoder_input, subtree(w, "trajectory_decoder"), config.future_steps, rate, rng)
    scores = score_decoder(decoder_input, subtree(w, "score_decoder"), rate, rng)  # [B, M]
    return {
        "trajectories": trajectories,
        "probabilities": softmax(scores, axis=-1),
        "scores": scores,
        "agent_attention": agent_attention,
        "map_attention": map_attention,
        "agent_features": agent_features,
        "waypoint_features": waypoint_features,
        "interaction": interaction,
        "map_heads": map_heads,
        "mode_features": mode_features,
        "decoder_input": decoder_input,
    }
