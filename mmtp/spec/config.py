"""The model's configuration: one frozen dataclass holding every size and hyperparameter.

The defaults are the paper's (Huang, Mo, Lv, ICRA 2022, Sec. III-IV). Where the paper is
silent the choice is ours, marked "(ours)" below; the open sizes are chosen so that the
default configuration has exactly the 6,328,125 parameters the paper reports:

    conv_channels = 64, conv_kernel = 5     the agent encoder's Conv1d (valid padding)
    waypoint_hidden = 128                   map encoder: waypoint layer width
    lane_attribute_hidden = 32              map encoder: lane-attribute layer width
    head_dim = 256                          agent-agent attention: per-head query/key/value width
                                            (Keras' MultiHeadAttention(num_heads=6, key_dim=256));
                                            the multi-modal attention's per-head width is always
                                            embed_dim, since each head's output is a mode feature
    decoder_hidden = (768, 512, 128)        both four-layer decoders: 768 -> 768 -> 512 -> 128 -> out
    LSTM with one bias vector (Keras' layout), not PyTorch's two
    layer_norm_eps = 1e-3                   Keras' LayerNormalization default (PyTorch's is 1e-5),
                                            so a Keras port built with Keras' defaults is this model

`mmtp params` prints the count layer by layer. Several other plausible choices also reach
6,328,125 (for example conv 192 x 3, head_dim 128, waypoint 64, lane attributes 128,
decoders (768, 768, 256); the README lists it and a test counts it); this one keeps
the per-head width equal in both encoders (the multi-modal attention needs 256 anyway:
each head's output is a 256-wide mode feature that is added to the 256-wide query).

A configuration is data: `to_dict` / `from_dict` / `to_json` / `from_json` round-trip it,
and unknown or ill-typed fields are refused with a message naming them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .records import JsonRecord

# Lane attributes: each an integer category, one-hot encoded inside the model.
# -1 means "unknown" and encodes as an all-zero one-hot group.
LANE_ATTRIBUTES = ("turn_direction", "is_intersection", "has_traffic_control")
TURN_DIRECTIONS = ("none", "left", "right")


@dataclass(frozen=True)
class Config(JsonRecord):
    FILE_KIND = "config file"

    # --- the task (paper, Sec. III-A) ---
    history_steps: int = 20  # T_h: 2 s at 10 Hz
    future_steps: int = 30  # T_f: 3 s at 10 Hz
    num_modes: int = 6  # K: also the number of heads of the multi-modal attention
    max_neighbours: int = 10  # neighbours kept besides the target
    neighbour_radius: float = 30.0  # metres, at the current step
    num_lanes: int = 40  # L: nearest lanes kept
    waypoints_per_lane: int = 10  # W
    agent_state_dim: int = 5  # (x, y, v_x, v_y, heading)
    waypoint_dim: int = 3  # (x, y, direction)
    lane_attribute_classes: tuple[int, ...] = (3, 2, 2)  # turn (none/left/right), intersection, control

    # --- the network (paper, Sec. III-B) ---
    embed_dim: int = 256  # agent and waypoint feature width
    ffn_dim: int = 1024  # position-wise feed-forward hidden width
    num_heads: int = 6  # agent-agent multi-head attention
    head_dim: int = 256  # (ours) per-head width of the agent-agent attention
    conv_channels: int = 64  # (ours)
    conv_kernel: int = 5  # (ours), valid padding
    waypoint_hidden: int = 128  # (ours)
    lane_attribute_hidden: int = 32  # (ours)
    decoder_hidden: tuple[int, ...] = (768, 512, 128)  # (ours), three hidden layers + output = four
    dropout: float = 0.1  # after every fully connected layer, training only
    layer_norm_eps: float = 1e-3  # (ours) Keras' LayerNormalization default (the paper's framework)

    # --- training objective and recipe (paper, Sec. III-C, IV-A) ---
    loss_alpha: float = 0.5  # L = L_score + alpha * L_traj
    smooth_l1_beta: float = 1.0  # (ours) the Huber/smooth-L1 transition point, metres
    learning_rate: float = 1e-4  # Nadam
    lr_halving_epochs: int = 20
    gradient_clip_norm: float = 5.0
    batch_size: int = 64
    epochs: int = 100

    # --- evaluation (Argoverse 1) ---
    miss_threshold: float = 2.0  # metres; a miss is FDE > threshold (strict)

    def __post_init__(self) -> None:
        positive_ints = [
            "history_steps", "future_steps", "num_modes", "num_lanes", "waypoints_per_lane",
            "agent_state_dim", "waypoint_dim", "embed_dim", "ffn_dim", "num_heads", "head_dim",
            "conv_channels", "conv_kernel", "waypoint_hidden", "lane_attribute_hidden",
            "lr_halving_epochs", "batch_size", "epochs",
        ]
        for name in positive_ints:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"Config.{name}: expected a positive int, got {value!r}")
        if not isinstance(self.max_neighbours, int) or isinstance(self.max_neighbours, bool) or self.max_neighbours < 0:
            raise ValueError(f"Config.max_neighbours: expected an int >= 0, got {self.max_neighbours!r}")
        if self.conv_kernel > self.history_steps:
            raise ValueError(
                f"Config.conv_kernel: expected <= history_steps ({self.history_steps}) for a valid "
                f"convolution, got {self.conv_kernel}"
            )
        for name in ("lane_attribute_classes", "decoder_hidden"):
            value = getattr(self, name)
            if not isinstance(value, tuple) or not all(
                isinstance(v, int) and not isinstance(v, bool) and v >= 1 for v in value
            ):
                raise ValueError(f"Config.{name}: expected a tuple of positive ints, got {value!r}")
        if len(self.decoder_hidden) < 1:
            raise ValueError("Config.decoder_hidden: expected at least one hidden width")
        if self.waypoint_dim < 2:
            raise ValueError(f"Config.waypoint_dim: expected >= 2 (x, y first), got {self.waypoint_dim}")
        if self.agent_state_dim < 2:
            raise ValueError(f"Config.agent_state_dim: expected >= 2 (x, y first), got {self.agent_state_dim}")
        for name in ("dropout",):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value < 1.0):
                raise ValueError(f"Config.{name}: expected a float in [0, 1), got {value!r}")
        for name in ("neighbour_radius", "layer_norm_eps", "loss_alpha", "smooth_l1_beta",
                     "learning_rate", "gradient_clip_norm", "miss_threshold"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                    and math.isfinite(value) and value >= 0):
                raise ValueError(f"Config.{name}: expected a finite float >= 0, got {value!r}")
        if self.layer_norm_eps <= 0 or self.smooth_l1_beta <= 0:
            raise ValueError("Config.layer_norm_eps and Config.smooth_l1_beta must be > 0")

    # ---- derived sizes -------------------------------------------------------------------
    @property
    def num_agents(self) -> int:
        """N = the target plus its neighbours (slot 0 is the target)."""
        return 1 + self.max_neighbours

    @property
    def lane_attribute_dim(self) -> int:
        """Width of the concatenated one-hot lane attributes (7 for the paper)."""
        return sum(self.lane_attribute_classes)

    @property
    def conv_steps(self) -> int:
        """Time steps left after the valid convolution: T_h - kernel + 1."""
        return self.history_steps - self.conv_kernel + 1

    @property
    def decoder_input_dim(self) -> int:
        """[target feature, interaction feature, mode map feature]: 3 * embed_dim."""
        return 3 * self.embed_dim

    # serialisation (to_dict, to_json, from_dict, from_json, from_file, replace): JsonRecord


def small_config() -> Config:
    """A small non-default configuration for fast tests (every size differs from the paper's)."""
    return Config(
        history_steps=8, future_steps=6, num_modes=3, max_neighbours=3, num_lanes=5,
        waypoints_per_lane=4, embed_dim=16, ffn_dim=24, num_heads=2, head_dim=5,
        conv_channels=6, conv_kernel=3, waypoint_hidden=7, lane_attribute_hidden=4,
        decoder_hidden=(20, 12, 8),
    )


PAPER = Config()
PAPER_PARAMETER_COUNT = 6_328_125

__all__ = ["Config", "PAPER", "PAPER_PARAMETER_COUNT", "LANE_ATTRIBUTES", "TURN_DIRECTIONS", "small_config"]
