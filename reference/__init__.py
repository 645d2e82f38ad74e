"""The NumPy reference of the model: the spec in executable form.

Imports NumPy only (never torch). Layers live in `mmtp.reference.layers`, the model's parts
in `mmtp.reference.model`; the loss in `loss`, the metrics in `metrics`, sizes in `config`,
inputs in `batch`, the weight format in `weights`.

    from mmtp.reference import Config, init_weights, forward
    outputs = forward(init_weights(Config(), seed=0), batch, Config())
"""

from .batch import INPUT_KEYS, validate_batch
from .config import PAPER, PAPER_PARAMETER_COUNT, Config, small_config
from .loss import loss
from .metrics import evaluate
from .model import forward
from .model.forward import INTERMEDIATE_KEYS, OUTPUT_KEYS
from .params import count_by_layer, parameter_count
from .weights import check_weights, init_weights, load_weights, parameter_shapes, save_weights

__all__ = [
    "Config", "INPUT_KEYS", "INTERMEDIATE_KEYS", "OUTPUT_KEYS", "PAPER", "PAPER_PARAMETER_COUNT",
    "check_weights", "count_by_layer", "evaluate", "forward", "init_weights", "load_weights", "loss",
    "parameter_count", "parameter_shapes", "save_weights", "small_config", "validate_batch",
]
