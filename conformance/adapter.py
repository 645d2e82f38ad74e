"""The adapter protocol: how the suite drives an implementation under test.

An implementation plugs in through a factory, named `module:callable` on the command line
(`mmtp conform --impl mypkg.port:make_adapter`) or by the `MMTP_IMPL` environment variable
under pytest. The factory takes the model's configuration and returns an adapter:

    factory(config: mmtp.spec.Config) -> Adapter

A port in another language plugs in as a command instead, `--impl exec:COMMAND`: the suite
runs it as a child process and talks to it over its standard input and output (the process
protocol, `mmtp.conformance.process`, docs/protocol.md); `--isolate` serves any of the
adapters above the same way, in a child process, so that every call has a timeout.

An adapter is any object with these attributes (subclassing `Adapter` is a convenience,
not a requirement):

    name: str                     shown in the report ("torch float32 (fast)")
    version: str                  the implementation's version, recorded in the report
    dtype: numpy dtype            the precision it computes in (float32 or float64); it
                                  selects the tolerance column
    capabilities: set of str      what it can do, from CAPABILITIES below
    load_weights(weights)         canonical weights (`mmtp.spec.weights`, float64
                                  NumPy arrays by canonical name); cast as you need
    forward(batch) -> dict        inference (dropout off) on a NumPy batch
                                  (`mmtp.spec.batch`): "trajectories", "probabilities",
                                  "scores"; with "attention" also "agent_attention" and
                                  "map_attention"; with "intermediates" any of
                                  mmtp.spec.INTERMEDIATE_KEYS it has. NumPy arrays out.
                                  Padded slots may hold NaN or inf: handling that is the
                                  implementation's job, and a check.
    loss(trajectories, scores, future, alpha, beta) -> dict          ("loss")
        the keys of `mmtp.reference.loss`: "loss", "score_loss", "trajectory_loss",
        "best_mode", "soft_targets", "final_displacement_errors"
    metrics(trajectories, future, probabilities, k, miss_threshold) -> dict   ("metrics")
        Argoverse 1 semantics, the keys of `mmtp.reference.evaluate`: per sample "min_ade",
        "min_fde", "miss", "best_mode" and, with probabilities, "brier_min_fde",
        "best_probability"; the means "minADE", "minFDE", "MR", "brier-minFDE"
    metrics(..., convention="argoverse2")                            ("metrics_argoverse2")
        Argoverse 2 semantics (`mmtp.reference.metrics`): every submitted mode scored in
        submitted order (M <= K), probabilities in [0, 1] normalised over all of them
    loss_gradients(trajectories, scores, future, alpha, beta) -> dict  ("loss_gradients")
        {term: {"trajectories": dterm/dY, "scores": dterm/ds}} for term in
        "loss", "score_loss", "trajectory_loss"
    model_gradients(batch, alpha, beta) -> dict                      ("model_gradients")
        gradients through the model in inference mode (dropout off) on a batch with a
        "future": {term: {"map_heads": ..., "decoder_input": ..., "trajectories": ...,
        "scores": ...}} for the same three terms, w.r.t. those named tensors of the graph

    parameter_gradients(batch, alpha, beta) -> dict                  ("parameter_gradients")
        through the model in inference mode on a batch with a "future": {term: {canonical
        weight name: d term / d weight, in the canonical layout}} for the same three terms

A method of a capability the adapter does not declare is never called: the checks that
need it are reported as "not supported". An adapter may also raise `NotSupported` from a
method at run time (say, an exported graph without attention outputs); the check is then
reported as "not supported" too, never as passed.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import inspect
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

import numpy as np

from mmtp.spec import Config

from .adapters import ADAPTERS

CAPABILITIES = {
    "forward": "inference on a NumPy batch: trajectories, probabilities, scores",
    "attention": "forward also returns agent_attention (B, H, N) and map_attention (B, M, L, W)",
    "intermediates": "forward also returns named intermediates (mmtp.spec.INTERMEDIATE_KEYS)",
    "loss": "the training loss and its parts on given predictions",
    "metrics": "minADE, minFDE, miss rate and brier-minFDE (Argoverse 1)",
    "metrics_argoverse2": "metrics(..., convention='argoverse2') scores Argoverse 2's way",
    "loss_gradients": "gradients of the loss terms w.r.t. trajectories and scores",
    "model_gradients": "gradients of the loss terms w.r.t. the model's map_heads, decoder_input, outputs",
    "parameter_gradients": "gradients of the loss terms w.r.t. every canonical weight, through the model",
}

# Built-in implementations: the table `mmtp.conformance.adapters.ADAPTERS`; name -> "module:factory".
BUILTINS = {name: entry.factory for name, entry in ADAPTERS.items()}


class NotSupported(Exception):
    """Raised by an adapter (or the suite) when a capability is missing."""


class AdapterError(TypeError, ValueError):
    """The implementation under test cannot be loaded: its module does not import, its
    factory raises, or what it returns is not an adapter. A ValueError, so that `mmtp
    conform` exits 2 (a usage error, not a verdict) with this message; a TypeError, as a
    non-adapter is."""


@runtime_checkable
class AdapterProtocol(Protocol):
    name: str
    version: str
    dtype: Any
    capabilities: Any

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None: ...

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]: ...


class Adapter:
    """Convenience base class. Override what you support and list it in `capabilities`."""

    name = "unnamed implementation"
    version = "unknown"
    dtype = np.float64
    capabilities: frozenset[str] = frozenset({"forward"})

    def __init__(self, config: Config):
        self.config = config

    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        raise NotImplementedError

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0) -> dict[str, np.ndarray]:
        raise NotSupported("loss")

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0) -> dict[str, Any]:
        raise NotSupported("metrics")

    def loss_gradients(self, trajectories, scores, future, alpha=0.5, beta=1.0) -> dict[str, dict[str, np.ndarray]]:
        raise NotSupported("loss_gradients")

    def model_gradients(self, batch, alpha=0.5, beta=1.0) -> dict[str, dict[str, np.ndarray]]:
        raise NotSupported("model_gradients")

    def parameter_gradients(self, batch, alpha=0.5, beta=1.0) -> dict[str, dict[str, np.ndarray]]:
        raise NotSupported("parameter_gradients")


def validate_adapter(adapter: Any) -> None:
    """Refuse an adapter that lacks the protocol's attributes, with a message naming them."""
    problems = []
    for attr in ("name", "version", "dtype", "capabilities", "load_weights", "forward"):
        if not hasattr(adapter, attr):
            problems.append(f"missing attribute {attr!r}")
    if not problems:
        try:
            if isinstance(adapter.capabilities, str):
                raise TypeError("a str")
            caps = set(adapter.capabilities)
        except TypeError:
            caps = set()
            problems.append(f"capabilities must be a set of names, got {adapter.capabilities!r}")
        unknown = sorted(caps - set(CAPABILITIES))
        if unknown:
            problems.append(f"unknown capabilities {unknown}; known are {sorted(CAPABILITIES)}")
        if caps and "forward" not in caps:
            problems.append("capabilities must include 'forward'")
        for cap in sorted(caps & {"loss", "metrics", "loss_gradients", "model_gradients", "parameter_gradients"}):
            if not callable(getattr(adapter, cap, None)):
                problems.append(f"declares {cap!r} but has no method {cap}()")
        try:
            known_dtype = np.dtype(adapter.dtype) in (np.dtype(np.float32), np.dtype(np.float64))
        except TypeError:  # not a dtype at all
            known_dtype = False
        if not known_dtype:
            problems.append(f"dtype must be float32 or float64, got {adapter.dtype!r}")
    if problems:
        raise AdapterError(f"not a conformance adapter ({type(adapter).__name__}): " + "; ".join(problems))


