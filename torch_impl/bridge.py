"""The bridge between the canonical weight format and the torch model's `state_dict`.

Canonical names and layouts are those of the contract, `mmtp.spec.weights` (input-major, as in
Keras). The torch parameters carry the same names, with two exceptions, and torch layouts:

    canonical                               torch                                  conversion
    <layer>.weight (d_in, d_out)            <layer>.weight (d_out, d_in)           transpose (nn.Linear)
    agent_encoder.conv.weight (k, C_in, C)  agent_encoder.conv.weight (C, C_in, k) permute (2, 1, 0) (nn.Conv1d)
    agent_encoder.lstm.input_weight (C, 4H) agent_encoder.lstm.weight_ih (4H, C)   transpose, rename
    agent_encoder.lstm.recurrent_weight     agent_encoder.lstm.weight_hh (4H, H)   transpose, rename
      (H, 4H)
    every 1-D entry (biases, LayerNorm)     the same name                          none

The LSTM has a single bias in both formats (gate order [i | f | g | o] in both), so each
canonical entry is exactly one torch entry: the conversions are permutations of the same
numbers and round-trip bit for bit in both directions. Errors name every missing,
unexpected and wrongly shaped entry, in the naming of the side that was given.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from torch import Tensor, nn

from mmtp.spec import Config
from mmtp.spec.weights import check_weights, describe_mismatch, parameter_shapes

_RENAMES = {
    "agent_encoder.lstm.input_weight": "agent_encoder.lstm.weight_ih",
    "agent_encoder.lstm.recurrent_weight": "agent_encoder.lstm.weight_hh",
}


def _axes(ndim: int) -> tuple[int, ...]:
    """The permutation from a canonical entry to its torch layout (its own inverse)."""
    return tuple(reversed(range(ndim)))  # 1-D: identity; 2-D: transpose; 3-D conv: (2, 1, 0)


def name_table(config: Config) -> dict[str, tuple[str, tuple[int, ...], tuple[int, ...]]]:
    """canonical name -> (torch name, canonical shape, torch shape), in canonical order."""
    table = {}
    for name, shape in parameter_shapes(config).items():
        axes = _axes(len(shape))
        table[name] = (_RENAMES.get(name, name), tuple(shape), tuple(shape[a] for a in axes))
    return table


def canonical_to_state_dict(weights: Mapping[str, np.ndarray], config: Config) -> dict[str, Tensor]:
    """Canonical arrays -> a torch `state_dict` (CPU tensors of the arrays' own float dtype).

    Raises ValueError naming every missing, unexpected, wrongly shaped, non-float or
    non-finite entry (canonical names; `mmtp.spec.check_weights` does the first checks).
    """
    if not isinstance(weights, Mapping):
        raise ValueError(f"weights: expected a mapping of canonical names to arrays, got {type(weights).__name__}")
    check_weights(weights, config)
    not_float = [n for n in parameter_shapes(config) if not np.issubdtype(np.asarray(weights[n]).dtype, np.floating)]
    if not_float:
        raise ValueError(f"weights: expected floating-point arrays; not float: "
                         f"{[(n, str(np.asarray(weights[n]).dtype)) for n in not_float]}")
    state = {}
    for name, (torch_name, _, _) in name_table(config).items():
        value = np.asarray(weights[name])
        state[torch_name] = torch.tensor(np.ascontiguousarray(value.transpose(_axes(value.ndim))))
    return state


def state_dict_to_canonical(state_dict: Mapping[str, Tensor], config: Config) -> dict[str, np.ndarray]:
    """A torch `state_dict` -> canonical NumPy arrays (the tensors' dtype), in canonical order.

    The arrays are copies: a snapshot of a model's weights never changes as the model trains.

    Entries may be tensors or NumPy arrays. Raises ValueError naming every missing,
    unexpected or wrongly shaped entry (torch names).
    """
    if not isinstance(state_dict, Mapping):
        raise ValueError(f"state_dict: expected a mapping of names to tensors, got {type(state_dict).__name__}")
    table = name_table(config)
    expected = {torch_name: torch_shape for torch_name, _, torch_shape in table.values()}
    problems = describe_mismatch(expected, {n: tuple(np.shape(t)) for n, t in state_dict.items()})
    if problems:
        raise ValueError("state_dict entries do not match the configuration: " + "; ".join(problems))
    out = {}
    for name, (torch_name, _, _) in table.items():
        entry = state_dict[torch_name]
        value = entry.detach().cpu().numpy() if isinstance(entry, Tensor) else np.asarray(entry)
        out[name] = value.transpose(_axes(value.ndim)).copy()  # a copy even where the permutation is the identity
    return out


def parameter_counts(model: nn.Module) -> dict[str, int]:
    """Parameters per canonical layer (a name without its last component), counted from the
    module's own parameters and keyed and ordered as `mmtp.spec.count_by_layer`.

    Raises ValueError if the module has a parameter the canonical format does not name, or
    lacks one it does (so a count can never silently skip a tensor).
    """
    config = model.config
    to_canonical = {torch_name: name for name, (torch_name, _, _) in name_table(config).items()}
    params = dict(model.named_parameters())
    problems = describe_mismatch({n: () for n in to_canonical}, {n: () for n in params})
    if problems:
        raise ValueError("model parameters do not match the configuration: " + "; ".join(problems))
    counts: dict[str, int] = {}
    for torch_name, name in to_canonical.items():
        layer = name.rsplit(".", 1)[0]
        counts[layer] = counts.get(layer, 0) + params[torch_name].numel()
    return counts


__all__ = ["canonical_to_state_dict", "name_table", "parameter_counts", "state_dict_to_canonical"]
