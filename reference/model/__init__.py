"""The model's parts, wired from `mmtp.reference.layers`, and the whole forward pass."""

from .agent_agent_encoder import agent_agent_encoder
from .agent_encoder import agent_encoder
from .agent_map_encoder import agent_map_encoder
from .decoders import score_decoder, trajectory_decoder
from .forward import forward
from .map_encoder import map_encoder, one_hot_lane_attributes

__all__ = [
    "agent_agent_encoder", "agent_encoder", "agent_map_encoder", "forward", "map_encoder",
    "one_hot_lane_attributes", "score_decoder", "trajectory_decoder",
]
