"""The contract every implementation of the model builds on (NumPy only).

What the reference, the production torch model, the conformance suite and every port
share, and nothing else:

- `config`    -- `Config`: every size, the loss and metric constants, the training recipe;
                 the named configurations (`Config.named`) and window presets (`WINDOWS`)
- `records`   -- `JsonRecord`: JSON round trips for settings dataclasses (Config, training settings)
- `schema`    -- the names and axes of the inputs, outputs, named intermediates, loss terms and metrics
- `batch`     -- the one validator of a batch (`check_layout` for shapes, `validate_batch` for values)
- `arguments` -- the argument checks of the loss and the metrics
- `weights`   -- canonical weight names, shapes and layouts; init; `.npz` save and load
- `npz`       -- the one safe `.npz` reader (no pickle; shapes checked before inflation)
- `params`    -- parameter counts from the canonical shapes

Imports run one way: `spec` <- `reference`, `torch_impl`, ports; `spec` imports neither.
"""

from .arguments import CONVENTIONS
from .batch import check_layout, validate_batch, validate_future
from .config import (CONFIG_METAVAR, LANE_ATTRIBUTES, NAMED_CONFIGS, PAPER, PAPER_PARAMETER_COUNT, TURN_DIRECTIONS, WINDOWS, Config,
                     named_configs_help, small_config, windows_help)
from .npz import read_npz
from .params import count_by_layer, parameter_count
from .records import JsonRecord
from .schema import (FUTURE_KEY, INPUT_KEYS, INPUTS, INTERMEDIATE_KEYS, INTERMEDIATES, LOSS_DIAGNOSTICS, LOSS_KEYS,
                     LOSS_TERM_KEYS, LOSS_TERMS, METRIC_KEYS, METRICS, OUTPUT_KEYS, OUTPUTS, SAMPLE_KEYS,
                     SAMPLE_METRIC_KEYS, SAMPLE_METRICS, shape_of)
from .weights import (FORMAT, check_weights, describe_mismatch, init_weights, load_weights, parameter_shapes,
                      save_weights, subtree)

__all__ = [
    "CONFIG_METAVAR", "CONVENTIONS", "Config", "FORMAT", "FUTURE_KEY", "INPUTS", "INPUT_KEYS", "INTERMEDIATES", "INTERMEDIATE_KEYS", "JsonRecord",
    "LANE_ATTRIBUTES", "LOSS_DIAGNOSTICS", "LOSS_KEYS", "LOSS_TERMS", "LOSS_TERM_KEYS", "METRICS",
    "METRIC_KEYS", "NAMED_CONFIGS", "OUTPUTS", "OUTPUT_KEYS", "PAPER", "PAPER_PARAMETER_COUNT", "SAMPLE_KEYS", "SAMPLE_METRICS",
    "SAMPLE_METRIC_KEYS", "TURN_DIRECTIONS", "WINDOWS",
    "check_layout", "check_weights", "count_by_layer", "describe_mismatch", "init_weights", "load_weights",
    "named_configs_help", "parameter_count", "parameter_shapes", "read_npz", "save_weights", "shape_of", "small_config", "subtree",
    "validate_batch", "validate_future", "windows_help",
]
