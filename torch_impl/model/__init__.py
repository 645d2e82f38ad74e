"""The model's parts as `nn.Module`s, wired from `mmtp.torch_impl.layers`, and the whole model."""

from .agent_agent_encoder import AgentAgentEncoder
from .agent_encoder import AgentEncoder
from .agent_map_encoder import AgentMapEncoder
from .decoders import ScoreDecoder, TrajectoryDecoder
from .map_encoder import MapEncoder, one_hot_lane_attributes
from .transformer import MultiModalTransformer

__all__ = [
    "AgentAgentEncoder", "AgentEncoder", "AgentMapEncoder", "MapEncoder", "MultiModalTransformer",
    "ScoreDecoder", "TrajectoryDecoder", "one_hot_lane_attributes",
]
