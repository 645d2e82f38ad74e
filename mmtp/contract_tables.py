"""The contract's tables as a porter reads them: every canonical weight (name, shape in symbols
and for the paper, layout) and every tensor the model takes and returns (name, axes, dtype).

Rendered from `mmtp.spec` (`parameter_shapes`, `schema`), so the porting guide cannot drift:
`docs/porting.md` holds their Markdown between `<!-- generated: NAME -->` and
`<!-- end generated -->`, and a test checks that `update_page` leaves the page as it is.
`python -m mmtp.contract_tables docs/porting.md` rewrites those blocks; `mmtp params
--weights --markdown` prints the weight table for any configuration.

A weight's shape is written in the contract's symbols (`SYMBOLS`); `symbolic_shapes(config)`
evaluates them, and the test checks them against `parameter_shapes` for several
configurations. Every name must match exactly one layout rule; a new weight without a rule
is an error here, not a silent gap in the guide.
"""

from __future__ import annotations

import re

from mmtp.spec import Config, parameter_shapes
from mmtp.spec import schema

# symbol -> (what it is, its value for a configuration)
SYMBOLS = {
    "E": ("feature width (`embed_dim`)", lambda c: c.embed_dim),
    "F": ("feed-forward hidden width (`ffn_dim`)", lambda c: c.ffn_dim),
    "H": ("agent-agent heads (`num_heads`)", lambda c: c.num_heads),
    "d": ("agent-agent per-head width (`head_dim`)", lambda c: c.head_dim),
    "M": ("modes = multi-modal heads (`num_modes`)", lambda c: c.num_modes),
    "S": ("agent state width (`agent_state_dim`: x, y, v_x, v_y, heading)", lambda c: c.agent_state_dim),
    "D": ("waypoint width (`waypoint_dim`: x, y, direction)", lambda c: c.waypoint_dim),
    "C": ("convolution channels (`conv_channels`)", lambda c: c.conv_channels),
    "k": ("convolution kernel (`conv_kernel`, valid padding)", lambda c: c.conv_kernel),
    "P": ("waypoint layer width (`waypoint_hidden`)", lambda c: c.waypoint_hidden),
    "Q": ("lane-attribute layer width (`lane_attribute_hidden`)", lambda c: c.lane_attribute_hidden),
    "G": ("one-hot lane attributes, all groups (sum of `lane_attribute_classes`)", lambda c: c.lane_attribute_dim),
    "T_f": ("future steps (`future_steps`)", lambda c: c.future_steps),
}


def _decoder_symbols(config: Config) -> dict[str, int]:
    """h1 .. hn: the decoders' hidden widths (`decoder_hidden`)."""
    return {f"h{i + 1}": width for i, width in enumerate(config.decoder_hidden)}


DENSE = "dense kernel, input-major: `y = x W + b`"
BIAS = "bias: `y = x W + b`"