EXEC_SCHEME = "exec:"
"""`--impl exec:COMMAND`: a port in any language, run as a child process and driven through the
process protocol (`mmtp.conformance.process`, docs/protocol.md); COMMAND is split as a POSIX
shell would split it."""


@contextlib.contextmanager
def _starting(start_timeout: float | None, what: str):
    """User code that builds an in-process adapter (importing its module, calling its factory),
    bounded by `start_timeout` (default: the process protocol's hello limit): past it, an `AdapterError`."""
    from mmtp.spec.bounds import TimeLimitExceeded, deadline

    from .process import DEFAULT_START_TIMEOUT

    try:
        with deadline(DEFAULT_START_TIMEOUT if start_timeout is None else start_timeout, what, "--start-timeout"):
            yield
    except TimeLimitExceeded as exc:
        raise AdapterError(str(exc)) from None


def resolve_factory(spec: str, *, timeout: float | None = None,
                    start_timeout: float | None = None) -> tuple[str, Callable[[Config], Any]]:
    """A built-in name, "package.module:callable" or "exec:COMMAND" -> (the resolved target, the factory).

    `timeout` bounds every request to a port in a child process, `start_timeout` its hello
    (seconds; None: the protocol's defaults): an `exec:` port, or a factory that takes them
    (the built-in `c`)."""
    if spec.startswith(EXEC_SCHEME):
        from .process import exec_factory

        return spec, exec_factory(spec[len(EXEC_SCHEME):], timeout=timeout, start_timeout=start_timeout)
    target = BUILTINS.get(spec, spec)
    if ":" not in target:
        raise ValueError(f"--impl {spec!r}: expected one of {sorted(BUILTINS)}, 'package.module:factory' or "
                         f"'{EXEC_SCHEME}COMMAND'")
    module_name, _, attr = target.partition(":")
    try:
        with _starting(start_timeout, f"--impl {spec!r}: importing {module_name!r}"):
            module = importlib.import_module(module_name)
    except (KeyboardInterrupt, AdapterError):
        raise
    except BaseException as exc:  # noqa: B036  not found, or the module raises (SystemExit included) on import
        raise AdapterError(f"--impl {spec!r}: cannot import {module_name!r} ({type(exc).__name__}: {exc})") from exc
    factory = module
    for part in attr.split("."):
        if not hasattr(factory, part):
            raise ValueError(f"--impl {spec!r}: module {module_name!r} has no attribute {attr!r}")
        factory = getattr(factory, part)
    if not callable(factory):
        raise ValueError(f"--impl {spec!r}: {target} is not callable")
    given = {k: v for k, v in (("timeout", timeout), ("start_timeout", start_timeout)) if v is not None}
    if given:
        try:
            takes = set(inspect.signature(factory).parameters)
        except (TypeError, ValueError):
            takes = set()
        given = {k: v for k, v in given.items() if k in takes}
        if given:
            factory = functools.partial(factory, **given)
    return target, factory


