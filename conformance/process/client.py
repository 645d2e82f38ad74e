"""The suite's side of the process protocol: a port in a child process, as an adapter.

    mmtp conform --impl "exec:ports/c/build/mmtp-c-port"        a port in any language
    mmtp conform --impl torch --isolate                          a Python adapter in a child process

`ProcessAdapter(argv, config)` starts the command, says hello (the configuration in, the
port's name, version, dtype and capabilities out) and then offers the adapter protocol of
`mmtp.conformance.adapter`: each method is one request and one reply (docs/protocol.md).
Every request has a deadline (`timeout`, seconds, from the moment it is sent to the end of
its reply; the hello has `start_timeout`, which covers the port's start: loading a runtime,
a JIT); reading and writing never block past it.

When the port breaks the protocol (`errors.PortFailure`: no reply in time, an exit, bytes
that are no frame, a reply of the wrong names, shapes or dtypes) the method raises it and,
unless the reply was merely wrong, kills the process (its whole process group). The next
request starts it afresh (hello, then the last weights it accepted), up to `max_restarts`
times; a port that cannot be restarted is abandoned, and every later request raises
`PortAbandoned` at once. So a hang costs one timeout per failing check, never the run.
A port that fails its very first hello starts abandoned (every check it would run fails);
one that cannot be executed at all (no such file) is a load error (`AdapterError`).
A reply with status "error" raises like an in-process adapter would (ValueError, ...),
"not_supported" raises `NotSupported`; neither kills the port.
"""

from __future__ import annotations

import builtins
import collections
import math
import os
import select
import shlex
import signal
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Mapping, Sequence

import numpy as np

from mmtp.spec import INPUT_KEYS, Config, check_layout, check_weights, parameter_shapes
from mmtp.spec.arguments import dtype_kind, prediction_shapes, real_array

from ..adapter import CAPABILITIES, AdapterError, NotSupported
from .errors import (PortAbandoned, PortBadReply, PortExited, PortFailure, PortMalformed, PortTimeout,
                     RemoteError)
from .frames import Frame, MalformedFrame, encode_frame, read_frame
from .messages import (ERROR_TYPES, MEAN_METRICS, PROTOCOL, STATUSES, WIRE_DTYPES, check_reply, input_kind,
                       nest_gradients, reply_spec)

DEFAULT_TIMEOUT = 60.0  # seconds per request: an export or a first compilation fits; a hang does not
DEFAULT_START_TIMEOUT = 120.0  # seconds for the hello: a process start, its imports, loading a runtime
MAX_RESTARTS = 5
STDERR_LINES = 20  # the end of the port's standard error quoted in a failure
SHUTDOWN_TIMEOUT = 5.0
_ERROR_CLASSES = {name: getattr(builtins, name) for name in ERROR_TYPES}  # "error_type" -> what is raised