def _rules(config: Config) -> list[tuple[str, tuple[str, ...], str]]:
    """(name pattern, symbolic shape, layout) for every canonical weight of `config`."""
    n = len(config.decoder_hidden)
    widths = ["3*E", *[f"h{i + 1}" for i in range(n)]]
    rules = [
        (r"agent_encoder\.conv\.weight", ("k", "S", "C"),
         "Conv1d kernel (tap, in, out): `y[t] = b + sum_j x[t + j] W[j]`, valid padding; PyTorch's is axes (2, 1, 0) of it"),
        (r"agent_encoder\.conv\.bias", ("C",), "bias"),
        (r"agent_encoder\.lstm\.input_weight", ("C", "4*E"),
         "LSTM input kernel W: `z_t = x_t W + h_(t-1) U + b`, gate columns `[i | f | g | o]`, E each"),
        (r"agent_encoder\.lstm\.recurrent_weight", ("E", "4*E"), "LSTM recurrent kernel U, same gate columns"),
        (r"agent_encoder\.lstm\.bias", ("4*E",), "one LSTM bias b (PyTorch's `b_ih + b_hh`), same gate columns"),
        (r"map_encoder\.waypoint\.weight", ("D", "P"), DENSE),
        (r"map_encoder\.waypoint\.bias", ("P",), BIAS),
        (r"map_encoder\.lane_attributes\.weight", ("G", "Q"), DENSE + "; rows: the one-hot groups in attribute order"),
        (r"map_encoder\.lane_attributes\.bias", ("Q",), BIAS),
        (r"map_encoder\.fusion\.weight", ("2*P+Q", "E"), DENSE + "; rows: `[waypoint, lane max, lane attributes]`"),
        (r"map_encoder\.fusion\.bias", ("E",), BIAS),
        (r"agent_agent\.attention\.(query|key|value)\.weight", ("E", "H*d"),
         DENSE + "; head h owns columns `[h d, (h + 1) d)`"),
        (r"agent_agent\.attention\.(query|key|value)\.bias", ("H*d",), BIAS + "; head h owns `[h d, (h + 1) d)`"),
        (r"agent_agent\.attention\.output\.weight", ("H*d", "E"), DENSE + "; rows `[h d, (h + 1) d)` are head h's"),
        (r"agent_agent\.attention\.output\.bias", ("E",), BIAS),
        (r"agent_map\.attention\.(query|key|value)\.weight", ("E", "M*E"),
         DENSE + "; mode m's head owns columns `[m E, (m + 1) E)`; no output projection"),
        (r"agent_map\.attention\.(query|key|value)\.bias", ("M*E",), BIAS + "; mode m owns `[m E, (m + 1) E)`"),
        (r"agent_(agent|map)\.norm[12]\.weight", ("E",), "layer-norm gain gamma"),
        (r"agent_(agent|map)\.norm[12]\.bias", ("E",), "layer-norm offset beta"),
        (r"agent_(agent|map)\.ffn\.hidden\.weight", ("E", "F"), DENSE),
        (r"agent_(agent|map)\.ffn\.hidden\.bias", ("F",), BIAS),
        (r"agent_(agent|map)\.ffn\.output\.weight", ("F", "E"), DENSE),
        (r"agent_(agent|map)\.ffn\.output\.bias", ("E",), BIAS),
    ]
    for decoder, out, what in (("trajectory_decoder", "2*T_f", "; columns `(x_1, y_1, x_2, y_2, ...)`: step-major"),
                               ("score_decoder", "1", "")):
        for i in range(n + 1):
            d_out = out if i == n else widths[i + 1]
            last = i == n
            rules.append((rf"{decoder}\.layers\.{i}\.weight", (widths[i], d_out),
                          DENSE + (what if last else "") + ("; last layer: no ELU, no dropout" if last else "")))
            rules.append((rf"{decoder}\.layers\.{i}\.bias", (d_out,), BIAS))
    return rules


def _evaluate(expression: str, config: Config) -> int:
    values = {s: f(config) for s, (_, f) in SYMBOLS.items()} | _decoder_symbols(config)
    if not re.fullmatch(r"[A-Za-z0-9_+*]+", expression):
        raise ValueError(f"shape expression {expression!r}: only symbols, integers, + and *")
    return int(eval(expression, {"__builtins__": {}}, values))  # noqa: S307  symbols and + * only (checked above)


def weight_rows(config: Config) -> list[tuple[str, tuple[str, ...], tuple[int, ...], str]]:
    """(name, symbolic shape, shape for `config`, layout) of every canonical weight, in canonical order."""
    rules = _rules(config)
    rows = []
    for name, shape in parameter_shapes(config).items():
        matching = [(symbolic, layout) for pattern, symbolic, layout in rules if re.fullmatch(pattern, name)]
        if len(matching) != 1:
            raise ValueError(f"canonical weight {name!r} matches {len(matching)} layout rules in "
                             f"mmtp.contract_tables (expected exactly one): add or fix its rule")
        symbolic, layout = matching[0]
        rows.append((name, symbolic, tuple(shape), layout))
    return rows


def symbolic_shapes(config: Config) -> dict[str, tuple[int, ...]]:
    """Every weight's symbolic shape evaluated for `config` (a test compares it with `parameter_shapes`)."""
    return {name: tuple(_evaluate(e, config) for e in symbolic) for name, symbolic, _, _ in weight_rows(config)}


def _shape(symbolic: tuple[str, ...]) -> str:
    return "(" + ", ".join(e.replace("*", " ").replace("+", " + ") for e in symbolic) + ("," if len(symbolic) == 1 else "") + ")"


def _cell(text: str) -> str:
    """A Markdown table cell: a pipe inside it would end the cell."""
    return text.replace("|", "\\|")


