"""The NumPy reference of the model: the spec in executable form.

Imports NumPy and the contract (`mmtp.spec`) only, never torch. Layers live in
`mmtp.reference.layers`, the model's parts in `mmtp.reference.model`; the loss in `loss`,
the metrics in `metrics`. Sizes, inputs, names and the weight format are the contract's:

    from mmtp.spec import Config, init_weights
    from mmtp.reference import forward
    outputs = forward(init_weights(Config(), seed=0), batch, Config())
"""

from .loss import loss
from .metrics import evaluate
from .model import forward

__all__ = ["evaluate", "forward", "loss"]
