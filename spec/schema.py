"""The names every implementation shares: the model's inputs, outputs and named intermediates.

Axes: B batch, N agents (slot 0 the target), T_h history steps, S agent state, L lanes,
W waypoints per lane, D waypoint width, A lane attributes, H agent-agent heads, M modes,
T_f future steps, E feature width. N, L and W are free: the model attends over whatever it
is given (the paper's are 11, 40 and 10; L may be 0). The others come from the `Config`.

Each table maps a name to its axes and its kind of dtype ("float", "bool", "int"); the
order of `INPUT_KEYS` is the model's positional argument order.
"""

from __future__ import annotations

from .config import Config

INPUTS = {
    "agents": (("B", "N", "T_h", "S"), "float"),  # (x, y, v_x, v_y, heading) in the target-centred frame
    "agents_mask": (("B", "N"), "bool"),  # True = present; slot 0 (the target) must be present
    "lanes": (("B", "L", "W", "D"), "float"),  # waypoints (x, y, direction)
    "lane_attributes": (("B", "L", "A"), "int"),  # category per attribute; -1 = unknown
    "lanes_mask": (("B", "L"), "bool"),  # True = present
}
FUTURE = {"future": (("B", "T_f", "2"), "float")}  # ground truth: for the loss and metrics only

OUTPUTS = {
    "trajectories": (("B", "M", "T_f", "2"), "float"),
    "probabilities": (("B", "M"), "float"),  # softmax of the scores over the modes
    "scores": (("B", "M"), "float"),  # logits
    "agent_attention": (("B", "H", "N"), "float"),  # the target's attention over the agents, per head
    "map_attention": (("B", "M", "L", "W"), "float"),  # each mode's attention over the waypoints
}
INTERMEDIATES = {
    "agent_features": (("B", "N", "E"), "float"),  # agent encoder
    "waypoint_features": (("B", "L", "W", "E"), "float"),  # map encoder
    "interaction": (("B", "E"), "float"),  # agent-agent encoder
    "map_heads": (("B", "M", "E"), "float"),  # multi-modal attention, one head per mode, before the residual
    "mode_features": (("B", "M", "E"), "float"),  # agent-map encoder
    "decoder_input": (("B", "M", "3E"), "float"),  # [target feature, interaction, mode feature]
}

INPUT_KEYS = tuple(INPUTS)  # the model's positional inputs, in order
FUTURE_KEY = "future"
SAMPLE_KEYS = INPUT_KEYS + (FUTURE_KEY,)  # what one encoded training sample holds
OUTPUT_KEYS = tuple(OUTPUTS)
INTERMEDIATE_KEYS = tuple(INTERMEDIATES)


def axis_sizes(config: Config, **free: int) -> dict[str, int]:
    """The size of every axis: the configuration's, plus the free ones given (B, N, L, W)."""
    sizes = {
        "T_h": config.history_steps, "S": config.agent_state_dim, "D": config.waypoint_dim,
        "A": len(config.lane_attribute_classes), "H": config.num_heads, "M": config.num_modes,
        "T_f": config.future_steps, "E": config.embed_dim, "3E": 3 * config.embed_dim, "2": 2,
    }
    sizes.update(free)
    return sizes


def shape_of(name: str, config: Config, **free: int) -> tuple[int, ...]:
    """The concrete shape of an input, output or intermediate, for `config` and the free axes."""
    table = {**INPUTS, **FUTURE, **OUTPUTS, **INTERMEDIATES}
    if name not in table:
        raise ValueError(f"name: expected one of {sorted(table)}, got {name!r}")
    sizes = axis_sizes(config, **free)
    axes = table[name][0]
    unknown = [a for a in axes if a not in sizes]
    if unknown:
        raise ValueError(f"shape_of({name!r}): give the free axes {unknown}")
    return tuple(sizes[a] for a in axes)


__all__ = ["FUTURE", "FUTURE_KEY", "INPUTS", "INPUT_KEYS", "INTERMEDIATES", "INTERMEDIATE_KEYS", "OUTPUTS",
           "OUTPUT_KEYS", "SAMPLE_KEYS", "axis_sizes", "shape_of"]
