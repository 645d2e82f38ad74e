"""The isolate server: an in-process Python adapter served over the process protocol.

    python -m mmtp.conformance.process.server SPEC [--blas-threads N]

SPEC is what `--impl` takes (a built-in name or "module:factory"). `mmtp conform --impl SPEC
--isolate` runs this as the port, so a Python adapter gets what every process port gets: a
timeout on every call, and a crash, a hang or an `os._exit(0)` that fails the check instead
of ending the run with a passing exit code.

The adapter is built at the hello, for the configuration it carries (`load_adapter`; a
factory that raises is an "error" reply, which the client reports as a load error). Each
request calls the matching method; what it returns is sent in the protocol's dtypes (floats
in the adapter's declared dtype, integers I64, booleans BOOL; nothing outside the contract's
names), what it raises becomes an "error" reply with its type's name ("not_supported" for
`NotSupported`; SystemExit and other BaseExceptions included, as the in-process runner
counts them). Before anything runs, the protocol's standard output is moved to a private
descriptor and descriptor 1 pointed at standard error, so that a `print` in the adapter
cannot corrupt a frame.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Mapping

import numpy as np

from mmtp.spec import INPUT_KEYS, Config

from ..adapter import NotSupported, load_adapter
from .frames import DTYPES, Frame, encode_frame, read_frame
from .messages import PROTOCOL, REQUESTS, flatten_gradients, reply_spec

_KIND_OF_DTYPE = {"f": "float", "i": "int", "u": "int", "b": "bool"}


def exact_reader(fd: int):
    """read(n) on a descriptor: exactly n bytes, EOFError if it ends first."""
    def read(n: int) -> bytes:
        chunks, got = [], 0
        while got < n:
            chunk = os.read(fd, min(n - got, 1 << 20))
            if not chunk:
                raise EOFError(f"the standard input ended {got} bytes into a read of {n}")
            chunks.append(chunk)
            got += len(chunk)
        return b"".join(chunks)

    return read


def write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def wire_tensors(request: str, values: Mapping, request_tensors: Mapping[str, np.ndarray], config: Config,
                 dtype: str, capabilities) -> dict[str, np.ndarray]:
    """What an adapter returned, in the protocol's dtypes: each contract name the reply may hold,
    cast to its dtype where the kinds agree (a float where an int belongs is sent as it is, and
    the client refuses it); anything else left out."""
    spec = reply_spec(request, request_tensors, config, dtype, capabilities)
    out = {}
    for name, value in values.items():
        if name not in spec:
            continue
        a = np.asarray(value)
        want = DTYPES[spec[name].dtype]
        if _KIND_OF_DTYPE.get(a.dtype.kind) == _KIND_OF_DTYPE[want.kind]:
            with np.errstate(over="ignore", invalid="ignore"):
                a = a.astype(want)
        elif a.dtype.kind not in "fiub":
            raise TypeError(f"the adapter returned {name!r} of dtype {a.dtype}, not a number")
        out[name] = a
    return out


def _params(frame: Frame, *names: str) -> dict[str, float]:
    return {name: float(frame.metadata[name]) for name in names if name in frame.metadata}


def handle(adapter, config: Config, frame: Frame) -> tuple[dict[str, str], dict[str, np.ndarray]]:
    """One request (after the hello) -> the reply's metadata and tensors; raises what the adapter raises."""
    request, t = frame.get("request"), frame.tensors
    dtype, caps = np.dtype(adapter.dtype).name, set(adapter.capabilities)
    if request not in REQUESTS:
        raise ValueError(f"unknown request {request!r}; the protocol's are {list(REQUESTS)}")
    capability = REQUESTS[request]
    if request == "metrics" and frame.metadata.get("convention", "argoverse1") == "argoverse2":
        capability = "metrics_argoverse2"
    if capability is not None and capability not in caps:
        raise NotSupported(capability)
    if request == "load_weights":
        adapter.load_weights(dict(t))
        return {}, {}
    if request == "forward":
        out = adapter.forward({k: t[k] for k in INPUT_KEYS if k in t})
    elif request == "loss":
        out = adapter.loss(t["trajectories"], t["scores"], t["future"], **_params(frame, "alpha", "beta"))
    elif request == "metrics":
        kwargs = {"k": int(frame.metadata.get("k", "6")), **_params(frame, "miss_threshold")}
        if frame.metadata.get("convention", "argoverse1") != "argoverse1":
            kwargs["convention"] = frame.metadata["convention"]
        out = adapter.metrics(t["trajectories"], t["future"], t.get("probabilities"), **kwargs)
    elif request == "loss_gradients":
        out = flatten_gradients(adapter.loss_gradients(t["trajectories"], t["scores"], t["future"],
                                                       **_params(frame, "alpha", "beta")))
    elif request in ("model_gradients", "parameter_gradients"):
        out = flatten_gradients(getattr(adapter, request)(dict(t), **_params(frame, "alpha", "beta")))
    else:
        raise ValueError(f"{request!r} comes before 'hello' only")
    return {}, wire_tensors(request, out, t, config, dtype, caps)


