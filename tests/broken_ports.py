"""Deliberately broken ports of the process protocol, one per way a port in a child process can
fail (tests/test_process_protocol.py runs each and pins the verdict it must get).

    python tests/broken_ports.py MODE [AT]

Each serves the protocol correctly, as the isolate server serves the NumPy reference
(`Session("reference")`), until its AT-th forward request (default 1); from then on it fails as MODE says:

    hang          sleeps forever instead of replying
    hang_hello    sleeps forever instead of saying hello
    crash         dies of SIGSEGV (a crash in native code)
    sigkill       dies of SIGKILL (killed from outside: the OOM killer, a user)
    exit0         os._exit(0) before replying: an early exit with a success status
    exit_hello    exits with status 3 before its hello
    text          writes a line of text to stdout instead of its reply (a stray printf)
    bad_json      a frame whose header is not JSON
    truncated     half a reply, then exits
    wrong_id      a well-formed reply to another request id
    wrong_shape   trajectories without their last axis
    wrong_dtype   trajectories in F32 from a port that said float64
    missing       no probabilities
    unknown_name  an extra tensor named "trajectory"
    nan           trajectories all NaN: a well-formed reply, which the checks fail
    bad_hello     a hello declaring a capability the suite does not know
    slow          sleeps SLOW_S before each of its first 3 forward replies (a slow start), answers
                  correctly: must pass under a timeout above SLOW_S
    noisy         writes to stderr before every reply, answers correctly: must pass
"""

from __future__ import annotations

import os
import signal
import sys
import time

import numpy as np

from mmtp.conformance.process.frames import encode_frame, read_frame
from mmtp.conformance.process.server import Session, exact_reader, write_all

PASSING = ("slow", "noisy")
SLOW_S = 1.0
MODES = ("hang", "hang_hello", "crash", "sigkill", "exit0", "exit_hello", "text", "bad_json", "truncated", "wrong_id",
         "wrong_shape", "wrong_dtype", "missing", "unknown_name", "nan", "bad_hello") + PASSING


def sabotage(mode: str, metadata: dict, tensors: dict) -> bytes:
    """The broken reply to a forward request (or no return at all)."""
    if mode == "hang":
        time.sleep(10**6)
    if mode == "crash":
        os.kill(os.getpid(), signal.SIGSEGV)
    if mode == "sigkill":
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "exit0":
        os._exit(0)
    if mode == "text":
        return b"debug: forward called with a batch\n"
    if mode == "bad_json":
        header = b"{not json" + b" " * 7
        return len(header).to_bytes(8, "little") + header
    if mode == "truncated":
        write_all(1, encode_frame(metadata, tensors)[:40])
        os._exit(0)
    if mode == "wrong_id":
        metadata = {**metadata, "id": "999"}
    if mode == "wrong_shape":
        tensors["trajectories"] = tensors["trajectories"][..., 0]
    if mode == "wrong_dtype":
        tensors["trajectories"] = tensors["trajectories"].astype(np.float32)
    if mode == "missing":
        del tensors["probabilities"]
    if mode == "unknown_name":
        tensors["trajectory"] = tensors["trajectories"]
    if mode == "nan":
        tensors["trajectories"] = np.full_like(tensors["trajectories"], np.nan)
    return encode_frame(metadata, tensors)


def main(argv: list[str]) -> int:
    mode, at = argv[0], int(argv[1]) if len(argv) > 1 else 1
    if mode not in MODES:
        print(f"unknown mode {mode!r}; modes: {MODES}", file=sys.stderr)
        return 2
    read, forwards, session = exact_reader(0), 0, Session("reference")
    while True:
        try:
            frame = read_frame(read)
        except EOFError:
            return 0
        request = frame.get("request")
        if mode == "slow" and request == "forward" and forwards < 3:
            time.sleep(SLOW_S)
        if mode == "noisy":
            print(f"broken port: {request} " + "noise " * 200, file=sys.stderr, flush=True)
        if request == "hello" and mode == "hang_hello":
            time.sleep(10**6)
        if request == "hello" and mode == "exit_hello":
            os._exit(3)
        if request == "shutdown":
            write_all(1, encode_frame({"reply": request, "id": frame.get("id"), "status": "ok"}))
            return 0
        metadata, tensors = session.answer(frame)  # the reference's reply
        if request == "hello":
            metadata["name"] = f"broken port ({mode})"
            if mode == "bad_hello":
                metadata["capabilities"] += " teleport"
        reply = encode_frame(metadata, tensors)
        if request == "forward" and metadata["status"] == "ok":
            forwards += 1
            if forwards >= at and mode not in PASSING:
                reply = sabotage(mode, metadata, dict(tensors))
        write_all(1, reply)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