def _describe_status(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by signal {-code} ({signal.Signals(-code).name})"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


def _kill_group(process: subprocess.Popen) -> None:
    """SIGKILL the port's process group (a shell and what it started, even after the shell has
    exited), then reap the port."""
    try:
        os.killpg(process.pid, signal.SIGKILL)  # the group outlives its leader while members remain
    except (ProcessLookupError, PermissionError):
        if process.poll() is None:
            process.kill()
    try:
        process.wait(timeout=10)
    except subprocess.TimeoutExpired:  # pragma: no cover - the kernel reaps a SIGKILLed process at once
        pass
    for pipe in (process.stdin, process.stdout):  # stderr: its reader closes it at its end
        try:
            if pipe is not None:
                pipe.close()
        except OSError:
            pass


class Channel:
    """One running port: frames out on its standard input, frames in from its standard output,
    each within a deadline; its standard error kept (the last lines) for the messages."""

    def __init__(self, argv: Sequence[str], *, cwd=None, env=None):
        self.process = subprocess.Popen(list(argv), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, bufsize=0, start_new_session=True, cwd=cwd, env=env)
        self._in, self._out = self.process.stdin.fileno(), self.process.stdout.fileno()
        os.set_blocking(self._in, False)
        os.set_blocking(self._out, False)
        self._stderr: collections.deque[str] = collections.deque(maxlen=STDERR_LINES)
        self._received = 0  # bytes of the frame being received
        self._drain = threading.Thread(target=self._drain_stderr, daemon=True)
        self._drain.start()
        self._finalizer = weakref.finalize(self, _kill_group, self.process)  # never leave a port behind

    def _drain_stderr(self) -> None:
        """Keep the last lines of the port's standard error (read in blocks: a chatty port costs little)."""
        stream, partial = self.process.stderr, b""
        while True:
            try:
                block = stream.read(1 << 16)  # unbuffered: one read, what is there
            except (OSError, ValueError):
                break
            if not block:
                break
            *lines, partial = (partial + block).split(b"\n")
            self._stderr.extend(line.decode("utf-8", "replace").rstrip() for line in lines[-STDERR_LINES:])
            partial = partial[-4096:]
        if partial:
            self._stderr.append(partial.decode("utf-8", "replace").rstrip())
        stream.close()  # here, once it has ended: closing it under a blocked read could hand its number on

    def stderr_tail(self) -> str:
        self._drain.join(timeout=0.2 if self.process.poll() is not None else 0)
        lines = [line for line in self._stderr if line.strip()]
        return ("; its standard error ends: " + " | ".join(lines[-5:]))[:1500] if lines else ""

    def alive(self) -> bool:
        return self.process.poll() is None

    def kill(self) -> None:
        self._finalizer()

    def _exited(self, request: str, when: str) -> PortExited:
        try:
            code = self.process.wait(timeout=2)
        except subprocess.TimeoutExpired:
            code = None
        self.kill()
        status = _describe_status(code) if code is not None else "it closed its standard output and was killed"
        return PortExited(f"the port exited ({status}) {when} {request!r}{self.stderr_tail()}", request=request)

    def send(self, data: bytes, deadline: float, request: str, timeout: float) -> None:
        view, position = memoryview(data), 0
        while position < len(view):
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.kill()
                raise PortTimeout(f"the port did not read the {request!r} request within {timeout:g} s (it read "
                                  f"{position} of {len(view)} bytes); killed{self.stderr_tail()}", request=request)
            _, writable, _ = select.select([], [self._in], [], remaining)
            if not writable:
                continue
            try:
                position += os.write(self._in, view[position:position + (1 << 20)])
            except BlockingIOError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                raise self._exited(request, "while it was sent the request") from None

    def _read(self, n: int, deadline: float, request: str, timeout: float) -> bytes:
        chunks, got = [], 0
        while got < n:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self.kill()
                raise PortTimeout(f"the port did not reply to {request!r} within {timeout:g} s (it wrote {got} of "
                                  f"the {n} bytes expected next); killed{self.stderr_tail()}", request=request)
            readable, _, _ = select.select([self._out], [], [], remaining)
            if not readable:
                continue
            try:
                chunk = os.read(self._out, min(n - got, 1 << 20))
            except BlockingIOError:
                continue
            if not chunk:
                raise self._exited(request, "before it finished its reply to" if self._received + got else
                                   "before it replied to")
            chunks.append(chunk)
            got += len(chunk)
        self._received += got
        return b"".join(chunks)

    def receive(self, deadline: float, request: str, timeout: float) -> Frame:
        self._received = 0
        try:
            return read_frame(lambda n: self._read(n, deadline, request, timeout))
        except MalformedFrame as exc:
            self.kill()
            raise PortMalformed(f"the port's reply to {request!r} is not a frame: {exc}; killed{self.stderr_tail()}",
                                request=request) from None


class ProcessAdapter:
    """A port running as a child process, driven through the process protocol (see the module docstring)."""

    def __init__(self, argv: Sequence[str], config: Config, *, timeout: float = DEFAULT_TIMEOUT,
                 start_timeout: float = DEFAULT_START_TIMEOUT, label: str | None = None, max_restarts: int = MAX_RESTARTS, outputs: Sequence[str] | None = None,
                 cwd=None, env=None):
        if not isinstance(config, Config):
            raise ValueError(f"config: expected a mmtp.spec.Config, got {type(config).__name__}")
        for name, value in (("timeout", timeout), ("start_timeout", start_timeout)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}: expected a number of seconds > 0, got {value!r}")
        argv = [str(a) for a in argv]
        if not argv:
            raise ValueError("argv: expected a command, got an empty one")
        self.argv, self.config, self.timeout, self.start_timeout = argv, config, float(timeout), float(start_timeout)
        self.label = label or shlex.join(argv)
        self.max_restarts, self.outputs = max_restarts, None if outputs is None else tuple(outputs)
        self._cwd, self._env = cwd, env
        self.failures: list[PortFailure] = []  # every protocol failure, in order
        self.restarts = 0
        self._channel: Channel | None = None
        self._hello: tuple | None = None
        self._weights: dict[str, np.ndarray] | None = None
        self._abandoned: str | None = None
        self._next_id = 1
        # until the port says otherwise (a port that never says hello runs the forward checks, which fail)
        self.name, self.version, self.dtype, self.capabilities = self.label, "unknown", np.float32, frozenset({"forward"})
        self.last_reply: dict[str, str] = {}  # the metadata of the last reply (a port may add timings)
        try:
            self._start()
        except PortFailure as exc:
            self._abandon(f"it did not start: {exc}")

    # ---- the process ---------------------------------------------------------------------------
    def _start(self) -> None:
        try:
            self._channel = Channel(self.argv, cwd=self._cwd, env=self._env)
        except OSError as exc:
            if self._hello is None:  # the command itself is wrong: a load error, as a factory that raises
                raise AdapterError(f"{self.label}: cannot start {self.argv[0]!r} ({type(exc).__name__}: {exc})") \
                    from None
            raise PortExited(f"the port could not be restarted ({exc})", request="hello") from None
        try:
            reply = self._exchange("hello", {"protocol": PROTOCOL, "config": self.config.to_json()}, {},
                                   timeout=self.start_timeout)
        except (ValueError, TypeError, RuntimeError, MemoryError, NotSupported) as exc:  # it refused the hello
            self._kill()
            if self._hello is None:
                raise AdapterError(f"{self.label}: the port refused to start: {exc}") from None
            raise PortBadReply(f"the restarted port refused the hello: {exc}", request="hello") from None
        hello = self._read_hello(reply)
        if self._hello is None:
            self._hello = hello
            self.name, self.version, dtype, caps = hello
            self.dtype, self.capabilities = np.dtype(dtype).type, frozenset(caps)
        elif hello != self._hello:
            self._kill()
            raise PortBadReply(f"the restarted port's hello {hello} differs from its first {self._hello}",
                               request="hello")
        if self._weights is not None:
            self._exchange("load_weights", {}, self._weights)

    def _read_hello(self, reply: Frame) -> tuple:
        m = reply.metadata

        def bad(problem: str) -> PortBadReply:
            self._kill()
            return PortBadReply(f"hello reply: {problem}", request="hello")

        if m.get("protocol") != PROTOCOL:
            raise bad(f"\"protocol\" is {m.get('protocol')!r}, expected {PROTOCOL!r}")
        for key in ("name", "version"):
            if not m.get(key, "").strip():
                raise bad(f"expected a non-empty {key!r}")
        if m.get("dtype") not in ("float32", "float64"):
            raise bad(f"\"dtype\" is {m.get('dtype')!r}, expected 'float32' or 'float64'")
        caps = tuple(sorted(set(m.get("capabilities", "").split())))
        unknown = sorted(set(caps) - set(CAPABILITIES))
        if unknown or "forward" not in caps:
            raise bad(f"\"capabilities\" {' '.join(caps)!r}: expected space-separated names of {sorted(CAPABILITIES)}, "
                      "'forward' among them" + (f" (unknown: {unknown})" if unknown else ""))
        return m["name"], m["version"], m["dtype"], caps

    def _kill(self) -> None:
        if self._channel is not None:
            self._channel.kill()
            self._channel = None

    def _abandon(self, reason: str) -> None:
        self._kill()
        self._abandoned = reason

    def _exchange(self, request: str, metadata: Mapping[str, str], tensors: Mapping[str, np.ndarray],
                  timeout: float | None = None) -> Frame:
        """Send one request and return its reply (status ok), or raise: PortFailure (the process is
        killed unless the reply was merely wrong), the error it replied with, NotSupported."""
        message_id = str(self._next_id)
        self._next_id += 1
        data = encode_frame({"request": request, "id": message_id, **metadata}, tensors)
        timeout = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + timeout
        channel = self._channel
        try:
            channel.send(data, deadline, request, timeout)
            reply = channel.receive(deadline, request, timeout)
            if reply.get("reply") != request or reply.get("id") != message_id:
                channel.kill()
                raise PortMalformed(f"the port answered {request!r} (id {message_id}) with a reply to "
                                    f"{reply.get('reply')!r} (id {reply.get('id')!r}); killed", request=request)
            status = reply.get("status")
            if status not in STATUSES:
                channel.kill()
                raise PortMalformed(f"{request} reply: \"status\" is {status!r}, expected one of {list(STATUSES)}; killed",
                                    request=request)
        except PortFailure as exc:
            self._channel = None  # the channel killed itself
            self.failures.append(exc)
            raise
        self.last_reply = dict(reply.metadata)
        if status == "not_supported":
            raise NotSupported(reply.get("message") or request)
        if status == "error":
            error_type = reply.get("error_type", "")
            cls = _ERROR_CLASSES.get(error_type, RemoteError)
            prefix = "" if cls is not RemoteError else (f"{error_type}: " if error_type else "")
            raise cls(f"{prefix}{reply.get('message') or '(the port gave no message)'} [{self.label}]")
        return reply

    def _request(self, request: str, metadata: Mapping[str, str], tensors: Mapping[str, np.ndarray]) -> Frame:
        if self._abandoned is not None:
            raise PortAbandoned(f"the port was abandoned: {self._abandoned}", request=request)
        if self._channel is None:
            last = self.failures[-1] if self.failures else None
            if self.restarts >= self.max_restarts:
                self._abandon(f"it failed {len(self.failures)} times, the last: {last}")
                raise PortAbandoned(f"the port was abandoned: {self._abandoned}", request=request)
            self.restarts += 1
            try:
                self._start()
            except PortFailure as exc:
                self._abandon(f"it did not restart: {exc}")
                raise PortAbandoned(f"the port was abandoned: {self._abandoned}", request=request) from None
        reply = self._exchange(request, metadata, tensors)
        spec = reply_spec(request, tensors, self.config, np.dtype(self.dtype).name, self.capabilities,
                          self.outputs if request == "forward" else None)
        try:
            check_reply(request, reply.tensors, spec)
        except PortBadReply as exc:
            self.failures.append(exc)
            raise
        return reply

    def _require(self, capability: str) -> None:
        if capability not in self.capabilities:
            raise NotSupported(capability)

    def close(self) -> None:
        """Ask the port to shut down (briefly), then make sure it is gone."""
        channel, self._channel = self._channel, None
        if channel is None:
            return
        if channel.alive():
            try:
                deadline = time.monotonic() + SHUTDOWN_TIMEOUT
                channel.send(encode_frame({"request": "shutdown", "id": str(self._next_id)}), deadline, "shutdown",
                             SHUTDOWN_TIMEOUT)
                channel.receive(deadline, "shutdown", SHUTDOWN_TIMEOUT)
                channel.process.wait(timeout=max(0.1, deadline - time.monotonic()))
            except (PortFailure, subprocess.TimeoutExpired, OSError):
                pass
        channel.kill()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- the adapter protocol ----------------------------------------------------------------------
    def load_weights(self, weights: Mapping[str, np.ndarray]) -> None:
        check_weights(weights, self.config)
        tensors = {name: np.asarray(weights[name], dtype=np.float64) for name in parameter_shapes(self.config)}
        self._weights = None  # until the port has accepted these
        self._request("load_weights", {}, tensors)
        self._weights = tensors

    def forward(self, batch: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        self._require("forward")
        if not isinstance(batch, Mapping):
            raise ValueError(f"batch: expected a mapping of arrays, got {type(batch).__name__}")
        arrays = {k: np.asarray(batch[k]) for k in INPUT_KEYS if k in batch}
        check_layout({k: a.shape for k, a in arrays.items()}, {k: dtype_kind(a.dtype) for k, a in arrays.items()},
                     self.config)
        with np.errstate(over="ignore", invalid="ignore"):
            tensors = {k: arrays[k].astype(WIRE_DTYPES[input_kind(k)][1]) for k in INPUT_KEYS}
        metadata = {} if self.outputs is None else {"outputs": " ".join(self.outputs)}
        return dict(self._request("forward", metadata, tensors).tensors)

    def _predictions(self, trajectories, future, scores=None, probabilities=None) -> dict[str, np.ndarray]:
        tensors = {"trajectories": real_array("trajectories", trajectories), "future": real_array("future", future)}
        if scores is not None:
            tensors["scores"] = real_array("scores", scores)
        if probabilities is not None:
            tensors["probabilities"] = real_array("probabilities", probabilities)
        prediction_shapes(tensors["trajectories"].shape, tensors["future"].shape,
                          None if scores is None else tensors["scores"].shape,
                          None if probabilities is None else tensors["probabilities"].shape)
        return tensors

    @staticmethod
    def _scalars(tensors: Mapping[str, np.ndarray]) -> dict:
        return {k: (v[()] if v.ndim == 0 else v) for k, v in tensors.items()}

    def loss(self, trajectories, scores, future, alpha=0.5, beta=1.0) -> dict[str, np.ndarray]:
        self._require("loss")
        tensors = self._predictions(trajectories, future, scores=scores)
        return self._scalars(self._request("loss", {"alpha": repr(float(alpha)), "beta": repr(float(beta))},
                                           tensors).tensors)

    def metrics(self, trajectories, future, probabilities=None, k=6, miss_threshold=2.0,
                convention="argoverse1") -> dict:
        self._require("metrics_argoverse2" if convention == "argoverse2" else "metrics")
        tensors = self._predictions(trajectories, future, probabilities=probabilities)
        metadata = {"k": str(k), "miss_threshold": repr(float(miss_threshold)), "convention": str(convention)}
        out = self._scalars(self._request("metrics", metadata, tensors).tensors)
        return {key: float(v) if key in MEAN_METRICS else v for key, v in out.items()}

    def loss_gradients(self, trajectories, scores, future, alpha=0.5, beta=1.0):
        self._require("loss_gradients")
        tensors = self._predictions(trajectories, future, scores=scores)
        reply = self._request("loss_gradients", {"alpha": repr(float(alpha)), "beta": repr(float(beta))}, tensors)
        return nest_gradients(reply.tensors)

    def _model_request(self, request: str, batch, alpha, beta):
        self._require(request)
        arrays = {k: np.asarray(batch[k]) for k in INPUT_KEYS if k in batch}
        check_layout({k: a.shape for k, a in arrays.items()}, {k: dtype_kind(a.dtype) for k, a in arrays.items()},
                     self.config)
        with np.errstate(over="ignore", invalid="ignore"):
            tensors = {k: arrays[k].astype(WIRE_DTYPES[input_kind(k)][1]) for k in INPUT_KEYS}
        tensors["future"] = real_array("future", batch["future"])
        reply = self._request(request, {"alpha": repr(float(alpha)), "beta": repr(float(beta))}, tensors)
        return nest_gradients(reply.tensors)

    def model_gradients(self, batch, alpha=0.5, beta=1.0):
        return self._model_request("model_gradients", batch, alpha, beta)

    def parameter_gradients(self, batch, alpha=0.5, beta=1.0):
        return self._model_request("parameter_gradients", batch, alpha, beta)


def _timeouts(timeout: float | None, start_timeout: float | None) -> dict[str, float]:
    return {"timeout": DEFAULT_TIMEOUT if timeout is None else timeout,
            "start_timeout": DEFAULT_START_TIMEOUT if start_timeout is None else start_timeout}


def exec_factory(command: str | Sequence[str], timeout: float | None = None, start_timeout: float | None = None):
    """The factory of `--impl exec:COMMAND`: the command (split as a POSIX shell would, `shlex`)
    run as a port for each configuration."""
    argv = shlex.split(command) if isinstance(command, str) else list(command)
    if not argv:
        raise ValueError("--impl exec:COMMAND: expected a command after 'exec:', got none")
    label = "exec:" + (command if isinstance(command, str) else shlex.join(argv))

    def factory(config: Config) -> ProcessAdapter:
        return ProcessAdapter(argv, config, label=label, **_timeouts(timeout, start_timeout))

    return factory


def isolate_factory(spec: str, timeout: float | None = None, start_timeout: float | None = None):
    """The factory of `--impl SPEC --isolate`: the in-process adapter SPEC (a built-in name or
    "module:factory") served by `mmtp.conformance.process.server` in a child process."""
    argv = [sys.executable, "-m", "mmtp.conformance.process.server", spec]

    def factory(config: Config) -> ProcessAdapter:
        adapter = ProcessAdapter(argv, config, label=f"{spec} (isolated)", **_timeouts(timeout, start_timeout))
        if adapter._hello is not None:
            adapter.name = f"{adapter.name} [isolated]"
        return adapter

    return factory


__all__ = ["Channel", "DEFAULT_START_TIMEOUT", "DEFAULT_TIMEOUT", "MAX_RESTARTS", "ProcessAdapter", "exec_factory", "isolate_factory"]
