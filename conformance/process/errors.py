"""How a port in a child process fails, as distinct from how an implementation fails.

An implementation that raises on a valid input (in process, or a port that replies with
status "error") fails the check like any other error. A `PortFailure` is worse: the port
broke the protocol, so its answer to the request is lost. Each kind is its own class, so
that a report names what happened:

    PortTimeout     no complete reply within the request's timeout (the port is killed)
    PortExited      the port closed its standard output or exited (crashed, killed, os._exit)
    PortMalformed   what the port wrote is not a frame, or not a reply to the request sent
    PortBadReply    a well-formed reply of the wrong content: a missing, unknown, wrongly
                    shaped or wrongly typed tensor, a capability it did not say hello with
    PortAbandoned   the port is not restarted any more (it failed to start, or failed too often)
    CallTimeout     not a port's: a call into an in-process adapter ran past its `--timeout`

The runner ends the check at the first one (no shrinking: every further example would wait
for the same timeout) and reports it as an error; the next check gets a fresh process.
"""

from __future__ import annotations


class PortFailure(Exception):
    """A port in a child process broke the protocol; `kind` names how, `label` how a report says it."""

    kind = "failure"

    def __init__(self, message: str, *, request: str | None = None):
        super().__init__(message)
        self.request = request

    @property
    def label(self) -> str:
        return f"port {self.kind}"


class PortTimeout(PortFailure):
    kind = "timeout"


class CallTimeout(PortTimeout):
    """A call into an in-process adapter ran past its `--timeout` (the interpreter's alarm,
    `mmtp.conformance.adapter.BoundedAdapter`): no port, but it ends its check the same way."""

    @property
    def label(self) -> str:
        return "timeout"


class PortExited(PortFailure):
    kind = "exited"


class PortMalformed(PortFailure):
    kind = "malformed"


class PortBadReply(PortFailure):
    kind = "bad reply"


class PortAbandoned(PortFailure):
    kind = "abandoned"


class RemoteError(RuntimeError):
    """The port replied with status "error" and an error type the client has no class for."""


__all__ = ["CallTimeout", "PortAbandoned", "PortBadReply", "PortExited", "PortFailure", "PortMalformed", "PortTimeout", "RemoteError"]
