"""The canonical weight format: a flat mapping from documented names to arrays.

Every implementation loads and saves these names (the torch bridge, the conformance
adapters, future ports). Layouts are input-major, as in the paper's Keras code:

    <prefix>.weight      dense kernel (d_in, d_out):   y = x W + b
    <prefix>.bias        (d_out,)
    agent_encoder.conv.weight        (k, c_in, c_out)   y[t] = b + sum_j x[t + j] W[j]
    agent_encoder.lstm.input_weight  (c_in, 4H)  gate columns [i | f | g | o]
    agent_encoder.lstm.recurrent_weight (H, 4H)  same gate order
    agent_encoder.lstm.bias          (4H,)       one bias (PyTorch's b_ih + b_hh)
    *.norm{1,2}.weight / .bias       LayerNorm gamma / beta (E,)
    attention query/key/value        (E, H d); head h owns columns [h d, (h + 1) d)

`parameter_shapes(config)` lists every name with its shape in canonical order; it is the
single source of truth for names. Files are `.npz`, written and read with
`allow_pickle=False`: the weights plus two string entries, `__format__` and `__config__`
(the configuration's JSON), so a file carries the configuration it was made for.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from .arguments import dtype_kind
from .config import Config
from .files import atomic_write
from .npz import read_npz

FORMAT = "mmtp-weights/1"
# No canonical parameter of any sensible configuration comes near this (the paper's largest,
# the decoders' first layers, is 768 x 768 float64 = 4.7 MB); a header declaring more is refused
# before it is inflated.
_MAX_WEIGHT_BYTES = 256 * 1024**2
_META_KEYS = ("__format__", "__config__")


def _dense(prefix: str, d_in: int, d_out: int) -> list[tuple[str, tuple[int, ...]]]:
    return [(f"{prefix}.weight", (d_in, d_out)), (f"{prefix}.bias", (d_out,))]


def _encoder_block(prefix: str, c: Config, attention: list[tuple[str, tuple[int, ...]]]):
    e = c.embed_dim
    return (
        attention
        + [(f"{prefix}.norm1.weight", (e,)), (f"{prefix}.norm1.bias", (e,))]
        + _dense(f"{prefix}.ffn.hidden", e, c.ffn_dim)
        + _dense(f"{prefix}.ffn.output", c.ffn_dim, e)
        + [(f"{prefix}.norm2.weight", (e,)), (f"{prefix}.norm2.bias", (e,))]
    )


def _mlp(prefix: str, d_in: int, hidden: tuple[int, ...], d_out: int):
    widths = (d_in, *hidden, d_out)
    out = []
    for i in range(len(widths) - 1):
        out += _dense(f"{prefix}.layers.{i}", widths[i], widths[i + 1])
    return out


def parameter_shapes(config: Config) -> dict[str, tuple[int, ...]]:
    """Every canonical parameter name and its shape, in canonical order."""
    c = config
    e, h4 = c.embed_dim, 4 * c.embed_dim
    aa_width = c.num_heads * c.head_dim  # agent-agent heads, concatenated
    mm_width = c.num_modes * c.embed_dim  # multi-modal heads: one E-wide feature per mode
    shapes: list[tuple[str, tuple[int, ...]]] = [
        ("agent_encoder.conv.weight", (c.conv_kernel, c.agent_state_dim, c.conv_channels)),
        ("agent_encoder.conv.bias", (c.conv_channels,)),
        ("agent_encoder.lstm.input_weight", (c.conv_channels, h4)),
        ("agent_encoder.lstm.recurrent_weight", (e, h4)),
        ("agent_encoder.lstm.bias", (h4,)),
    ]
    shapes += _dense("map_encoder.waypoint", c.waypoint_dim, c.waypoint_hidden)
    shapes += _dense("map_encoder.lane_attributes", c.lane_attribute_dim, c.lane_attribute_hidden)
    shapes += _dense("map_encoder.fusion", 2 * c.waypoint_hidden + c.lane_attribute_hidden, e)
    shapes += _encoder_block(
        "agent_agent", c,
        _dense("agent_agent.attention.query", e, aa_width)
        + _dense("agent_agent.attention.key", e, aa_width)
        + _dense("agent_agent.attention.value", e, aa_width)
        + _dense("agent_agent.attention.output", aa_width, e),
    )
    shapes += _encoder_block(
        "agent_map", c,
        _dense("agent_map.attention.query", e, mm_width)
        + _dense("agent_map.attention.key", e, mm_width)
        + _dense("agent_map.attention.value", e, mm_width),
    )
    shapes += _mlp("trajectory_decoder", c.decoder_input_dim, c.decoder_hidden, 2 * c.future_steps)
    shapes += _mlp("score_decoder", c.decoder_input_dim, c.decoder_hidden, 1)
    return dict(shapes)


def init_weights(config: Config, seed: int = 0, dtype=np.float64) -> dict[str, np.ndarray]:
    """Deterministic random weights for any configuration.

    Matrices: Glorot-uniform, U(-a, a) with a = sqrt(6 / (fan_in + fan_out)); biases U(-0.1, 0.1);
    LayerNorm gamma 1 + U(-0.1, 0.1), beta U(-0.1, 0.1). Biases and norms are random on
    purpose: a zero bias hides a bias bug. Parameter i is drawn from its own stream
    `default_rng([seed, i])`, so the values depend only on the seed and the canonical order.
    """
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"init_weights: seed must be an int >= 0, got {seed!r}")
    weights = {}
    for i, (name, shape) in enumerate(parameter_shapes(config).items()):
        rng = np.random.default_rng([int(seed), i])
        if ".norm" in name and name.endswith(".weight"):
            value = 1.0 + rng.uniform(-0.1, 0.1, shape)
        elif len(shape) == 1:
            value = rng.uniform(-0.1, 0.1, shape)
        else:
            fan_in = int(np.prod(shape[:-1]))
            fan_out = shape[-1] * (shape[0] if len(shape) == 3 else 1)
            a = np.sqrt(6.0 / (fan_in + fan_out))
            value = rng.uniform(-a, a, shape)
        weights[name] = value.astype(dtype)
    return weights


def describe_mismatch(expected: Mapping[str, tuple[int, ...]], actual: Mapping[str, tuple[int, ...]]) -> list[str]:
    """What differs between two name -> shape tables: every missing, unexpected and wrongly
    shaped name, one phrase per kind (empty when they match). Shared by every format check."""
    missing = [n for n in expected if n not in actual]
    unexpected = sorted(n for n in actual if n not in expected)
    wrong = [f"{n}: expected {tuple(expected[n])}, got {tuple(actual[n])}"
             for n in expected if n in actual and tuple(actual[n]) != tuple(expected[n])]
    problems = []
    if missing:
        problems.append(f"missing {len(missing)}: {missing}")
    if unexpected:
        problems.append(f"unexpected {len(unexpected)}: {unexpected}")
    if wrong:
        problems.append(f"wrong shape {len(wrong)}: {wrong}")
    return problems


def _is_real(a: np.ndarray) -> bool:
    """An int or float array (not bool, complex, string or object)."""
    return dtype_kind(a.dtype) in ("float", "int")


def check_weights(weights: Mapping[str, np.ndarray], config: Config) -> None:
    """Raise one ValueError naming every missing, unexpected, wrongly shaped, non-numeric and
    non-finite entry. Integer arrays pass here (the torch bridge refuses them separately)."""
    expected = parameter_shapes(config)
    problems = describe_mismatch(expected, {n: tuple(np.shape(a)) for n, a in weights.items()})
    fitting = [n for n in expected if n in weights and tuple(np.shape(weights[n])) == expected[n]]
    # strings are not parsed, booleans are not numbers, complex values would lose their imaginary part
    bad_dtypes = [f"{n} ({np.asarray(weights[n]).dtype})" for n in fitting if not _is_real(np.asarray(weights[n]))]
    if bad_dtypes:
        problems.append(f"not real numbers: {bad_dtypes}")
    bad_values = [n for n in fitting if _is_real(np.asarray(weights[n]))
                  and not np.all(np.isfinite(np.asarray(weights[n], dtype=np.float64)))]
    if bad_values:
        problems.append(f"non-finite values in {bad_values}")
    if problems:
        raise ValueError("weights do not match the configuration: " + "; ".join(problems))


def save_weights(path: str | os.PathLike, weights: Mapping[str, np.ndarray], config: Config) -> None:
    """Write canonical weights and their configuration to an `.npz` file (no pickle), atomically
    (`mmtp.spec.files.atomic_write`: a failure leaves an existing file as it was)."""
    check_weights(weights, config)
    arrays = {name: np.asarray(weights[name]) for name in parameter_shapes(config)}
    arrays["__format__"] = np.array(FORMAT)
    arrays["__config__"] = np.array(config.to_json())
    with atomic_write(path, what="weights file") as f:
        np.savez(f, **arrays)


def load_weights(path: str | os.PathLike, config: Config | None = None) -> tuple[dict[str, np.ndarray], Config]:
    """Read an `.npz` weight file with `allow_pickle=False`; check it against its configuration.

    If `config` is given it must equal the one stored in the file. Every problem is a
    ValueError naming the file (or, for the arrays, every offending entry).
    """
    where = repr(os.fspath(path))

    entries = read_npz(path, "load_weights", only=_META_KEYS)  # two small strings, read first
    fmt = entries.get("__format__")
    if fmt is None or fmt.shape != () or fmt.dtype.kind != "U" or str(fmt) != FORMAT:
        raise ValueError(f"load_weights: {where} has no '__format__' entry equal to {FORMAT!r}")
    stored_json = entries.get("__config__")
    if stored_json is None or stored_json.shape != () or stored_json.dtype.kind != "U":
        raise ValueError(f"load_weights: {where} has no '__config__' entry (a JSON string)")
    try:
        stored = Config.from_json(str(stored_json))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"load_weights: {where} has an unusable '__config__' entry ({exc})") from exc
    if config is not None and config != stored:
        diff = {k: (v, stored.to_dict()[k]) for k, v in config.to_dict().items() if stored.to_dict()[k] != v}
        raise ValueError(f"load_weights: the file's configuration differs from the one given: {diff} (given, file)")
    expected = parameter_shapes(stored)

    def shapes_fit(headers):  # refuse by the zip headers, before any array is inflated
        problems = describe_mismatch(expected, {n: s for n, (s, _) in headers.items() if n not in _META_KEYS})
        if problems:
            raise ValueError(f"load_weights: {where}: weights do not match the file's configuration: "
                             + "; ".join(problems))

    entries = read_npz(path, "load_weights", check_headers=shapes_fit, max_member_bytes=_MAX_WEIGHT_BYTES)
    weights = {n: a for n, a in entries.items() if n not in _META_KEYS}
    bad_dtype = sorted(n for n, a in weights.items() if a.dtype.kind != "f")
    if bad_dtype:
        raise ValueError(f"load_weights: {where}: entries that are not floating point: {bad_dtype}")
    check_weights(weights, stored)
    return weights, stored


def subtree(weights: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The entries under `prefix.`, with the prefix removed (a view of one layer's params)."""
    p = prefix + "."
    return {name[len(p):]: value for name, value in weights.items() if name.startswith(p)}
