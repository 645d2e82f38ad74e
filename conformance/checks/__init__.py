"""The checks, one module per section of the contract.

    interface           outputs present, shaped, float, finite
    equivalence         weight for weight with the reference: outputs, attention, intermediates
    masking             padded agent / lane slots change nothing, whatever they hold
    permutation         neighbours, lanes and waypoints within a lane are sets
    batch_independence  a sample depends on itself only, not on the batch or its size
    normalisation       probabilities and attention weights are distributions
    loss                the loss against its brute-force definition, and its properties
    metrics             the metrics (Argoverse 1) against the brute-force evaluator, and their properties
    winner_take_all     only the best mode gets the trajectory loss's gradient; soft targets are labels
    gradients           the loss's gradient w.r.t. every weight equals the reference's finite differences
    determinism         the same inputs give the same outputs; inputs are not modified

A check's id is `<module>.<property>`: the section is the module's name, so `--check
winner_take_all` selects every check of winner_take_all.py. `all_checks()` lists them in this order.
"""

from __future__ import annotations

from . import (  # noqa: F401  (registration happens on import, in this order)
    interface, equivalence, masking, permutation, batch_independence, normalisation, loss, metrics,
    winner_take_all, gradients, determinism,
)
from .base import REGISTRY, Check, Context, Example, register


def all_checks() -> list[Check]:
    return list(REGISTRY.values())


__all__ = ["Check", "Context", "Example", "REGISTRY", "all_checks", "register"]