def weights_markdown(config: Config | None = None) -> str:
    """The weight table as Markdown, with the symbols' table above it."""
    config = Config() if config is None else config
    column = "paper" if config == Config() else "this configuration"
    lines = [f"| symbol | what | {column} |", "|---|---|---|"]
    for symbol, (what, value) in SYMBOLS.items():
        lines.append(f"| {symbol} | {what} | {value(config)} |")
    hidden = ", ".join(_decoder_symbols(config))
    lines.append(f"| {hidden} | the decoders' hidden widths (`decoder_hidden`) | "
                 f"{', '.join(map(str, config.decoder_hidden))} |")
    lines += ["", f"| name | shape | {column} | layout |", "|---|---|---|---|"]
    for name, symbolic, shape, layout in weight_rows(config):
        lines.append(f"| `{name}` | {_shape(symbolic)} | {shape} | {_cell(layout)} |")
    return "\n".join(lines) + "\n"


# what each tensor is, in a porter's words; a name of the schema without an entry is an error
TENSOR_MEANING = {
    "agents": "each agent's past states (x, y, v_x, v_y, heading), target-centred frame; slot 0 is the target; missing steps are zeros",
    "agents_mask": "True = the agent slot is present; slot 0 (the target) must be",
    "lanes": "each lane's waypoints (x, y, direction), target-centred frame",
    "lane_attributes": "per lane one category per attribute (turn none/left/right, in intersection, traffic control); -1 = unknown",
    "lanes_mask": "True = the lane slot is present",
    "future": "the target's true future positions (loss and metrics only)",
    "trajectories": "each mode's future positions, target-centred frame",
    "probabilities": "softmax of the scores over the modes",
    "scores": "the modes' logits",
    "agent_attention": "the target's attention over the agents, per head (0 on padded agents)",
    "map_attention": "each mode's attention over the waypoints (0 on padded lanes; all 0 with no lane)",
    "agent_features": "agent encoder: the LSTM's last output per agent",
    "waypoint_features": "map encoder: the fused feature of every waypoint",
    "interaction": "agent-agent encoder: the target's feature after attending to the agents",
    "map_heads": "multi-modal attention: each mode's head output, before the residual",
    "mode_features": "agent-map encoder: each mode's feature after the block",
    "decoder_input": "`[agent_features of the target, interaction, mode_features]` per mode",
}


def tensors_markdown(config: Config | None = None) -> str:
    """Every input, output and named intermediate: axes, dtype kind, shape for the paper (N 11, L 40, W 10)."""
    config = Config() if config is None else config
    groups = (("input", schema.INPUTS), ("ground truth", schema.FUTURE), ("output", schema.OUTPUTS),
              ("intermediate", schema.INTERMEDIATES))
    lines = ["| | name | axes | dtype | paper, B = 1 | what |", "|---|---|---|---|---|---|"]
    for group, table in groups:
        for name, (axes, kind) in table.items():
            if name not in TENSOR_MEANING:
                raise ValueError(f"schema name {name!r} has no entry in mmtp.contract_tables.TENSOR_MEANING")
            shape = schema.shape_of(name, config, B=1, N=config.num_agents, L=config.num_lanes,
                                    W=config.waypoints_per_lane)
            lines.append(f"| {group} | `{name}` | ({', '.join(axes)}) | {kind} | {shape} | {_cell(TENSOR_MEANING[name])} |")
    return "\n".join(lines) + "\n"


TABLES = {"weights": weights_markdown, "tensors": tensors_markdown}


def render(name: str) -> str:
    """One generated table of the porting guide, for the paper's configuration."""
    return TABLES[name]()


GENERATED = re.compile(r"(<!-- generated: (\w+) -->\n)(.*?)(<!-- end generated -->)", re.S)


def update_page(text: str) -> str:
    """The page with every generated block rendered anew (an unknown table name is an error)."""
    def fill(match: re.Match) -> str:
        if match.group(2) not in TABLES:
            raise ValueError(f"generated block {match.group(2)!r}: expected one of {sorted(TABLES)}")
        return match.group(1) + render(match.group(2)) + match.group(4)

    return GENERATED.sub(fill, text)


if __name__ == "__main__":
    import sys
    from pathlib import Path

    for page in map(Path, sys.argv[1:] or ["docs/porting.md"]):
        page.write_text(update_page(page.read_text(encoding="utf-8")), encoding="utf-8")
        print(f"rewrote the generated tables of {page}")
