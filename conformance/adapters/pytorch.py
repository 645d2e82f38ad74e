"""The torch model (`mmtp.torch_impl`) as an implementation under test.

    mmtp conform --impl torch            float32, the fast attention formulation
    mmtp conform --impl torch64          float64, fast
    mmtp conform --impl torch-literal    float32, the literal formulation (and torch64-literal)

Inference runs under `torch.no_grad()` with the model in eval mode (dropout off). The loss
and the metrics are `mmtp.torch_impl.loss` / `evaluate` on tensors of the adapter's dtype;
gradients come from autograd: w.r.t. the loss's inputs (`loss_gradients`) and w.r.t. the
model's named intermediates `map_heads` and `decoder_input` and its outputs
(`model_gradients`), still in eval mode.

Threads: the suite's inputs are tiny, and on a shared 2-core CI machine torch's intra-op
threads spin against each other (measured: the CI profile on torch64 in 1.6 s with one
thread, 33 s with two under load). Each call therefore runs with `num_threads` threads
(default 1) and restores torch's setting afterwards; `num_threads=None` leaves it alone.

This is the only module of `mmtp.conformance` that imports torch.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Mapping

import numpy as np
import torch

import mmtp
from mmtp.spec import Config
from mmtp.spec.schema import LOSS_TERM_KEYS

from ..adapter import Adapter

_TERMS = LOSS_TERM_KEYS
_NUMPY_DTYPE = {torch.float32: np.float32, torch.float64: np.float64}


def _numpy(value):
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().numpy()
    return value


def _threads(method):
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        with self._thread_scope():
            return method(self, *args, **kwargs)

    return wrapper


class TorchAdapter(Adapter):
    capabilities = frozenset({"forward", "attention", "intermediates", "loss", "metrics", "metrics_argoverse2",
                              "loss_gradients", "model_gradients", "parameter_gradients"})

    def __init__(self, config: Config, dtype: torch.dtype = torch.float32, attention: str = "fast",
                 num_threads: int | None = 1):
        super().__init__(config)
        if dtype not in _NUMPY_DTYPE:  # the dtype picks the tolerance column: no other is defined
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype!r}")
        if num_threads is not None and (not isinstance(num_threads, int) or isinstance(num_threads, bool)
                                        or num_threads < 1):
            raise ValueError(f"num_threads: expected an int >= 1 or None, got {num_threads!r}")
        self.num_threads = num_threads
        from mmtp.torch_impl import MultiModalTransformer, batch_to_tensors, evaluate, loss

        self.torch_dtype = dtype
        self.dtype = _NUMPY_DTYPE[dtype]
        self.attention = attention
        self.name = f"torch {str(dtype).replace('torch.', '')} ({attention})"
        self.version = f"mmtp {getattr(mmtp, '__version__', 'unknown')} torch_impl, torch {torch.__version__}"
        self.model = MultiModalTransformer(config, attention=attention).to(dtype=dtype).eval()
        self._to_tensors = batch_to_tensors
        self.loss_fn = loss  # subclasses (tests' broken adapters) may replace it
        self.evaluate_fn = evaluate

    @contextlib.contextmanager
    def _thread_scope(self):
        if self.num_threads is None:
            yield
            return
        before = torch.get_num_threads()
        torch.set_num_threads(self.num_threads)
        try:
            yield
        finally:
            torch.set_num_threads(before)

    # ---- weights and inference ---------------------------------------------------------------
    @_threads
    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        self.model.load_canonical(weights)

    def _inputs(self, batch: Mapping[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return self._to_tensors(batch, dtype=self.torch_dtype)

    @_threads
    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.model.eval()
        with torch.no_grad():
            out = self.model.forward_batch(self._inputs(batch))
        return {k: _numpy(v) for k, v in out.items()}

    # ---- loss and metrics ------------------------------------------------------------------------
    def _tensor(self, a) -> torch.Tensor:
        return torch.tensor(np.array(a, order="C"), dtype=self.torch_dtype)  # positive strides (torch refuses negative)

    @_threads
    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        with torch.no_grad():
            out = self.loss_fn(self._tensor(trajectories), self._tensor(scores), self._tensor(future),
                               alpha=alpha, beta=beta)
        return {k: _numpy(v) for k, v in out.items()}

    @_threads
    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0, convention="argoverse1"):
        p = None if probabilities is None else self._tensor(probabilities)
        with torch.no_grad():
            out = self.evaluate_fn(self._tensor(trajectories), self._tensor(future), p, k=k,
                                   miss_threshold=miss_threshold, convention=convention)
        return {key: _numpy(v) for key, v in out.items()}

    # ---- gradients -------------------------------------------------------------------------------
    @staticmethod
    def _grads(terms: dict, wrt: dict[str, torch.Tensor]) -> dict[str, dict[str, np.ndarray]]:
        names, tensors = list(wrt), list(wrt.values())
        out = {}
        for term in _TERMS:
            if not terms[term].requires_grad:  # a term that depends on none of them: its gradients are 0
                grads = [None] * len(tensors)
            else:
                grads = torch.autograd.grad(terms[term], tensors, retain_graph=True, allow_unused=True)
            out[term] = {n: (np.zeros(tuple(t.shape), dtype=_numpy(t).dtype) if g is None else _numpy(g))
                         for n, g, t in zip(names, grads, tensors)}
        return out

    @_threads
    def loss_gradients(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        y = self._tensor(trajectories).requires_grad_(True)
        s = self._tensor(scores).requires_grad_(True)
        terms = self.loss_fn(y, s, self._tensor(future), alpha=alpha, beta=beta)
        return self._grads(terms, {"trajectories": y, "scores": s})

    @_threads
    def model_gradients(self, batch, alpha=0.5, beta=1.0):
        if "future" not in batch:
            raise ValueError("model_gradients: the batch needs a 'future'")
        self.model.eval()  # gradients of the inference function: dropout off
        x = self._inputs(batch)
        with torch.enable_grad():
            out = self.model.forward_batch(x)
            terms = self.loss_fn(out["trajectories"], out["scores"], x["future"], alpha=alpha, beta=beta)
            wrt = {k: out[k] for k in ("map_heads", "decoder_input", "trajectories", "scores")}
            return self._grads(terms, wrt)


    @_threads
    def parameter_gradients(self, batch, alpha=0.5, beta=1.0):
        """d term / d weight for every canonical weight (the bridge's layouts are permutations, so
        the gradients convert exactly as the weights do: `state_dict_to_canonical`)."""
        from mmtp.torch_impl.bridge import state_dict_to_canonical

        if "future" not in batch:
            raise ValueError("parameter_gradients: the batch needs a 'future'")
        self.model.eval()
        params = dict(self.model.named_parameters())
        x = self._inputs(batch)
        with torch.enable_grad():
            out = self.model.forward_batch(x)
            terms = self.loss_fn(out["trajectories"], out["scores"], x["future"], alpha=alpha, beta=beta)
            grads = self._grads(terms, params)
        return {term: state_dict_to_canonical(g, self.config) for term, g in grads.items()}


def make_float32(config: Config) -> TorchAdapter:
    return TorchAdapter(config, torch.float32, "fast")


def make_float64(config: Config) -> TorchAdapter:
    return TorchAdapter(config, torch.float64, "fast")


def make_literal_float32(config: Config) -> TorchAdapter:
    return TorchAdapter(config, torch.float32, "literal")


def make_literal_float64(config: Config) -> TorchAdapter:
    return TorchAdapter(config, torch.float64, "literal")
