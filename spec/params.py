"""Parameter counts, layer by layer, from the canonical shapes."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from .config import Config
from .weights import parameter_shapes


def count_by_layer(shapes: Mapping[str, tuple[int, ...]]) -> dict[str, int]:
    """Group parameters by layer (the name without its last component) and count them."""
    counts: dict[str, int] = {}
    for name, shape in shapes.items():
        layer = name.rsplit(".", 1)[0]
        counts[layer] = counts.get(layer, 0) + int(np.prod(shape))
    return counts


def parameter_count(config: Config) -> int:
    """Total number of parameters of the model for `config` (6,328,125 for the paper's)."""
    return sum(count_by_layer(parameter_shapes(config)).values())
