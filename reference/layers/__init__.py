"""Every layer of the model as a pure NumPy function, one concept per module.

Each function takes arrays and parameters explicitly, is vectorised over any leading batch
axes, carries its equation in the docstring and names the shapes on the lines that change
them. Nothing here knows the model's wiring; `mmtp.reference.model` composes these.
"""

from .activations import elu, sigmoid, softmax
from .attention import masked_softmax, multi_head_attention, scaled_dot_product_attention
from .conv1d import conv1d
from .dropout import dropout
from .encoder_block import transformer_encoder_block
from .feed_forward import feed_forward
from .layer_norm import layer_norm
from .linear import linear
from .lstm import lstm
from .multi_modal_attention import multi_modal_attention

__all__ = [
    "conv1d", "dropout", "elu", "feed_forward", "layer_norm", "linear", "lstm", "masked_softmax",
    "multi_head_attention", "multi_modal_attention", "scaled_dot_product_attention", "sigmoid",
    "softmax", "transformer_encoder_block",
]
