"""The names every implementation shares: the model's inputs, outputs and named intermediates,
the loss's terms and the metrics.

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

# ---- what the loss and the metrics return --------------------------------------------------
# One name for each, used by the reference, the torch model, the suite, evaluation, the reports
# and the figures; nothing else spells them.
LOSS = "loss"  # L = L_score + alpha * L_traj
SCORE_LOSS = "score_loss"  # L_score: cross entropy of the scores against softmax(-FDE)
TRAJECTORY_LOSS = "trajectory_loss"  # L_traj: smooth L1 of the best mode (winner takes all)
BEST_MODE = "best_mode"  # the mode with the smallest final error (index into the modes given)
SOFT_TARGETS = "soft_targets"  # softmax(-FDE) over the modes: L_score's target
FINAL_DISPLACEMENT_ERRORS = "final_displacement_errors"  # || Y_m[T_f] - Y_gt[T_f] || per mode

LOSS_TERMS = {  # scalars in the autograd graph
    LOSS: ((), "float"),
    SCORE_LOSS: ((), "float"),
    TRAJECTORY_LOSS: ((), "float"),
}
LOSS_DIAGNOSTICS = {  # what the loss returns beside its terms (no gradient)
    BEST_MODE: (("B",), "int"),
    SOFT_TARGETS: (("B", "M"), "float"),
    FINAL_DISPLACEMENT_ERRORS: (("B", "M"), "float"),
}

MIN_ADE = "minADE"  # mean over samples of the best mode's average displacement error
MIN_FDE = "minFDE"  # mean over samples of the best mode's final displacement error
MISS_RATE = "MR"  # fraction of samples whose best mode ends farther than the miss threshold
BRIER_MIN_FDE = "brier-minFDE"  # minFDE + (1 - p_best)^2
SAMPLE_MIN_ADE = "min_ade"  # the same, per sample
SAMPLE_MIN_FDE = "min_fde"
SAMPLE_MISS = "miss"
SAMPLE_BRIER_MIN_FDE = "brier_min_fde"
BEST_PROBABILITY = "best_probability"  # the best mode's probability (as Brier-minFDE uses it)

METRICS = {  # the means over the samples, as Argoverse reports them ("brier-minFDE" needs probabilities)
    MIN_ADE: ((), "float"),
    MIN_FDE: ((), "float"),
    MISS_RATE: ((), "float"),
    BRIER_MIN_FDE: ((), "float"),
}
SAMPLE_METRICS = {  # per sample ("brier_min_fde" and "best_probability" need probabilities)
    SAMPLE_MIN_ADE: (("B",), "float"),
    SAMPLE_MIN_FDE: (("B",), "float"),
    SAMPLE_MISS: (("B",), "bool"),
    BEST_MODE: (("B",), "int"),
    SAMPLE_BRIER_MIN_FDE: (("B",), "float"),
    BEST_PROBABILITY: (("B",), "float"),
}
METRIC_OF_SAMPLE = {  # each mean and the per-sample value it averages
    MIN_ADE: SAMPLE_MIN_ADE, MIN_FDE: SAMPLE_MIN_FDE, MISS_RATE: SAMPLE_MISS, BRIER_MIN_FDE: SAMPLE_BRIER_MIN_FDE,
}

INPUT_KEYS = tuple(INPUTS)  # the model's positional inputs, in order
FUTURE_KEY = "future"
SAMPLE_KEYS = INPUT_KEYS + (FUTURE_KEY,)  # what one encoded training sample holds
OUTPUT_KEYS = tuple(OUTPUTS)
INTERMEDIATE_KEYS = tuple(INTERMEDIATES)
LOSS_TERM_KEYS = tuple(LOSS_TERMS)
LOSS_KEYS = LOSS_TERM_KEYS + tuple(LOSS_DIAGNOSTICS)  # everything the loss returns
METRIC_KEYS = tuple(METRICS)
SAMPLE_METRIC_KEYS = tuple(SAMPLE_METRICS)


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
    table = {**INPUTS, **FUTURE, **OUTPUTS, **INTERMEDIATES, **LOSS_TERMS, **LOSS_DIAGNOSTICS, **SAMPLE_METRICS}
    if name not in table:
        raise ValueError(f"name: expected one of {sorted(table)}, got {name!r}")
    sizes = axis_sizes(config, **free)
    axes = table[name][0]
    unknown = [a for a in axes if a not in sizes]
    if unknown:
        raise ValueError(f"shape_of({name!r}): give the free axes {unknown}")
    return tuple(sizes[a] for a in axes)


__all__ = [
    "BEST_MODE", "BEST_PROBABILITY", "BRIER_MIN_FDE", "FINAL_DISPLACEMENT_ERRORS", "FUTURE", "FUTURE_KEY", "INPUTS",
    "INPUT_KEYS", "INTERMEDIATES", "INTERMEDIATE_KEYS", "LOSS", "LOSS_DIAGNOSTICS", "LOSS_KEYS", "LOSS_TERMS",
    "LOSS_TERM_KEYS", "METRICS", "METRIC_KEYS", "METRIC_OF_SAMPLE", "MIN_ADE", "MIN_FDE", "MISS_RATE", "OUTPUTS",
    "OUTPUT_KEYS", "SAMPLE_BRIER_MIN_FDE", "SAMPLE_KEYS", "SAMPLE_METRICS", "SAMPLE_METRIC_KEYS", "SAMPLE_MIN_ADE",
    "SAMPLE_MIN_FDE", "SAMPLE_MISS", "SCORE_LOSS", "SOFT_TARGETS", "TRAJECTORY_LOSS", "axis_sizes", "shape_of",
]
