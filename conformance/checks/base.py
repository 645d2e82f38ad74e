"""What a check is, the registry of checks, and the context a check runs in.

A check is a named property with a hypothesis strategy for its examples, optional explicit
examples (run first, always), the capabilities it needs, and a body that takes one example
and returns its comparisons (`mmtp.conformance.compare`). The runner turns each check into
a hypothesis test; pytest and the CLI share the same checks.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mmtp.reference import forward as reference_forward
from mmtp.spec import init_weights
from mmtp.spec import Config
from mmtp.spec.domains import copy_in_layout

from ..adapter import NotSupported
from ..compare import Comparison
from ..tolerances import Tolerance, tolerance


@dataclass(frozen=True)
class Check:
    name: str  # "section.property", the section being the name of the check's module
    doc: str  # one line: what must hold
    body: Callable[["Context", Any], list[Comparison]]
    strategy: Callable[["Context"], Any]  # context -> hypothesis strategy
    requires: tuple[str, ...] = ("forward",)
    examples: Callable[["Context"], list] | None = None  # context -> explicit examples
    budget: float = 1.0  # multiplies the profile's number of examples
    uses_model: bool = True  # False: depends on no configuration (loss and metrics on arrays)


REGISTRY: dict[str, Check] = {}

SCALED_WEIGHTS = 3
"""The weight seed whose weights are pushed large: `init_weights(config, 3)` with every
attention's query and key projections times 3 (attention logits times 9) and the score
decoder's last layer times 300 (scores of ~100-300, past float32's exp overflow at 88.7).
Valid weights, on which a missing max-shift, a log of a softmax or a saturating attention
shows up (issue 15, gap 10)."""


SCORE_LAYER_FACTOR = 300.0  # the score decoder's last layer, times this in the scaled weights
ATTENTION_FACTOR = 3.0  # every attention's query and key projections, times this


def scaled_weights(config: Config, seed: int = SCALED_WEIGHTS) -> dict[str, np.ndarray]:
    """Canonical weights with large attention logits and scores (see SCALED_WEIGHTS)."""
    weights = init_weights(config, seed)
    for name in weights:
        if name.endswith(("attention.query.weight", "attention.key.weight")):
            weights[name] = weights[name] * ATTENTION_FACTOR
        elif name.startswith("score_decoder.") and name.split(".")[2] == str(_last_layer(weights, "score_decoder")):
            weights[name] = weights[name] * SCORE_LAYER_FACTOR
    return weights


def _last_layer(weights: dict, prefix: str) -> int:
    return max(int(k.split(".")[2]) for k in weights if k.startswith(prefix + ".layers."))


def register(name: str, doc: str, *, strategy, requires=("forward",), examples=None, budget=1.0,
             uses_model=True):
    """Decorator: register `body(ctx, example) -> list[Comparison]` as the check `name`."""

    def wrap(body):
        section = body.__module__.rpartition(".")[2]
        if body.__module__.startswith(__package__ + ".") and name.split(".")[0] != section:
            raise ValueError(f"check {name!r} lives in {section}.py: its id must start with {section + '.'!r}")
        if name in REGISTRY:
            raise ValueError(f"check {name!r} registered twice")
        REGISTRY[name] = Check(name, doc, body, strategy, tuple(requires), examples, budget, uses_model)
        return body

    return wrap


class Context:
    """Everything a check body needs: the adapter, the configuration, weights, the oracle, tolerances."""

    def __init__(self, adapter, config: Config, weight_seeds=(0, 1, 2, SCALED_WEIGHTS), factory=None):
        self.adapter = adapter
        self.config = config
        self.factory = factory  # config -> adapter, for the checks run at other configurations (None: not supported)
        self._others: dict[str, "Context"] = {}
        self.dtype = np.dtype(adapter.dtype)
        self.weight_seeds = tuple(weight_seeds)
        self._weights: dict[int, dict[str, np.ndarray]] = {}
        self._loaded: int | None = None

    # ---- capabilities and tolerances -------------------------------------------------------
    def has(self, capability: str) -> bool:
        return capability in set(self.adapter.capabilities)

    def at(self, config: Config) -> "Context":
        """A context for the same implementation at another configuration (its adapter built by the
        factory, once per configuration; the last few are kept)."""
        if self.factory is None:
            raise NotSupported("an adapter instance serves one configuration: pass its factory to run at others")
        if config == self.config:
            return self
        key = config.to_json()
        if key not in self._others:
            if len(self._others) >= 4:
                self._others.pop(next(iter(self._others))).close(_close_adapter)
            self._others[key] = Context(self.factory(config), config, self.weight_seeds)
        return self._others[key]

    def close(self, close_adapter=None) -> None:
        """Shut down the adapters this context built at other configurations, then its own
        (`close_adapter(adapter)`; by default an adapter's `close()` where it has one)."""
        close_adapter = close_adapter or _close_adapter
        for other in self._others.values():
            other.close(close_adapter)
        self._others.clear()
        close_adapter(self.adapter)

    def tol(self, kind: str, quantity: str) -> Tolerance:
        return tolerance(kind, self.dtype, quantity)

    # ---- weights -------------------------------------------------------------------------------
    def weights(self, seed: int = 0) -> dict[str, np.ndarray]:
        if seed not in self._weights:
            self._weights[seed] = (scaled_weights(self.config) if seed == SCALED_WEIGHTS
                                   else init_weights(self.config, seed))
        return self._weights[seed]

    def use_weights(self, seed: int = 0) -> dict[str, np.ndarray]:
        """Load the canonical weights of `seed` into the adapter (once) and return them."""
        if self._loaded != seed:
            self._loaded = None
            self.adapter.load_weights(copy.deepcopy(self.weights(seed)))
            self._loaded = seed
        return self.weights(seed)

    # ---- running ---------------------------------------------------------------------------
    def forward(self, batch: Mapping[str, np.ndarray], weights_seed: int = 0) -> dict[str, np.ndarray]:
        """The adapter's inference on a private copy of `batch` (each array in the dtype and memory
        layout it was given: `mmtp.spec.domains.copy_in_layout`), outputs as NumPy arrays."""
        self.use_weights(weights_seed)
        out = self.adapter.forward({k: copy_in_layout(v) for k, v in batch.items()})
        if not isinstance(out, Mapping):
            raise TypeError(f"adapter.forward returned {type(out).__name__}, expected a dict of arrays")
        for key in ("trajectories", "probabilities", "scores"):
            if key not in out:
                raise KeyError(f"adapter.forward returned no {key!r} (returned {sorted(out)})")
        if self.has("attention"):
            for key in ("agent_attention", "map_attention"):
                if key not in out:
                    raise KeyError(f"adapter declares 'attention' but forward returned no {key!r}")
        return {k: np.asarray(v) for k, v in out.items()}

    def reference(self, batch: Mapping[str, np.ndarray], weights_seed: int = 0) -> dict[str, np.ndarray]:
        """The oracle: `mmtp.reference.forward` in float64 on the same canonical weights."""
        return reference_forward(self.weights(weights_seed), batch, self.config)

    def cast(self, a) -> np.ndarray:
        """`a` rounded to the adapter's precision, back in float64 (what the brute force sees)."""
        return np.asarray(a, dtype=self.dtype).astype(np.float64)

    def call(self, capability: str, *args, **kwargs):
        if not self.has(capability):
            raise NotSupported(capability)
        if capability == "metrics_argoverse2":  # a convention of the metrics method
            return self.adapter.metrics(*args, convention="argoverse2", **kwargs)
        return getattr(self.adapter, capability)(*args, **kwargs)


@dataclass
class Example:
    """An explicit example with a readable label (shown as the falsifying example)."""

    label: str
    data: Any = field(repr=False)

    def __repr__(self) -> str:
        return f"Example({self.label!r})"


__all__ = ["ATTENTION_FACTOR", "Check", "Context", "Example", "REGISTRY", "SCALED_WEIGHTS", "SCORE_LAYER_FACTOR",
           "register", "scaled_weights"]


def _close_adapter(adapter) -> None:
    """An adapter that holds a resource (a port's child process) has `close()`."""
    close = getattr(adapter, "close", None)
    if callable(close):
        close()
