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
decoders (768, 768, 256); docs/model.md lists it and a test counts it); this one keeps
the per-head width equal in both encoders (the multi-modal attention needs 256 anyway:
each head's output is a 256-wide mode feature that is added to the 256-wide query).

A configuration is data: `to_dict` / `from_dict` / `to_json` / `from_json` round-trip it,
and unknown or ill-typed fields are refused with a message naming them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from .domains import check_config_fields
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
        """Each field against its declared domain (`mmtp.spec.domains.CONFIG_FIELDS`), then
        conv_kernel <= history_steps; a ValueError names the field and the rule."""
        check_config_fields(self)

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

    # ---- named configurations and window presets (the tables below the class) ----------
    @classmethod
    def named(cls, name: str) -> "Config":
        """The named configuration of `NAMED_CONFIGS`: "paper", "small", "demo", "real_small"."""
        if not isinstance(name, str) or name not in NAMED_CONFIGS:
            raise ValueError(f"config: expected one of {', '.join(NAMED_CONFIGS)}, got {name!r}")
        return cls(**NAMED_CONFIGS[name][0])

    @classmethod
    def resolve(cls, name_or_path: "str | os.PathLike | Config | None", default: str = "paper") -> "Config":
        """What a `--config VALUE` names: a name of `NAMED_CONFIGS` or a JSON file's path.

        A Config is returned as it is and None gives the `default` name. A value that is
        neither a name nor a file is an error that lists the names."""
        if isinstance(name_or_path, Config):
            return name_or_path
        value = default if name_or_path is None else os.fspath(name_or_path)
        if value in NAMED_CONFIGS:
            return cls.named(value)
        names = ", ".join(NAMED_CONFIGS)
        if not os.path.exists(value):
            raise ValueError(f"--config {value}: no such file, and not one of the named configurations ({names})")
        try:
            return cls.from_file(value)
        except ValueError as exc:  # names the file and what is wrong with it
            raise ValueError(f"--config: {exc}") from None

    def with_windows(self, name: str) -> "Config":
        """This configuration with the window preset `name` of `WINDOWS` ("paper": 20/30, "av2": 50/60)."""
        if not isinstance(name, str) or name not in WINDOWS:
            raise ValueError(f"windows: expected one of {', '.join(WINDOWS)}, got {name!r}")
        history, future = WINDOWS[name]
        return self.replace(history_steps=history, future_steps=future)

    # serialisation (to_dict, to_json, from_dict, from_json, from_file, replace): JsonRecord


def small_config() -> Config:
    """A small non-default configuration for fast tests (every size differs from the paper's)."""
    return Config.named("small")


# ---- named configurations -----------------------------------------------------------------
# The one table of named configurations. Every command's `--config` takes one of these names
# or a JSON file (`Config.resolve`); `Config.named(name)` builds one; `named_configs_help()`
# lists them for `--help`. Each entry: the fields that differ from the paper's, and why.
NAMED_CONFIGS: dict[str, tuple[dict, str]] = {
    "paper": ({}, "the paper's sizes: 6,328,125 parameters"),
    "small": (dict(
        history_steps=8, future_steps=6, num_modes=3, max_neighbours=3, num_lanes=5,
        waypoints_per_lane=4, embed_dim=16, ffn_dim=24, num_heads=2, head_dim=5,
        conv_channels=6, conv_kernel=3, waypoint_hidden=7, lane_attribute_hidden=4,
        decoder_hidden=(20, 12, 8),
    ), "tiny, every size different from the paper's: the suite's CI profile and fast tests"),
    # The paper's windows and six modes, fewer lanes and narrower layers, so that a minute of CPU
    # training shows what the model learns. No dropout: the paper's 0.1 regularises 100 epochs on
    # 200k scenarios; a one-minute run underfits with it (held-out minFDE at K = 6, batch 32 at
    # lr 2e-3: 1.93 m with 0.1, 1.30 m without; batch 16 at lr 1e-3 without: 1.02 m).
    "demo": (dict(
        max_neighbours=6, num_lanes=16, embed_dim=64, ffn_dim=128, num_heads=6, head_dim=16,
        conv_channels=32, waypoint_hidden=32, lane_attribute_hidden=16, decoder_hidden=(128, 64, 32),
        dropout=0.0,
    ), "`mmtp demo`'s model: the paper's windows and six modes, narrow layers, no dropout"),
    # The paper's windows, K = 6, 20 lanes: a 67k-parameter model for the few real samples on
    # this project's shared data (benchmarks/real_small.sh).
    "real_small": (dict(
        num_lanes=20, embed_dim=32, ffn_dim=64, num_heads=2, head_dim=16, conv_channels=16,
        waypoint_hidden=16, lane_attribute_hidden=8, decoder_hidden=(64, 64, 32),
    ), "a 67k-parameter model for small real data sets (benchmarks/real_small.sh)"),
}

# Window presets: (history, future) steps at 10 Hz. `Config.with_windows(name)` applies one.
WINDOWS: dict[str, tuple[int, int]] = {
    "paper": (20, 30),  # Argoverse 1: 2 s observed, 3 s predicted (the paper's task)
    "av2": (50, 60),  # Argoverse 2 motion forecasting: 5 s observed, 6 s predicted
}


CONFIG_METAVAR = "|".join(NAMED_CONFIGS) + "|FILE.json"  # `--config`'s metavar in every command


def named_configs_help(default: str | None = "paper") -> str:
    """`--config`'s help text in every command: each named configuration, and the default."""
    names = "; ".join(f"{name}: {why}" for name, (_, why) in NAMED_CONFIGS.items())
    return f"a named configuration ({names}) or a Config JSON file" + (f"; default {default}" if default else "")


def windows_help() -> str:
    """`--windows`' help text: each preset's history and future steps."""
    return "history/future steps at 10 Hz: " + "; ".join(f"{name} {h}/{f}" for name, (h, f) in WINDOWS.items())


PAPER = Config()
PAPER_PARAMETER_COUNT = 6_328_125

__all__ = ["Config", "NAMED_CONFIGS", "PAPER", "PAPER_PARAMETER_COUNT", "LANE_ATTRIBUTES", "TURN_DIRECTIONS", "WINDOWS",
           "CONFIG_METAVAR", "named_configs_help", "small_config", "windows_help"]
