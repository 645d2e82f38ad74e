"""The process protocol: a port in any language, driven by the suite over its standard input
and output (docs/protocol.md).

    frames      one message = one safetensors file: 8-byte length, JSON header, raw data
    messages    the requests, their fields and tensors, and what each reply must hold
    errors      how a port breaks the protocol (timeout, exit, malformed, bad reply, abandoned)
    client      `ProcessAdapter`: a child process as an adapter, every request with a deadline;
                the factories of `--impl exec:COMMAND` and `--isolate`
    server      the isolate server: an in-process Python adapter served over the protocol

Imports neither torch nor hypothesis.
"""

from .client import DEFAULT_START_TIMEOUT, DEFAULT_TIMEOUT, ProcessAdapter, exec_factory, isolate_factory
from .errors import PortAbandoned, PortBadReply, PortExited, PortFailure, PortMalformed, PortTimeout, RemoteError
from .messages import PROTOCOL

__all__ = ["DEFAULT_START_TIMEOUT", "DEFAULT_TIMEOUT", "PROTOCOL", "PortAbandoned", "PortBadReply", "PortExited", "PortFailure",
           "PortMalformed", "PortTimeout", "ProcessAdapter", "RemoteError", "exec_factory", "isolate_factory"]