def load_adapter(impl: Any, config: Config, *, isolate: bool = False, timeout: float | None = None,
                 start_timeout: float | None = None) -> Any:
    """Build an adapter from a built-in name, a "module:callable" or "exec:COMMAND" string, a factory,
    or pass one through.

    `isolate`: run a named in-process adapter in a child process instead, behind the process
    protocol (`mmtp.conformance.process.server`), so that every call is bounded by `timeout`
    (its start by `start_timeout`) and a crash or an exit of the adapter fails the call
    instead of ending the caller. Without it, an in-process adapter's calls are bounded by
    `timeout` all the same, by the interpreter's alarm (`BoundedAdapter`), and importing its module
    and calling its factory by `start_timeout` (seconds; None: the process protocol's defaults;
    0: unbounded)."""
    in_child = isolate or isinstance(impl, str) and impl.startswith(EXEC_SCHEME)  # bounds its own start
    if isolate and not (isinstance(impl, str) and impl.startswith(EXEC_SCHEME)):
        if not isinstance(impl, str):
            raise AdapterError(f"isolate: a child process builds the adapter from its name; expected a built-in "
                               f"name or 'module:factory', got {impl!r}")
        from .process import isolate_factory

        impl = isolate_factory(impl, timeout=timeout, start_timeout=start_timeout)
    if isinstance(impl, AdapterProtocol) and not isinstance(impl, type):
        adapter = impl
    else:
        if isinstance(impl, str):
            _, factory = resolve_factory(impl, timeout=timeout, start_timeout=start_timeout)
        elif callable(impl):
            factory = impl
        else:
            raise AdapterError(f"impl: expected a name, 'module:callable', a factory or an adapter, got {impl!r}")
        label = f"--impl {impl!r}" if isinstance(impl, str) else f"impl {factory!r}"
        try:
            with contextlib.nullcontext() if in_child else _starting(start_timeout, f"{label}: the factory"):
                adapter = factory(config)
        except KeyboardInterrupt:
            raise
        except AdapterError:  # already names what could not be loaded (the limit included)
            raise
        except BaseException as exc:  # noqa: B036  SystemExit(0) from a factory is a load error, not exit 0
            raise AdapterError(f"{label}: the factory raised {type(exc).__name__}: {exc}") from exc
    validate_adapter(adapter)
    from .process import ProcessAdapter

    if isinstance(adapter, (ProcessAdapter, BoundedAdapter)):  # a child process's calls are bounded already
        return adapter
    return BoundedAdapter(adapter, timeout)


CALLS = tuple(name for name, value in vars(Adapter).items() if inspect.isfunction(value) and not name.startswith("_"))
"""Every method through which the suite calls into an implementation: the protocol's (`Adapter`'s)."""


class BoundedAdapter:
    """An in-process adapter whose every call (`CALLS`) has a time limit (`mmtp.spec.bounds.deadline`,
    the interpreter's alarm, in the main thread): a call past it raises `CallTimeout`, which ends its
    check as an error, unshrunk, and the run goes on to a verdict. Every other attribute is the adapter's.

    A hang in compiled code that never returns to the interpreter is out of its reach:
    `--isolate` runs the adapter in a child process, which is killed."""

    def __init__(self, adapter: Any, timeout: float | None = None) -> None:
        from .process import DEFAULT_TIMEOUT

        self._adapter = adapter
        self.timeout = DEFAULT_TIMEOUT if timeout is None else float(timeout)

    @property
    def wrapped(self) -> Any:
        """The adapter whose calls are bounded."""
        return self._adapter

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._adapter, name)
        if name not in CALLS or not callable(value):
            return value
        from mmtp.spec.bounds import TimeLimitExceeded, deadline

        from .process.errors import CallTimeout

        @functools.wraps(value)
        def bounded(*args, **kwargs):
            try:
                with deadline(self.timeout, f"{getattr(self._adapter, 'name', 'the adapter')}: {name}()", "--timeout"):
                    return value(*args, **kwargs)
            except TimeLimitExceeded as exc:
                raise CallTimeout(f"{exc}; --isolate also bounds a hang in compiled code", request=name) from None
        return bounded

    def __repr__(self) -> str:
        return f"BoundedAdapter({self._adapter!r}, timeout={self.timeout:g})"


__all__ = ["Adapter", "AdapterError", "AdapterProtocol", "BUILTINS", "BoundedAdapter", "CALLS", "CAPABILITIES",
           "EXEC_SCHEME", "NotSupported", "load_adapter", "resolve_factory", "validate_adapter"]
