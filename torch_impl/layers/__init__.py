"""The model's layers as `nn.Module`s, one concept per module; nothing here knows the wiring.

Parameters use torch layouts ((out, in) for dense kernels); `mmtp.torch_impl.bridge` maps
them to the canonical, input-major names of `mmtp.spec.weights`.
"""

from .attention import FORMULATIONS, MultiHeadAttention, attend, folded_attention, literal_attention, masked_softmax
from .encoder_block import EncoderBlock
from .feed_forward import FeedForward
from .lstm import GATE_ORDER, LSTM
from .mlp import MLP
from .multi_modal_attention import MultiModalAttention

__all__ = [
    "EncoderBlock", "FORMULATIONS", "FeedForward", "GATE_ORDER", "LSTM", "MLP", "MultiHeadAttention",
    "MultiModalAttention", "attend", "folded_attention", "literal_attention", "masked_softmax",
]