class Session:
    """One client's state: the adapter built at its hello, and its configuration."""

    def __init__(self, spec: str):
        self.spec, self.adapter, self.config = spec, None, None

    def hello(self, frame: Frame) -> dict[str, str]:
        if frame.get("protocol") != PROTOCOL:
            raise ValueError(f"protocol {frame.get('protocol')!r}: this server speaks {PROTOCOL!r}")
        self.config = Config.from_json(frame.get("config", ""))
        # unbounded here: the client bounds each request (and this start) by killing this process
        self.adapter = load_adapter(self.spec, self.config, timeout=0, start_timeout=0)
        a = self.adapter
        return {"protocol": PROTOCOL, "name": str(a.name), "version": str(a.version), "dtype": np.dtype(a.dtype).name,
                "capabilities": " ".join(sorted(a.capabilities))}

    def answer(self, frame: Frame) -> tuple[dict[str, str], dict[str, np.ndarray]]:
        """The reply to one request other than shutdown: its metadata (status included) and tensors.
        What the adapter raises becomes the reply's status, never this process's exit."""
        request = frame.get("request", "")
        head = {"reply": request, "id": frame.get("id", "")}
        try:
            if request == "hello":
                meta, tensors = self.hello(frame), {}
            elif self.adapter is None:
                raise ValueError(f"{request!r} before 'hello'")
            else:
                meta, tensors = handle(self.adapter, self.config, frame)
            return {**head, "status": "ok", **meta}, tensors
        except NotSupported as exc:
            return {**head, "status": "not_supported", "message": str(exc)}, {}
        except KeyboardInterrupt:
            raise
        except BaseException as exc:  # noqa: B036  SystemExit(0) from an adapter is its error, not our exit
            detail = traceback.format_exception_only(type(exc), exc)[-1].strip()
            print(f"mmtp isolate server: {request}: {detail}", file=sys.stderr, flush=True)
            return {**head, "status": "error", "error_type": type(exc).__name__, "message": str(exc) or detail}, {}


def serve(spec: str, in_fd: int = 0, out_fd: int = 1) -> int:
    """Serve requests until a shutdown request or the end of the input; the exit status."""
    if out_fd == 1:  # frames go to a private copy of stdout; whatever else writes to fd 1 lands on stderr
        out_fd = os.dup(1)
        os.dup2(2, 1)
        sys.stdout = sys.stderr
    read, session = exact_reader(in_fd), Session(spec)
    while True:
        try:
            frame = read_frame(read)
        except EOFError:
            return 0
        if frame.get("request") == "shutdown":
            write_all(out_fd, encode_frame({"reply": "shutdown", "id": frame.get("id", ""), "status": "ok"}))
            return 0
        write_all(out_fd, encode_frame(*session.answer(frame)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mmtp.conformance.process.server", description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", help="the adapter: a built-in name or package.module:factory")
    parser.add_argument("--blas-threads", type=int, default=1, help="BLAS / OpenMP threads (default 1, as the suite's)")
    args = parser.parse_args(argv)
    if os.getcwd() not in sys.path:  # like `mmtp conform`: a factory in the current folder is importable
        sys.path.insert(0, os.getcwd())
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=args.blas_threads if args.blas_threads > 0 else None):
        return serve(args.spec)


if __name__ == "__main__":
    raise SystemExit(main())
